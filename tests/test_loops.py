"""Loop precision / recall and per-submap yaw error on hand-built graph summaries (the contract in
evaluation/loops.py), against a reference solved from noise-free relations."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sonarslam.evaluation.loops import LoopCriteria, LoopsError, score_loops, submap_yaw_errors
from sonarslam.evaluation.reference import solve_reference
from sonarslam.evaluation.relations import Relations
from sonarslam.factors.se2 import between, compose

# A circle of 16 m circumference at 1 m/s, driven twice (0..32 s); anchors every 4 s = 4 m of path and
# 90 deg of heading. Only anchors i and i + 4 (the same place one lap later) are within 30 deg of each
# other, and from the end of submap i (anchor i + 1) to anchor i + 4 the path is 12 m >= 8 m: the
# overlapping pairs are (0, 4), (1, 5), (2, 6), (3, 7).
R_M = 16.0 / (2 * math.pi)


def circle(t: np.ndarray) -> np.ndarray:
    a = t / R_M
    return np.c_[R_M * np.sin(a), R_M * (1 - np.cos(a)), a]


def reference():
    t = np.arange(0.0, 32.01, 0.5)
    p = circle(t)
    a, b = np.arange(len(t) - 1), np.arange(1, len(t))
    return solve_reference(Relations(t[a], t[b], between(p[a], p[b]), "circle", None))


ANCHOR_T = np.r_[np.arange(0.0, 29.0, 4.0), 40.0]       # the last anchor is after the reference ends


def details(loops: list[dict] | None = None, **extra) -> dict:
    poses = circle(ANCHOR_T)
    d = {"anchor_t": ANCHOR_T.tolist(), "anchor_poses": poses.tolist(), **extra}
    if loops is not None:
        d["loops"] = loops
    return d


def loop(i: int, j: int, accepted: bool = True, offset=(0.0, 0.0, 0.0)) -> dict:
    p = circle(ANCHOR_T)
    z = compose(between(p[i], p[j]), np.array(offset))
    return {"i": i, "j": j, "t_i": float(ANCHOR_T[i]), "t_j": float(ANCHOR_T[j]), "measured": z.tolist(),
            "accepted": accepted, "weight": 1.0 if accepted else 0.1}


def test_precision_recall_hand_counted():
    loops = [loop(0, 4),                                  # true, accepted, overlapping pair
             loop(1, 5, offset=(0.5, 0.0, 0.0)),          # 0.5 m off: false, accepted
             loop(2, 6, accepted=False),                  # true, rejected
             loop(3, 7, offset=(0.2, 0.0, math.radians(4))),  # within 0.3 m / 5 deg: true, accepted
             loop(0, 2),                                  # true, accepted, 180 deg apart: not an overlap pair
             loop(4, 8)]                                  # anchor 8 (t = 40 s) outside the reference: unscored
    m = score_loops(details(loops), reference())
    assert (m["loops"], m["accepted"], m["scored"], m["unscored"]) == (6, 5, 5, 1)
    assert (m["true_accepted"], m["false_accepted"], m["true_rejected"]) == (3, 1, 1)
    assert m["precision"] == pytest.approx(3 / 4)          # (0,4), (3,7), (0,2) of 4 scored accepted
    assert m["overlapping_pairs"] == 4 and m["overlapping_pairs_found"] == 2
    assert m["recall"] == pytest.approx(2 / 4)             # (0,4) and (3,7)
    assert m["true_accepted_pairs_not_overlapping"] == 1   # (0,2)
    # any heading: anchors 90 deg of arc apart are R sqrt(2) = 3.6 m apart, 180 deg 2 R = 5.1 m: still
    # only the four same-place pairs
    assert m["overlapping_pairs_any_heading"] == 4 and m["recall_any_heading"] == pytest.approx(0.5)
    e = {(x["i"], x["j"]): x for x in m["per_loop"]}
    assert e[(1, 5)]["error_xy_m"] == pytest.approx(0.5, abs=1e-6) and e[(1, 5)]["true"] is False
    assert e[(4, 8)]["scored"] is False and e[(4, 8)]["true"] is None


def test_overlap_uses_min_separation_and_submap_extents():
    # 12 m from the end of submap i (its next anchor) to anchor i + 4: a 13 m separation leaves no pair ...
    strict = LoopCriteria(min_separation_m=13.0)
    assert score_loops(details([]), reference(), strict)["overlapping_pairs"] == 0
    # ... unless the submaps end 1 s (1 m) after their anchors: 15 m from end to anchor i + 4
    ends = (ANCHOR_T + 1.0).tolist()
    assert score_loops(details([], anchor_end_t=ends), reference(), strict)["overlapping_pairs"] == 4


def test_submap_yaw_error_hand_computed():
    eps = math.radians(0.5)
    poses = circle(ANCHOR_T)
    k = np.arange(len(ANCHOR_T))
    opt = poses + np.c_[np.zeros((len(k), 2)), eps * k]          # each step's yaw 0.5 deg too large
    odo = poses + np.c_[np.zeros((len(k), 2)), -2 * eps * k ** 2]  # steps 1, 3, 5, ... times 1 deg too small
    d = {"anchor_t": ANCHOR_T.tolist(), "anchor_poses": opt.tolist(), "anchor_odom": odo.tolist()}
    y = submap_yaw_errors(d, reference())
    assert y["pairs"] == 8 and y["pairs_scored"] == 7                # (7, 8) reaches past the reference
    assert y["optimised"]["median_deg"] == pytest.approx(0.5, abs=1e-6)
    assert y["optimised"]["p90_deg"] == pytest.approx(0.5, abs=1e-6)
    # odometry step errors (2k + 1) deg for k = 0..6: median 7 deg, 90th percentile 11.8 deg
    assert y["odometry"]["median_deg"] == pytest.approx(7.0, abs=1e-6)
    assert y["odometry"]["p90_deg"] == pytest.approx(11.8, abs=1e-6)
    assert y["odometry_from"] == "anchor_odom"


@pytest.mark.parametrize("mutate, needle", [
    (lambda d: d["loops"][0].pop("weight"), r"loops\[0\] has no weight"),
    (lambda d: d["loops"][0].update(i=4, j=0), r"loops\[0\]: needs 0 <= i < j < 9"),
    (lambda d: d["loops"][0].update(t_i=1.0), r"loops\[0\]: t_i = 1.000000 is not anchor_t\[0\]"),
    (lambda d: d["loops"][0].update(accepted=1), "accepted must be true or false"),
    (lambda d: d["loops"][0].update(measured=[0.0, 1.0]), "measured must be 3 finite numbers"),
    (lambda d: d.update(anchor_poses=d["anchor_poses"][:-1]), r"anchor_poses must have shape \(M, 3\) with M = 9"),
    (lambda d: d.pop("anchor_t"), "has no anchor_t"),
])
def test_contract_violations_name_the_rule(mutate, needle):
    d = details([loop(0, 4)])
    mutate(d)
    with pytest.raises(LoopsError, match=needle):
        score_loops(d, reference(), source="run/summary.json")


def reach_entry(k: int, targets: list[int], offsets: list, wxy, wyaw) -> dict:
    """A query's reach with the running estimate of k in each target's frame = the truth composed with the
    offset (x, y, yaw)."""
    p = circle(ANCHOR_T)
    rel = [compose(between(p[i], p[k]), np.array(o)).tolist() for i, o in zip(targets, offsets)]
    return {"k": k, "targets": targets, "relative": rel, "window_xy_m": wxy, "window_yaw_rad": wyaw}


def test_reach_splits_the_overlapping_pairs_hand_counted():
    reach = [reach_entry(4, [0, 1], [(0.1, 0.0, 0.0), (0.0, 0.0, 0.0)], 0.3, 0.1),   # (0, 4) in the window
             reach_entry(5, [1], [(0.5, 0.0, 0.0)], 0.3, 0.1),                        # 0.5 m off: outside
             reach_entry(6, [2], [(0.0, 0.0, 0.2)], [0.3], [0.1]),                    # 0.2 rad off: outside
             reach_entry(7, [3], [(0.2, -0.2, 0.05)], [0.3], [0.1])]                  # inside (per axis)
    loops = [loop(0, 4), loop(3, 7, offset=(0.5, 0.0, 0.0))]                         # true; false
    m = score_loops(details(loops, loop_reach=reach), reference())
    assert m["overlapping_pairs"] == 4 and m["overlapping_pairs_searched"] == 4
    assert m["overlapping_pairs_in_reach"] == 2 and m["queries_in_reach"] == 2
    assert m["recall_in_reach"] == pytest.approx(1 / 2)        # query 4 found, query 7's loop false
    # pairs no query searched are neither; a run that lists no reach has no reach keys
    m = score_loops(details(loops, loop_reach=reach[:1]), reference())
    assert (m["overlapping_pairs_searched"], m["overlapping_pairs_in_reach"]) == (1, 1)
    assert "recall_in_reach" not in score_loops(details(loops), reference())


@pytest.mark.parametrize("entry, needle", [
    ({"k": 4, "targets": [4], "relative": [[0, 0, 0]], "window_xy_m": 1, "window_yaw_rad": 1}, "earlier one"),
    ({"k": 4, "targets": [0, 1], "relative": [[0, 0, 0]], "window_xy_m": 1, "window_yaw_rad": 1},
     "one \\[x, y, yaw\\] per target"),
    ({"k": 4, "targets": [0], "relative": [[0, 0, 0]], "window_xy_m": 1}, "window_yaw_rad"),
])
def test_reach_contract_violations_name_the_entry(entry, needle):
    with pytest.raises(LoopsError, match=r"loop_reach\[0\].*" + needle):
        score_loops(details([], loop_reach=[entry]), reference(), source="run/summary.json")
