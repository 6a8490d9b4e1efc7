"""Preparing the odometry stream: despiking, and a known heading drift per metre removed. (The drift is
estimated in the graph, graph.odometry.calibration; the first generation's search for the drift that makes
long submaps sharpest is gone: docs/experiments.md, "A loop-free drift bootstrap".)"""
from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np


from ...recording import Recording
from sonarslam.factors.se2 import wrap_angle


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


def prepare_odometry(recording: Recording, config, bias_rad_per_m: Optional[float] = None
                     ) -> tuple[Recording, dict]:
    """The recording the graph works on: odometry despiked and a known heading drift removed if so
    configured (``odometry.despike``, ``odometry.yaw_bias_rad_per_m``), and what was done.
    ``bias_rad_per_m`` given: that drift is removed instead of the configured one."""
    g = config.graph
    info: dict = {}
    rec = recording
    if g.odometry.despike and len(rec.odom_t) >= 3:
        keep = despike_odometry(rec.odom_pose, g.odometry.despike_tolerance_m, g.odometry.despike_tolerance_rad)
        info["odometry_despiked"] = int(np.sum(~keep))
        rec = dataclasses.replace(rec, odom_t=rec.odom_t[keep], odom_pose=rec.odom_pose[keep])
    bias = float(g.odometry.yaw_bias_rad_per_m) if bias_rad_per_m is None else float(bias_rad_per_m)
    if bias != 0.0:
        rec = dataclasses.replace(rec, odom_pose=correct_yaw_bias(rec.odom_pose, bias))
    info["odometry_yaw_bias_rad_per_m"] = bias
    return rec, info
