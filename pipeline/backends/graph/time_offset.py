"""The odometry's time offset against the range readings, estimated from the readings themselves.

A log whose range readings and odometry are stamped by different clocks or at different points of their
paths (at receipt, after a serial link or a driver's filter) places every reading taken while the robot
turns at the heading of another moment: a turn at omega rad/s and an offset of d seconds rotates those
readings by omega d (at 40 deg/s and 0.14 s, 5.6 deg), and the submaps of turns blur. Readings of one
stretch of wall taken before, during and after a turn agree only under the right offset. d > 0: the
odometry is stamped d early against the readings (equally: the readings d late).

The estimate: echoes below ``ECHO_MAX_RANGE_M`` in the ``WINDOW_S`` windows in which the odometry turns by
at least ``WINDOW_MIN_TURN_RAD``; for a candidate offset d the odometry is read at t - d for a reading at t
(the odometry stamps moved by +d), every echo's end point is placed, and the score is the mean distance of
the end points of readings taken while turning (at least ``MIN_RATE_RAD_S``) to the nearest end point of
another moment of the same window (at least ``MIN_GAP_S`` apart), capped at ``REACH_M``. Offsets on a coarse grid over +-``max_s``, then on a fine one about the best; the
best is applied when it is inside the grid and the paired t statistic of the per-window scores (best minus
zero offset) is below ``-MIN_T`` (a difference no window-to-window noise explains). No ground truth and no
per-log number: the same rule for every log (docs/experiments.md, 2026-12-22 afternoon, measured against
the relations of the Freiburg logs: fr079 0.14 s, aces 0.08 s, intel 0).
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from sonarslam.factors.se2 import compose, interpolate_poses

from ...recording import Recording
from ..base import usable_cores

ECHO_MAX_RANGE_M = 3.0       # end points of echoes up to this range
WINDOW_S = 8.0               # a stretch over which the odometry is good to a few centimetres
WINDOW_MIN_TURN_RAD = 0.5    # windows that turn less say nothing about a time offset
MIN_GAP_S = 1.0              # neighbours from another moment: at least this far apart in time
REACH_M = 0.3                # a nearest distance is capped here (a wall seen once has no partner)
MAX_POINTS = 40000           # end points used at most (evenly spaced in time)
MIN_RATE_RAD_S = 0.3         # end points scored: of readings taken while turning at least this fast
COARSE_STEP_S = 0.05
FINE_STEP_S = 0.01
MIN_T = 3.0
MIN_WINDOWS = 10


def _echo_points(rec: Recording):
    """Stamps, sensor poses in the robot frame, ranges and window index of the echoes of turning windows,
    which of them are scored (taken while turning) and the scored ones' index among the windows they fall
    in (0 .. windows - 1); None without echoes."""
    max_r = np.minimum(rec.ring.max_ranges()[rec.range_sensor] - 1e-6, ECHO_MAX_RANGE_M)
    ok = np.isfinite(rec.range_m) & (rec.range_m < max_r) & (rec.range_m > 0)
    t, s, r = rec.range_t[ok], rec.range_sensor[ok], rec.range_m[ok]
    if len(t) == 0:
        return None
    w = np.floor((t - t[0]) / WINDOW_S).astype(np.int64)
    odom_yaw = np.unwrap(rec.odom_pose[:, 2])
    yaw = np.interp(t, rec.odom_t, odom_yaw)
    n_w = int(w.max()) + 1
    lo = np.full(n_w, np.inf)
    hi = np.full(n_w, -np.inf)
    np.minimum.at(lo, w, yaw)
    np.maximum.at(hi, w, yaw)
    turn = np.where(np.isfinite(lo), hi - lo, 0.0)
    use = turn[w] >= WINDOW_MIN_TURN_RAD
    idx = np.flatnonzero(use)
    if len(idx) > MAX_POINTS:
        idx = idx[np.round(np.linspace(0, len(idx) - 1, MAX_POINTS)).astype(np.int64)]
    # the end points scored: those of readings taken while turning (the others do not move with d)
    rate = np.abs(np.interp(t[idx] + 0.25, rec.odom_t, odom_yaw)
                  - np.interp(t[idx] - 0.25, rec.odom_t, odom_yaw)) / 0.5
    scored = rate >= MIN_RATE_RAD_S
    window_of_scored = np.unique(w[idx][scored], return_inverse=True)[1]
    return t[idx], rec.ring.poses()[s[idx]], r[idx], w[idx], scored, window_of_scored


def _window_scores(rec: Recording, pts, d: float) -> np.ndarray:
    """The mean capped nearest distance per window with the odometry read at t - d."""
    t, sp, r, w, q, inv = pts
    p = compose(interpolate_poses(t - d, rec.odom_t, rec.odom_pose), sp)
    ep = p[:, :2] + r[:, None] * np.c_[np.cos(p[:, 2]), np.sin(p[:, 2])]
    # one tree, windows kept apart by a third coordinate (revisits of a place in other windows would
    # otherwise fill the k nearest)
    xyw = np.c_[ep, w * (10.0 * REACH_M)]
    dist, nb = cKDTree(xyw).query(xyw[q], k=8, distance_upper_bound=REACH_M, workers=usable_cores())
    found = np.isfinite(dist)
    other = np.abs(t[np.where(found, nb, 0)] - t[q][:, None])
    ok = found & (other >= MIN_GAP_S)
    best = np.where(ok, dist, REACH_M).min(axis=1)
    return np.bincount(inv, best) / np.bincount(inv)


def estimate_time_offset(rec: Recording, max_s: float = 0.5) -> dict:
    """The odometry's time offset [s] (module docstring): ``offset_s`` (the best on the grid), ``applied``
    (whether it passes the test), ``t`` (its paired t statistic against zero), ``windows``, ``points``,
    and ``reason`` where it is not applied."""
    out = {"offset_s": 0.0, "applied": False, "t": float("nan"), "windows": 0, "points": 0}
    pts = _echo_points(rec) if rec.n_readings and len(rec.odom_t) >= 2 else None
    if pts is None:
        return {**out, "reason": "no echoes"}
    n_win = int(pts[5].max()) + 1 if len(pts[5]) else 0
    out.update(windows=n_win, points=int(len(pts[0])), scored=int(pts[4].sum()))
    if n_win < MIN_WINDOWS:
        return {**out, "reason": f"fewer than {MIN_WINDOWS} turning windows"}
    cache: dict[float, np.ndarray] = {}

    def score(d: float) -> np.ndarray:
        d = round(float(d), 6)
        if d not in cache:
            cache[d] = _window_scores(rec, pts, d)
        return cache[d]

    n_coarse = int(round(max_s / COARSE_STEP_S))
    coarse = COARSE_STEP_S * np.arange(-n_coarse, n_coarse + 1)
    d0 = coarse[int(np.argmin([score(d).mean() for d in coarse]))]
    n_fine = int(round(COARSE_STEP_S / FINE_STEP_S))
    fine = np.clip(d0 + FINE_STEP_S * np.arange(-n_fine + 1, n_fine), coarse[0], coarse[-1])
    means = [score(d).mean() for d in fine]
    d_best = float(fine[int(np.argmin(means))])
    diff = score(d_best) - score(0.0)
    sd = float(np.std(diff, ddof=1))
    t_stat = float(np.mean(diff) / (sd / np.sqrt(len(diff)))) if sd > 0 else 0.0
    out.update(offset_s=round(d_best, 6), t=t_stat,
               score_zero=float(score(0.0).mean()), score_best=float(score(d_best).mean()))
    if abs(d_best) >= coarse[-1] - 1e-9:
        return {**out, "reason": "the best offset is at the edge of the search"}
    if not t_stat < -MIN_T:
        return {**out, "reason": f"not better than zero beyond t = -{MIN_T:g}"}
    out["applied"] = d_best != 0.0
    return out


def align_odometry_time(rec: Recording, odometry_cfg, online: bool = False) -> tuple[Recording, dict]:
    """``rec`` with its odometry stamps moved by the configured offset (``graph.odometry.time_offset_s``: a
    number, or ``auto`` for ``estimate_time_offset``), and what was done (summary.json
    ``odometry_time_offset``). The corrected trajectory then comes at the moved stamps. ``online``: ``auto``
    is no offset (the estimate needs the whole log; the live mapper runs so too)."""
    setting = odometry_cfg.time_offset_s
    if setting == "auto" and online:
        return rec, {"offset_s": 0.0, "applied": False, "reason": "online mode: the estimate needs the whole log"}
    if setting == "auto":
        info = estimate_time_offset(rec, odometry_cfg.time_offset_max_s)
        d = info["offset_s"] if info["applied"] else 0.0
    else:
        d = float(setting)
        info = {"offset_s": d, "applied": d != 0.0, "given": True}
    if d == 0.0:
        return rec, info
    return dataclasses.replace(rec, odom_t=rec.odom_t + d), info

