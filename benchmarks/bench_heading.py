"""Right-angle wall frames (graph.heading) off and on, where the walls do not meet at right angles.

World: a corridor ring with five sides (8 m centreline sides, 2.4 m wide, recesses, pillars and a room on
the walls; walls at multiples of 72 deg), driven twice counter-clockwise at 0.2 m/s with pioneer-front8.
It is built here, not a built-in scenario (it exists to test one option); registered for this process
only. Prints the graph back-end's ATE with heading off / factors + loop check / loop check only / auto
(the default: on unless off predicts the held-out readings significantly better, and which it chose), per seed.

    nice .venv/bin/python benchmarks/bench_heading.py [--seeds 0 1 2]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from sonarslam.evaluation.metrics import ate_rmse
from sonarslam.evaluation.sim import scenarios as S
from sonarslam.pipeline.backends import graph
from sonarslam.pipeline.config import Config, apply_overrides

SIDE_M, HALF_WIDTH_M = 8.0, 1.2
FEATURES = [[("recess", 1.5, 1.0, 0.3), ("pillar", 5.0, 0.4, 0.25)], [("room", 3.0, 0.9, 2.5, 2.5)],
            [("pillar", 2.0, 0.4, 0.25), ("recess", 6.0, 1.2, 0.3)], [("recess", 3.5, 1.0, 0.25)],
            [("pillar", 4.0, 0.5, 0.25), ("recess", 7.0, 0.8, 0.3)]]


def pentagon() -> tuple[S.Scenario, np.ndarray]:
    """The scenario and its centreline vertices (start at the origin facing +x, left turns of 72 deg)."""
    pts = [np.zeros(2)]
    for k in range(4):
        a = np.radians(72.0 * k)
        pts.append(pts[-1] + SIDE_M * np.array([np.cos(a), np.sin(a)]))
    p = np.array(pts)
    c = p.mean(axis=0)
    r = SIDE_M / (2.0 * np.sin(np.pi / 5))
    d = HALF_WIDTH_M / np.cos(np.pi / 5)          # a side moved out by the half width
    outer, inner = c + (p - c) * (r + d) / r, c + (p - c) * (r - d) / r

    def world():
        segs: list = []
        for k in range(5):
            segs += S._wall(tuple(outer[k]), tuple(outer[(k + 1) % 5]), -1, FEATURES[k])
            segs += S._wall(tuple(inner[k]), tuple(inner[(k + 1) % 5]), +1, FEATURES[(k + 2) % 5][:1])
        return S._world(segs, "pentagon")

    lap = [tuple(v) for v in p[1:]] + [(0.0, 0.0)]
    return S.Scenario("pentagon", world, [(0.0, 0.0)] + lap + lap, "pioneer-front8", {"speed_mps": 0.2}), p


VARIANTS = {"heading off": {"enabled": False}, "factors + loop check": {"enabled": True},
            "loop check only": {"enabled": True, "factors": False}, "auto (default)": {"enabled": "auto"}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = ap.parse_args()
    sc, _ = pentagon()
    S._SCENARIOS.setdefault("pentagon", sc)
    print("pentagon corridor ring (walls at multiples of 72 deg), graph back-end ATE [m]")
    for seed in args.seeds:
        rec = S.simulate("pentagon", seed=seed)
        odo = ate_rmse(rec.odom_t, rec.odom_pose, rec.truth_t, rec.truth_pose)
        row = [f"seed {seed}: odometry {odo:.3f}"]
        for name, heading in VARIANTS.items():
            cfg = apply_overrides(Config(backend="graph"), {"graph": {"heading": heading}})
            t0 = time.perf_counter()
            res = graph.run(rec, cfg)
            chosen = res.extra.get("heading_selection", {}).get("chosen")
            row.append(f"{name} {ate_rmse(res.t, res.poses, rec.truth_t, rec.truth_pose):.3f} "
                       f"({time.perf_counter() - t0:.1f} s{', chose ' + chosen if chosen else ''})")
        print("  " + "; ".join(row))


if __name__ == "__main__":
    main()
