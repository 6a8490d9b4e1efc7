"""Benchmark of the graph back-end against odometry and thesis: ATE RMSE and map F1 per scenario and
seed, the graph's ATE with an injected false loop closure, and the graph's wall and CPU time on a long
(20-minute) simulated log. Prints numbers; asserts none.

    .venv/bin/python benchmarks/bench_graph.py [--seeds 0 1 2] [--duration-scale 1.0] [--long-minutes 20]
                                               [--runs 3] [--skip-thesis] [--graph-set KEY=YAML ...]

``--graph-set`` overrides graph config keys (YAML values), e.g. ``--graph-set sparse_sequential=false
submap_sparse_min_points=0`` for the back-end without the open-area rule (the numbers before issue 3's
sparse factors).

False loop: a loop factor injected through ``graph.loops.debug_injected`` between the submaps at 30 %
and 60 % of the run, measuring the identity (the two anchors at the same place) with 3 cm / 0.01 rad
sigmas; the printed truth distance between the two anchors shows how false it is. Target (issue 3):
the run's ATE within 2x of the clean run's.
"""
from __future__ import annotations

import argparse
import resource
import statistics
import time

import numpy as np
import yaml

from sonarslam.evaluation.metrics import ate_rmse, map_prf
from sonarslam.evaluation.sim import SCENARIOS, World, simulate
from sonarslam.pipeline.backends import BACKENDS
from sonarslam.pipeline.backends import graph
from sonarslam.pipeline.backends.graph.config import InjectedLoop
from sonarslam.pipeline.config import Config, apply_overrides
from sonarslam.factors.se2 import interpolate_poses

FALSE_LOOP = InjectedLoop(from_fraction=0.3, to_fraction=0.6)


def scores(rec, res, cfg):
    ate = ate_rmse(res.t, res.poses, rec.truth_t, rec.truth_pose)
    world = World.from_metadata(rec.metadata["world"])
    truth, toff = world.raster(cfg.grid.cell_size_m)
    g = res.grid
    m = map_prf(g.thresholded(cfg.grid.occupied_prob, cfg.grid.free_prob), g.offset, truth, toff,
                tolerance_cells=1)
    return ate, m.f1


def false_loop_distance(rec, res) -> float:
    """Truth distance [m] between the two anchors the injected loop ties together."""
    t = np.array(res.extra["anchor_t"])
    n = len(t)
    a, b = (int(round(f * (n - 1))) for f in (FALSE_LOOP.from_fraction, FALSE_LOOP.to_fraction))
    p = interpolate_poses(t[[a, b]], rec.truth_t, rec.truth_pose)
    return float(np.hypot(*(p[1, :2] - p[0, :2])))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--duration-scale", type=float, default=1.0)
    ap.add_argument("--long-minutes", type=float, default=20.0)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--skip-thesis", action="store_true")
    ap.add_argument("--graph-set", nargs="*", default=[], metavar="SECTION.KEY=YAML")
    a = ap.parse_args()
    cfg = Config()
    for item in a.graph_set:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--graph-set {item!r}: expected KEY=VALUE")
        # SECTION.KEY (e.g. loops.min_score), validated: an unknown key or a bad value names the field
        nested: dict = yaml.safe_load(value)
        for part in reversed(key.split(".")):
            nested = {part: nested}
        cfg = apply_overrides(cfg, {"graph": nested}, "--graph-set")
    bad_cfg = cfg.model_copy(deep=True)
    bad_cfg.graph.loops.debug_injected = [FALSE_LOOP]
    runners = {"odometry": BACKENDS["odometry"], "graph": graph.run}
    if not a.skip_thesis:
        runners = {"odometry": BACKENDS["odometry"], "thesis": BACKENDS["thesis"], "graph": graph.run}
    print(f"{'scenario':15s} {'seed':>4s} {'readings':>8s}  " +
          "  ".join(f"{n + ' ATE':>12s} {n + ' F1':>9s}" for n in runners) +
          "  graph s  false-loop ATE (x clean, loop truth dist)")
    for seed in a.seeds:
        for sc in SCENARIOS:
            rec = simulate(sc, seed=seed, duration_scale=a.duration_scale)
            row = f"{sc:15s} {seed:4d} {rec.n_readings:8d}  "
            for name, run in runners.items():
                t0 = time.perf_counter()
                res = run(rec, cfg)
                dt = time.perf_counter() - t0
                ate, f1 = scores(rec, res, cfg)
                row += f"{ate:12.3f} {f1:9.3f}  "
            clean_ate = ate
            bad = graph.run(rec, bad_cfg)
            bad_ate, _ = scores(rec, bad, cfg)
            row += (f"{dt:7.2f}  {bad_ate:.3f} ({bad_ate / max(clean_ate, 1e-9):.2f}x, "
                    f"{false_loop_distance(rec, bad):.1f} m, weight {bad.extra['injected_loop_weights'][0]:.3f})")
            print(row, flush=True)
    # Long log: the loop scenario's path driven slowly enough to last --long-minutes.
    rec = simulate("loop", seed=a.seeds[0])
    factor = a.long_minutes * 60.0 / rec.duration_s
    long = simulate("loop", seed=a.seeds[0], speed_mps=0.2 / factor) if factor > 1 else rec
    walls, cpus = [], []
    for _ in range(a.runs):
        t0, c0 = time.perf_counter(), time.process_time()
        res = graph.run(long, cfg)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    ate, _ = scores(long, res, cfg)
    sub_bytes = sum(s.logodds.nbytes + s.points.nbytes for s in graph.build_submaps(long, cfg))
    print(f"long log: loop path over {long.duration_s:.0f} s, {long.n_readings} readings, "
          f"{len(long.odom_t)} odometry poses, {res.extra['submaps']} submaps ({sub_bytes / 1e6:.1f} MB of "
          f"submap grids and points), ATE {ate:.3f} m; graph wall time median of {a.runs}: "
          f"{statistics.median(walls):.2f} s, CPU {statistics.median(cpus):.2f} s (stages of the last run: "
          + ", ".join(f"{k} {v:.2f}" for k, v in res.timings_s.items()) + f"); peak RSS "
          f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
