"""Preparing the odometry stream: despiking, and a heading drift per metre removed (given, or estimated from
the sharpness of long submaps)."""
from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

from sonarslam.factors.odometry import path_increments

from ...recording import Recording
from sonarslam.factors.se2 import wrap_angle
from .submaps import build_submaps


def despike_odometry(poses: np.ndarray, tol_m: float, tol_rad: float, rounds: int = 20) -> np.ndarray:
    """(N,) bool: the odometry samples to keep. A sample is dropped when the path via it exceeds the direct
    path between its kept neighbours by more than ``tol_m``, or its heading changes by more than ``tol_rad``
    beyond the direct change: a sample that leaves the path and comes back (out of order in time). Never
    two neighbours in one round (a spike is one sample; its neighbours are judged again in the next
    round); the first and last samples are always kept. A genuine reversal of direction loses its one
    turning sample too, so this is for logs whose stamps are known to be jittered."""
    poses = np.asarray(poses, dtype=float)
    keep = np.ones(len(poses), dtype=bool)
    for _ in range(rounds):
        idx = np.flatnonzero(keep)
        if len(idx) < 3:
            break
        a, b, c = poses[idx[:-2]], poses[idx[1:-1]], poses[idx[2:]]
        via = np.hypot(*(b[:, :2] - a[:, :2]).T) + np.hypot(*(c[:, :2] - b[:, :2]).T)
        direct = np.hypot(*(c[:, :2] - a[:, :2]).T)
        via_yaw = np.abs(wrap_angle(b[:, 2] - a[:, 2])) + np.abs(wrap_angle(c[:, 2] - b[:, 2]))
        direct_yaw = np.abs(wrap_angle(c[:, 2] - a[:, 2]))
        bad = (via > direct + tol_m) | (via_yaw > direct_yaw + tol_rad)
        bad &= ~np.r_[False, bad[:-1]]
        if not bad.any():
            break
        keep[idx[1:-1][bad]] = False
    return keep


def correct_yaw_bias(poses: np.ndarray, bias_rad_per_m: float) -> np.ndarray:
    """Odometry (N, 3) with ``bias_rad_per_m`` times the path travelled added to the heading, the positions
    re-integrated: the step from sample k to k+1 (in the world frame) is rotated by bias * s_k, s_k the path
    up to sample k, which is composing the original body-frame steps onto the corrected headings."""
    poses = np.asarray(poses, dtype=float)
    out = poses.copy()
    if bias_rad_per_m == 0.0 or len(poses) < 2:
        return out
    d = np.diff(poses[:, :2], axis=0)
    s = np.r_[0.0, np.cumsum(np.hypot(d[:, 0], d[:, 1]))]
    a = bias_rad_per_m * s[:-1]
    ca, sa = np.cos(a), np.sin(a)
    rot = np.c_[ca * d[:, 0] - sa * d[:, 1], sa * d[:, 0] + ca * d[:, 1]]
    out[1:, :2] = poses[0, :2] + np.cumsum(rot, axis=0)
    out[:, 2] = wrap_angle(poses[:, 2] + bias_rad_per_m * s)
    return out


def map_blur(recording: Recording, config, bias_rad_per_m: float) -> int:
    """Cells of positive log-odds in the long submaps (``odometry_yaw_bias_window_m`` of path each, no
    rotation or count limit) of ``recording`` with its odometry corrected by ``bias_rad_per_m``: the
    fewer, the sharper (a wall seen twice under a wrong heading drift lies in two places)."""
    cal = config.model_copy(deep=True)
    g = cal.graph
    g.submaps.max_distance_m = g.odometry.yaw_bias_window_m
    g.submaps.max_rotation_rad = 1e9
    g.submaps.maturity_readings = 10 ** 9
    g.lines.enabled = False
    rec = dataclasses.replace(recording, odom_pose=correct_yaw_bias(recording.odom_pose, bias_rad_per_m))
    return int(sum(np.count_nonzero(sm.logodds > 0) for sm in build_submaps(rec, cal)))


def estimate_yaw_bias(recording: Recording, config) -> tuple[float, dict[float, int]]:
    """The heading drift per metre whose long submaps are sharpest (``map_blur``), searched over the first
    ``odometry_yaw_bias_path_m`` of path on a grid of ``odometry_yaw_bias_step_rad_per_m`` within
    +-``odometry_yaw_bias_max_rad_per_m``; the minimum refined by the vertex of the parabola through it
    and its two neighbours (at the grid's edge: the edge). Returns the bias and every candidate's blur.

    The range must stay small against the window: a drift that turns a window's path by much more than
    a right angle folds the path onto itself and piles every reading up, the degenerate sharpest map
    (measured on intel with 20 m windows and +-6 deg/m: the blur falls all the way to -6 deg/m)."""
    g = config.graph
    cum, _ = path_increments(recording.odom_pose)
    stop = int(np.searchsorted(cum, g.odometry.yaw_bias_path_m, side="right"))
    stop = max(stop, min(2, len(cum)))
    t_end = recording.odom_t[stop - 1]
    mr = recording.range_t <= t_end
    head = dataclasses.replace(recording, odom_t=recording.odom_t[:stop], odom_pose=recording.odom_pose[:stop],
                               range_t=recording.range_t[mr], range_sensor=recording.range_sensor[mr],
                               range_m=recording.range_m[mr])
    step = g.odometry.yaw_bias_step_rad_per_m
    n = int(np.floor(g.odometry.yaw_bias_max_rad_per_m / step + 1e-9))
    grid = np.arange(-n, n + 1) * step
    blur = np.array([map_blur(head, config, float(b)) for b in grid], dtype=float)
    scores = {float(b): int(v) for b, v in zip(grid, blur)}
    k = int(np.argmin(blur))
    if 0 < k < len(grid) - 1:
        y0, y1, y2 = blur[k - 1], blur[k], blur[k + 1]
        den = y0 - 2.0 * y1 + y2
        off = 0.5 * (y0 - y2) / den if den > 0 else 0.0
        return float(grid[k] + np.clip(off, -0.5, 0.5) * step), scores
    return float(grid[k]), scores


def prepare_odometry(recording: Recording, config, bias_rad_per_m: Optional[float] = None
                     ) -> tuple[Recording, dict]:
    """The recording the graph works on: odometry despiked and its heading drift corrected if so
    configured (``odometry_despike``, ``odometry_yaw_bias_*``), and what was done. ``bias_rad_per_m``
    given: that drift is removed instead of the configured (or estimated) one."""
    g = config.graph
    info: dict = {}
    rec = recording
    if g.odometry.despike and len(rec.odom_t) >= 3:
        keep = despike_odometry(rec.odom_pose, g.odometry.despike_tolerance_m, g.odometry.despike_tolerance_rad)
        info["odometry_despiked"] = int(np.sum(~keep))
        rec = dataclasses.replace(rec, odom_t=rec.odom_t[keep], odom_pose=rec.odom_pose[keep])
    bias = float(g.odometry.yaw_bias_rad_per_m) if bias_rad_per_m is None else float(bias_rad_per_m)
    if bias_rad_per_m is None and g.odometry.yaw_bias_auto and rec.n_readings:
        est, scores = estimate_yaw_bias(rec, config)
        info["odometry_yaw_bias_estimated_rad_per_m"] = est
        info["odometry_yaw_bias_blur"] = {f"{k:.5f}": v for k, v in scores.items()}
        bias += est
    if bias != 0.0:
        rec = dataclasses.replace(rec, odom_pose=correct_yaw_bias(rec.odom_pose, bias))
    info["odometry_yaw_bias_rad_per_m"] = bias
    return rec, info
