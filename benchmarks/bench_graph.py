"""Benchmark of the graph back-end against odometry and thesis: ATE RMSE and map F1 per scenario, and
the graph back-end's wall time on a long simulated log (median of runs). Prints numbers; asserts none.

    .venv/bin/python benchmarks/bench_graph.py [--duration-scale 1.0] [--long-minutes 20] [--runs 3]
"""
from __future__ import annotations

import argparse
import statistics
import time

from sonarslam.evaluation.metrics import ate_rmse, map_prf
from sonarslam.evaluation.sim import SCENARIOS, World, simulate
from sonarslam.pipeline.backends import BACKENDS
from sonarslam.pipeline.backends import graph
from sonarslam.pipeline.config import Config


def scores(rec, res, cfg):
    ate = ate_rmse(res.t, res.poses, rec.truth_t, rec.truth_pose)
    world = World.from_metadata(rec.metadata["world"])
    truth, toff = world.raster(cfg.grid.cell_size_m)
    g = res.grid
    m = map_prf(g.thresholded(cfg.grid.occupied_prob, cfg.grid.free_prob), g.offset, truth, toff,
                tolerance_cells=1)
    return ate, m.f1


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration-scale", type=float, default=1.0)
    ap.add_argument("--long-minutes", type=float, default=20.0)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    cfg = Config()
    runners = {"odometry": BACKENDS["odometry"], "thesis": BACKENDS["thesis"], "graph": graph.run}
    print(f"{'scenario':16s} {'readings':>9s} {'dur s':>7s}  " +
          "  ".join(f"{n + ' ATE m':>14s} {n + ' F1':>11s}" for n in runners) + "  graph s")
    for sc in SCENARIOS:
        rec = simulate(sc, seed=a.seed, duration_scale=a.duration_scale)
        row = f"{sc:16s} {rec.n_readings:9d} {rec.duration_s:7.1f}  "
        for name, run in runners.items():
            t0 = time.perf_counter()
            res = run(rec, cfg)
            dt = time.perf_counter() - t0
            ate, f1 = scores(rec, res, cfg)
            row += f"{ate:14.3f} {f1:11.3f}  "
        row += f"{dt:7.2f}"
        print(row, flush=True)
    # Long log: the loop scenario repeated by simulating at a lower speed is not the same path; instead
    # drive the loop scenario's path for as long as asked by lowering the speed so it lasts that long.
    rec = simulate("loop", seed=a.seed)
    factor = a.long_minutes * 60.0 / rec.duration_s
    long = simulate("loop", seed=a.seed, speed_mps=0.2 / factor) if factor > 1 else rec
    times = []
    for _ in range(a.runs):
        t0 = time.perf_counter()
        res = graph.run(long, cfg)
        times.append(time.perf_counter() - t0)
    print(f"long log: loop path over {long.duration_s:.0f} s, {long.n_readings} readings, "
          f"{len(long.odom_t)} odometry poses, {res.extra['submaps']} submaps; graph wall time median of "
          f"{a.runs}: {statistics.median(times):.2f} s (stages of the last run: "
          + ", ".join(f"{k} {v:.2f}" for k, v in res.timings_s.items()) + ")")


if __name__ == "__main__":
    main()
