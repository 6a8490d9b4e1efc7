"""Odometry factors: the relative pose between consecutive anchors and its noise.

The covariance grows with what was travelled between the anchors, as a random walk (variance linear in
distance and in rotation), plus a floor:

    var_x = var_y = floor_xy^2 + k_xy * d                 [m^2]
    var_yaw       = floor_yaw^2 + k_yaw_d * d + k_yaw_r * |rotation|   [rad^2]

``d`` is the path length and ``|rotation|`` the summed absolute heading change of the odometry between
the anchors (not the net change: a turn back and forth still slips). The coefficients are parameters of
``GraphConfig``; their defaults are justified there.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class OdometryNoise:
    floor_xy_m: float = 0.005
    xy_var_m2_per_m: float = 4e-4
    floor_yaw_rad: float = 0.002
    yaw_var_rad2_per_m: float = 1e-4
    yaw_var_rad2_per_rad: float = 4e-4

    def __post_init__(self) -> None:
        for k, v in self.__dict__.items():
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"OdometryNoise.{k} must be finite and >= 0, got {v}")
        if self.floor_xy_m <= 0 or self.floor_yaw_rad <= 0:
            raise ValueError("OdometryNoise floors must be > 0 (a zero variance makes the graph singular)")

    def covariance(self, distance_m: float, rotation_rad: float) -> np.ndarray:
        """3x3 diagonal covariance over (x, y, yaw) in the frame of the later anchor."""
        vxy = self.floor_xy_m ** 2 + self.xy_var_m2_per_m * distance_m
        vyaw = (self.floor_yaw_rad ** 2 + self.yaw_var_rad2_per_m * distance_m
                + self.yaw_var_rad2_per_rad * abs(rotation_rad))
        return np.diag([vxy, vxy, vyaw])


def path_length(poses: np.ndarray) -> np.ndarray:
    """(N,) cumulative path length [m] along the positions of (N, 2+) poses: 0 at the first one."""
    poses = np.asarray(poses, dtype=float)
    step = np.hypot(np.diff(poses[:, 0]), np.diff(poses[:, 1]))
    return np.r_[0.0, np.cumsum(step)]


def path_increments(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative path length [m] and cumulative absolute rotation [rad] along (N, 3) poses."""
    poses = np.asarray(poses, dtype=float)
    dyaw = np.abs((np.diff(poses[:, 2]) + np.pi) % (2 * np.pi) - np.pi)
    return path_length(poses), np.r_[0.0, np.cumsum(dyaw)]
