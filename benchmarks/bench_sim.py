"""Wall time of the simulator per built-in scenario (a benchmark, not a test).

    .venv/bin/python benchmarks/bench_sim.py [--runs 3] [--scenario NAME ...]

Prints, per scenario, the median wall time of ``simulate(scenario, seed=0)`` over ``--runs`` runs, the
input size (world segments, path length, duration, readings, rays cast) and the odometry drift at the end
(final position and heading error of odometry against the truth).
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from sonarslam.evaluation.sim import SCENARIOS, simulate
from sonarslam.factors.se2 import interpolate_poses, wrap_angle


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--scenario", nargs="*", default=list(SCENARIOS))
    args = ap.parse_args()
    print(f"{'scenario':16s} {'median s':>9s} {'min s':>7s} {'segments':>8s} {'path m':>7s} {'dur s':>6s} "
          f"{'readings':>9s} {'rays':>9s} {'echo %':>6s} {'drift m':>8s} {'yaw err deg':>11s}")
    for name in args.scenario:
        times = []
        rec = None
        for _ in range(args.runs):
            t0 = time.perf_counter()
            rec = simulate(name, seed=0)
            times.append(time.perf_counter() - t0)
        truth_end = interpolate_poses(rec.odom_t[-1:], rec.truth_t, rec.truth_pose)[0]
        drift = float(np.hypot(*(rec.odom_pose[-1, :2] - truth_end[:2])))
        yaw_err = float(np.degrees(wrap_angle(rec.odom_pose[-1, 2] - truth_end[2])))
        rays = rec.n_readings * rec.metadata["sim"]["rays_per_cone"]
        echo = 100.0 * float(np.mean(np.isfinite(rec.range_m)))
        print(f"{name:16s} {statistics.median(times):9.2f} {min(times):7.2f} "
              f"{len(rec.metadata['world']['segments']):8d} {rec.metadata['path_length_m']:7.1f} "
              f"{rec.duration_s:6.0f} {rec.n_readings:9d} {rays:9d} {echo:6.1f} {drift:8.3f} {yaw_err:11.2f}")


if __name__ == "__main__":
    main()
