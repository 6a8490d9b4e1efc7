"""Diagnostic: the odometry calibration a log's relations file implies (a reference for the graph's estimate).

    nice .venv/bin/python benchmarks/calibration_reference.py intel [aces fr079 ...] [--datasets DIR]

For each Freiburg log (``freiburg/NAME/NAME.orig.bag`` and ``NAME.relations`` under the datasets folder):
the odometry (despiked as the graph back-end does, ``despike_odometry`` with its default tolerances), one
Pose2 node per relation stamp, calibrated odometry factors between consecutive stamps (noise: the real
suite's fit to intel's relations) and every relation as a Cauchy factor (0.05 m, 0.02 rad), fed in time
order to ISAM2 (a cold batch solve from odometry that drifts 1600 deg over intel falls into a local
minimum). Prints the calibration c = (heading drift correction [deg/m], distance scale [%], rotation scale
[%]), and the mean translational error of the relations on the solved nodes with and without
calibration (the relations are factors here: a consistency figure, not an evaluation).

Measured 2026-12-16 (2-core machine under load): intel, this script: c = (+3.362 deg/m, -4.39 %,
-1.93 %), 1791 nodes, relation error on the nodes 0.277 m plain -> 0.053 m calibrated, 363 s. A scratch
run of the same graph with a looser despike (0.05 m / 0.05 rad): intel (+3.34 deg/m, -4.2 %, -2.0 %);
aces (-0.18 deg/m, -1.26 %, -0.68 %), 0.031 m calibrated; fr079 (+0.86 deg/m, -0.32 %, +0.90 %), 0.113 m
calibrated. The drifts agree with the map-blur estimates of evaluation/suites/real.yaml (intel 3.19,
aces -0.01, fr079 about 0.85 deg/m); the distance scale of intel (-4 %) is new.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from sonarslam.evaluation.datasets import default_datasets_root
from sonarslam.evaluation.relations import load_relations
from sonarslam.factors import calibration as cal
from sonarslam.factors.pose_graph import Isam2Session, PoseGraph
from sonarslam.factors.odometry import OdometryNoise
from sonarslam.pipeline.readers import load_recording
from sonarslam.factors.se2 import between
from sonarslam.pipeline.rings import ring_from_name

try:            # the graph back-end's subpackage layout (issue 12), else the single module it replaces
    from sonarslam.pipeline.backends.graph.odometry_prep import despike_odometry
except ImportError:
    from sonarslam.pipeline.backends.graph import despike_odometry

REL_SIGMA = (0.05, 0.02)
NOISE = OdometryNoise(0.005, 2.5e-3, 0.002, 4e-4, 7e-3)     # evaluation/suites/real.yaml's fit


def solve(stamps, segs, rel, calibrate: bool):
    idx = {t: k for k, t in enumerate(stamps)}
    by_j: dict[int, list] = {}
    for a, b, m in zip(rel.t1, rel.t2, rel.motion):
        if a in idx and b in idx:
            i, j = idx[a], idx[b]
            if i > j:
                i, j, m = j, i, between(m, np.zeros(3))
            by_j.setdefault(j, []).append((i, m))
    pg = PoseGraph("cauchy")
    if calibrate:
        pg.enable_calibration()
    s = Isam2Session(pg)
    est, c = None, np.zeros(3)
    cov_rel = np.diag([REL_SIGMA[0] ** 2, REL_SIGMA[0] ** 2, REL_SIGMA[1] ** 2])
    for k in range(len(stamps)):
        pg.add_node(np.zeros(3) if k == 0 else cal.chain_increments(est[-1], segs[k - 1], c)[1])
        if k == 0:
            pg.add("prior", 0, 0, np.zeros(3), np.eye(3) * 1e-6)
        else:
            cov = NOISE.covariance(segs.distance_m[k - 1], segs.rotation_rad[k - 1])
            if calibrate:
                pg.add_calibrated_odometry(k - 1, k, segs[k - 1], cov)
            else:
                pg.add("odometry", k - 1, k, segs.z[k - 1], cov)
        for i, m in by_j.get(k, []):
            pg.add("loop", i, k, m, cov_rel)
        est = s.step(extra_updates=3 if k == len(stamps) - 1 else 0)
        if calibrate:
            c = s.calibration
    err = [np.hypot(*(between(est[idx[a]], est[idx[b]])[:2] - m[:2]))
           for a, b, m in zip(rel.t1, rel.t2, rel.motion) if a in idx and b in idx]
    return (s.calibration if calibrate else None), float(np.mean(err))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="+")
    ap.add_argument("--datasets", default=str(default_datasets_root()))
    ap.add_argument("--max-nodes", type=int, default=0, help="only the first N relation stamps (0: all)")
    a = ap.parse_args()
    root = Path(a.datasets) / "freiburg"
    for name in a.logs:
        t0 = time.perf_counter()
        rec = load_recording(root / name / f"{name}.orig.bag", ring_from_name("pioneer-front8"))
        rel = load_relations(root / name / f"{name}.relations")
        keep = despike_odometry(rec.odom_pose, 0.01, 0.02)        # graph.odometry.despike_tolerance_* defaults
        ot, op = rec.odom_t[keep], rec.odom_pose[keep]
        stamps = np.unique(np.r_[rel.t1, rel.t2])
        stamps = stamps[(stamps >= ot[0]) & (stamps <= ot[-1])]
        if a.max_nodes > 0:
            stamps = stamps[:a.max_nodes]
        segs = cal.segments_from_odometry(ot, op, stamps)
        print(f"{name}: {len(ot)} of {len(rec.odom_t)} odometry samples kept, {len(rel)} relations, "
              f"{len(stamps)} nodes, {segs.distance_m.sum():.0f} m of path")
        _, e0 = solve(stamps, segs, rel, False)
        c, e1 = solve(stamps, segs, rel, True)
        print(f"  c = ({np.degrees(c[0]):.3f} deg/m, {100 * c[1]:+.2f} %, {100 * c[2]:+.2f} %); relation "
              f"error on the solved nodes {e0:.4f} m plain, {e1:.4f} m calibrated ({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
