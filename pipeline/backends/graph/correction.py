"""Corrected poses at any stamp from the optimised anchors and the odometry since them."""
from __future__ import annotations

import numpy as np

from sonarslam.factors.se2 import between, compose, wrap_angle


def correct_poses(t_query: np.ndarray, odom_query: np.ndarray, t_anchor: np.ndarray, anchor_odom: np.ndarray,
                  anchor_opt: np.ndarray) -> np.ndarray:
    """Corrected poses (N, 3) at ``t_query`` from their odometry poses ``odom_query`` (N, 3).

    With anchors k <= t < k+1: p1 = opt_k (+) (odom_k^-1 (+) odom(t)), p2 likewise from anchor k+1;
    the pose is p1 + a (p2 - p1) (yaw difference wrapped) with a = (t - t_k) / (t_{k+1} - t_k). Exact at
    the anchors; before the first and after the last anchor, the nearest anchor's prediction alone.
    """
    t_query = np.asarray(t_query, dtype=float)
    k = np.clip(np.searchsorted(t_anchor, t_query, side="right") - 1, 0, len(t_anchor) - 1)
    k2 = np.minimum(k + 1, len(t_anchor) - 1)
    p1 = compose(anchor_opt[k], between(anchor_odom[k], odom_query))
    p2 = compose(anchor_opt[k2], between(anchor_odom[k2], odom_query))
    span = t_anchor[k2] - t_anchor[k]
    a = np.where(span > 0, (t_query - t_anchor[k]) / np.where(span > 0, span, 1.0), 0.0)
    a = np.clip(a, 0.0, 1.0)
    out = np.empty_like(p1)
    out[:, :2] = p1[:, :2] + a[:, None] * (p2[:, :2] - p1[:, :2])
    out[:, 2] = wrap_angle(p1[:, 2] + a * wrap_angle(p2[:, 2] - p1[:, 2]))
    return out
