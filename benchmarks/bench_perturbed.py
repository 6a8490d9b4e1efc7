"""How far a log's result moves when its odometry is recalibrated a little (a robustness benchmark, not a test).

A log scored once is one draw: a wheel a fraction of a per cent larger, or a gyro-free heading that drifts a
little more, is the same building and the same robot, and a back-end that users can trust must map it
about as well. This script maps a log with relations (Kuemmerle) ``--draws`` extra times, each time with the
odometry re-integrated under a small calibration error drawn with ``--seed`` (heading drift uniform in
+-``--drift`` rad/m, rotation scale uniform in +-``--rotation-scale``; ``factors.calibration.correct_odometry``),
and prints the relation error of every run, the median and the worst, and how many runs stay within
``--bound`` metres (the issue's 0.15 m for held-out logs). The unperturbed run goes through the same path
as `sonarslam map` (the original odometry, not re-integrated).

    .venv/bin/python benchmarks/bench_perturbed.py [--log intel] [--draws 6] [--seed 0] [-c CONFIG]

``--log``: a Freiburg log name under the datasets root (``SONARSLAM_DATASETS``) or a bag path beside its
``.relations`` file. ``-c``: a config YAML for the graph back-end (default: the defaults).
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import time
from pathlib import Path

import numpy as np

from sonarslam.evaluation.datasets import default_datasets_root
from sonarslam.evaluation.relations import load_relations, relation_errors
from sonarslam.factors.calibration import correct_odometry
from sonarslam.pipeline.config import Config, load_config
from sonarslam.pipeline.readers import load_recording
from sonarslam.pipeline.rings import load_ring
from sonarslam.pipeline.run import map_recording


def log_paths(log: str) -> tuple[Path, Path]:
    """(bag, relations) of a Freiburg log name or a bag path."""
    p = Path(log)
    if not p.suffix:
        p = default_datasets_root() / "freiburg" / log / f"{log}.orig.bag"
    rel = p.with_name(p.name.replace(".orig.bag", "") + ".relations")
    for f in (p, rel):
        if not f.exists():
            raise SystemExit(f"bench_perturbed: {f} not found (set SONARSLAM_DATASETS or give a bag path)")
    return p, rel


def draws(n: int, seed: int, drift: float, rotation_scale: float) -> list[tuple[float, float]]:
    """``n`` (drift rad/m, rotation scale) pairs, uniform in the given half-widths, from ``seed``."""
    rng = np.random.default_rng(seed)
    return [(float(rng.uniform(-drift, drift)), float(rng.uniform(-rotation_scale, rotation_scale)))
            for _ in range(n)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--log", default="intel")
    ap.add_argument("--ring", default="pioneer-front8")
    ap.add_argument("--draws", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--drift", type=float, default=0.003, help="half-width of the drift draw [rad/m]")
    ap.add_argument("--rotation-scale", type=float, default=0.01, help="half-width of the rotation-scale draw")
    ap.add_argument("--bound", type=float, default=0.15, help="relation error counted as mapped [m]")
    ap.add_argument("-c", "--config", type=Path, default=None)
    args = ap.parse_args()
    bag, rel_path = log_paths(args.log)
    cfg = load_config(args.config) if args.config else Config()
    rel = load_relations(rel_path)
    rec = load_recording(bag, ring=load_ring(args.ring))
    odo = relation_errors(rel, rec.odom_t, rec.odom_pose).as_dict()["trans_mean_m"]
    print(f"{bag.name}: {rec.n_readings} readings, {len(rec.odom_t)} odometry poses, ring {args.ring}, "
          f"backend {cfg.backend}; raw odometry {odo:.3f} m; load {os.getloadavg()[0]:.2f}")
    errors = []
    for n, (b, e) in enumerate([(0.0, 0.0)] + draws(args.draws, args.seed, args.drift, args.rotation_scale)):
        r = rec if n == 0 else dataclasses.replace(rec, odom_pose=correct_odometry(rec.odom_pose, [b, 0.0, e]))
        t0 = time.perf_counter()
        res = map_recording(r, cfg)
        wall = time.perf_counter() - t0
        err = relation_errors(rel, res.t, res.poses).as_dict()["trans_mean_m"]
        errors.append(err)
        cal = res.extra.get("calibration") or {}
        heading = (res.extra.get("heading_selection") or {}).get("chosen", "-")
        print(f"  {'unperturbed' if n == 0 else f'draw {n}':>11}: drift {b:+.4f} rad/m, rotation scale {e:+.4f} -> "
              f"relation error {err:.3f} m (estimated drift {cal.get('drift_rad_per_m', float('nan')):+.4f}, "
              f"loops accepted {res.extra.get('loop_closures_accepted')}, wall frames {heading}, {wall:.1f} s)", flush=True)
    within = sum(x <= args.bound for x in errors)
    print(f"median {statistics.median(errors):.3f} m, worst {max(errors):.3f} m, within {args.bound} m: "
          f"{within} of {len(errors)} runs")


if __name__ == "__main__":
    main()
