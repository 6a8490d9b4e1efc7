"""SE(2) maths on (..., 3) arrays [x m, y m, yaw rad] (REP-103: x forward, y left, yaw counter-clockwise).

The core of the frames every layer uses: the readers, back-ends, simulator and metrics all compose and
compare poses with these. Pure numpy; imports nothing of the package but its error base class.
"""
from __future__ import annotations

import numpy as np

from sonarslam.errors import SonarslamError


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """SE(2) composition a (+) b for (..., 3) arrays: b expressed in a's frame, returned in a's parent."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return np.stack([x, y, wrap_angle(a[..., 2] + b[..., 2])], axis=-1)


def inverse(a: np.ndarray) -> np.ndarray:
    """SE(2) inverse for (..., 3) arrays."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = -c * a[..., 0] - s * a[..., 1]
    y = s * a[..., 0] - c * a[..., 1]
    return np.stack([x, y, wrap_angle(-a[..., 2])], axis=-1)


def between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """SE(2) relative pose a^-1 (+) b: b expressed in the frame of a."""
    return compose(inverse(a), b)


def interpolate_poses(t_query: np.ndarray, t: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Poses at ``t_query`` by linear interpolation of x, y and the unwrapped yaw of ``poses`` at ``t``.

    Queries outside [t[0], t[-1]] are held at the end poses (a reading a few ms before the first
    odometry message is placed at the first pose rather than extrapolated).
    """
    t_query = np.asarray(t_query, dtype=float)
    t = np.asarray(t, dtype=float)
    poses = np.asarray(poses, dtype=float)
    if len(t) == 0:
        raise SonarslamError("cannot interpolate poses: the pose stream is empty")
    if len(t) == 1:
        return np.repeat(poses[:1], len(t_query), axis=0)
    yaw = np.unwrap(poses[:, 2])
    out = np.empty((len(t_query), 3))
    out[:, 0] = np.interp(t_query, t, poses[:, 0])
    out[:, 1] = np.interp(t_query, t, poses[:, 1])
    out[:, 2] = wrap_angle(np.interp(t_query, t, yaw))
    return out


__all__ = ["between", "compose", "interpolate_poses", "inverse", "wrap_angle"]
