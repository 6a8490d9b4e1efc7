"""Solve the relations reference of each Freiburg log and print how good it is and what it costs.

    .venv/bin/python benchmarks/bench_reference.py [--datasets DIR] [--repeats 3]

For intel, aces and fr079 (freiburg/NAME/NAME.relations, odometry from NAME.orig.bag): nodes, relations,
connected components, odometry bridges, the reference's own relation error (translation mean [m],
rotation mean [deg]), its path [m], and the solve time (median of ``--repeats``, the log's reading not
included), without and with the odometry bridges (evaluation/reference.py).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

from sonarslam.evaluation.reference import reference_summary, solve_reference
from sonarslam.evaluation.relations import load_relations
from sonarslam.evaluation.datasets import default_datasets_root
from sonarslam.pipeline.readers import load_recording

LOGS = ("intel", "aces", "fr079")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--datasets", type=Path, default=None)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args(argv)
    root = a.datasets or default_datasets_root()
    print(f"{'log':<7}{'odometry':>9}{'nodes':>7}{'rel.':>6}{'comp.':>6}{'bridges':>8}{'bridge path m':>14}"
          f"{'own err m':>10}{'own err deg':>12}{'path m':>9}{'solve s':>9}")
    for name in LOGS:
        relp = root / "freiburg" / name / f"{name}.relations"
        bag = root / "freiburg" / name / f"{name}.orig.bag"
        if not relp.exists() or not bag.exists():
            print(f"{name}: {relp} or {bag} is absent, skipped", file=sys.stderr)
            continue
        rel = load_relations(relp)
        rec = load_recording(bag)
        for with_odom in (False, True):
            times, s = [], None
            for _ in range(max(1, a.repeats)):
                t0 = time.perf_counter()
                ref = solve_reference(rel, rec.odom_t if with_odom else None, rec.odom_pose if with_odom else None)
                times.append(time.perf_counter() - t0)
                s = reference_summary(ref, rel)
            e = s["self_relation_error"]
            print(f"{name:<7}{'yes' if with_odom else 'no':>9}{s['nodes']:>7}{s['relations']:>6}{s['components']:>6}"
                  f"{s['bridges']:>8}{s['bridge_odometry_path_m']:>14.2f}{e['trans_mean_m']:>10.4f}"
                  f"{e['rot_mean_deg']:>12.3f}{s['path_m']:>9.1f}{statistics.median(times):>9.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
