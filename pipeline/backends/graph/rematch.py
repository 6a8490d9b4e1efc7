"""The loops matched again at the solution (``graph.loops.rematch_passes``), before the last solve.

A loop is first measured while the robot drives: the new submap against the old ones near the running
estimate, each side what a few metres of sonar saw, the old side placed by an estimate the loop itself is
about to correct. Its heading is the weak part (on the Freiburg logs most loops judged false were within
0.3 m but 5-10 deg off). At the solution every submap sits where the whole graph puts it, so each loop is
matched again with both of its ends as local maps of ``rematch_span_m`` of path either side of the end's
submap, placed by the solution, from the solution's relative pose in a small window; where the match
holds (``loops.min_inlier_fraction`` of the overlap), it replaces the loop's measurement and keeps its
covariance (the first match's, from one submap: the larger maps' own would be far tighter than their
shared errors allow; measured in docs/experiments.md, 2026-12-22 evening). A loop whose new match fails
keeps its first measurement (the final GNC solve still weighs it).
"""
from __future__ import annotations

import dataclasses
from collections import Counter
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from sonarslam.factors.registration import MatchParams, transform_points
from sonarslam.factors.registration_correlative import match_correlative
from sonarslam.factors.se2 import between

from ..base import usable_cores
from .local_map import LocalMap, local_map
from .matching import overlap_inliers
from .submaps import Submap


def end_map(submaps: list[Submap], poses: np.ndarray, k: int, span_m: float, cell_size_m: float) -> LocalMap:
    """The local map, in anchor k's frame, of the submaps within ``span_m`` of path of submap k (either
    side), placed by ``poses``."""
    start = np.array([s.path_m for s in submaps])
    end = np.array([s.end_path_m for s in submaps])
    idx = np.flatnonzero((end >= start[k] - span_m) & (start <= end[k] + span_m))
    return local_map([submaps[q] for q in idx], between(poses[k], poses[idx]), cell_size_m)


def rematch_loops(submaps: list[Submap], poses: np.ndarray, records, graph_cfg, cell_size_m: float,
                  params: MatchParams, stats: Counter) -> dict[int, np.ndarray]:
    """The new measurement of each loop factor in ``records`` (FactorRecords i -> j) at ``poses`` (the
    solution), as {id(record): i_T_j}; loops whose new match fails are left out. ``graph_cfg``: the
    ``graph`` section; ``params``: the loop matcher's (window and prior replaced here). ``stats`` counts
    the outcomes (summary.json ``loop_rematch``)."""
    lc = graph_cfg.loops
    thr = graph_cfg.submaps.occupied_logodds
    p = dataclasses.replace(params, window_xy_m=lc.rematch_window_xy_m, window_yaw_rad=lc.rematch_window_yaw_rad,
                            prior_sigma_xy_m=None, min_inlier_fraction=0.0)
    # the end map of every anchor a loop ends at, and its occupied points (numpy, one thread) ...
    maps: dict[int, tuple[LocalMap, np.ndarray]] = {}
    for k in sorted({r.i for r in records} | {r.j for r in records}):
        lm = end_map(submaps, poses, k, lc.rematch_span_m, cell_size_m)
        maps[k] = (lm, lm.points(thr))

    def one(rec) -> tuple[str, np.ndarray | None]:
        """The outcome of one loop's rematch and its new measurement (None where it keeps the first)."""
        (target, tgt), (_, src) = maps[rec.i], maps[rec.j]
        if len(src) < p.min_source_points or len(tgt) < p.min_target_points:
            return "kept_too_few_points", None
        r = match_correlative(src, tgt, between(poses[rec.i], poses[rec.j]), p, covariance=False)
        if not r.ok:
            return f"kept_{r.reason}", None
        frac, n_over = overlap_inliers(target, transform_points(r.pose, src), tgt, p.inlier_distance_m)
        if n_over < p.min_source_points or frac < lc.min_inlier_fraction:
            return "kept_low_inlier_fraction", None
        return "rematched", r.pose.copy()

    # ... then the matches, independent of each other, on the cores this process may use (the compiled
    # kernels release the GIL; in `heading: auto` the other run has often finished by now): the same
    # results in the same order however many threads
    with ThreadPoolExecutor(max_workers=_threads(len(records))) as pool:
        outcomes = list(pool.map(one, records))
    out: dict[int, np.ndarray] = {}
    for rec, (outcome, pose) in zip(records, outcomes):
        stats[outcome] += 1
        if pose is not None:
            out[id(rec)] = pose
    return out


def _threads(n_jobs: int) -> int:
    """Threads for ``n_jobs`` matches: the cores this process may run on, at most 2 (this machine's count;
    more gave nothing to measure here), at least 1."""
    return max(1, min(usable_cores(), 2, n_jobs))
