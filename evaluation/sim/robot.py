"""A differential-drive robot: true motion along waypoints, and odometry from simulated wheel encoders.

Motion (``plan_waypoints``): *turn in place, then drive straight*. The robot starts on the first
waypoint facing the second (or ``start_yaw_rad``); at every later waypoint it stops, turns in place
at ``turn_rate_radps`` towards the next one, and drives the leg at ``speed_mps``. Velocity changes are
instantaneous (no acceleration limits). We chose this over smooth pursuit because the true path is
then known in closed form at any time (no integration error in the ground truth) and because turning
on the spot is where a wrong wheelbase shows in real odometry.

The motion is a ``Trajectory``: phases of constant linear and angular velocity (v, w), evaluated
exactly at any time (vectorised), with the cumulative ground distance rolled by each wheel.

Odometry (``simulate_odometry``) reproduces how encoder odometry drifts:
- each wheel's true radius differs from the nominal one (``radius_error_left/right``: true =
  nominal * (1 + e)), so on a straight leg the computed heading turns at (e_L - e_R) / wheelbase
  rad per metre: a heading error that grows with distance and makes position error grow with the
  square of the distance;
- the true wheelbase differs from the one odometry uses (``wheelbase_error``: true = nominal * (1 + e)),
  so every turn in place is over- or under-estimated by the fraction e;
- random slip: each wheel's rotation over one odometry period is the rolled distance / true radius
  times (1 + slip_std * N(0, 1)) (independent per wheel and period);
- encoder quantisation: ``ticks_per_rev`` ticks per wheel revolution (the thesis robot: 500-pulse
  encoders on the motor shaft of a 52:2 gearbox = 13000 per wheel revolution; 0 = no quantisation).
Odometry integrates the tick increments with the nominal radius and wheelbase (midpoint rule), starting
at the true start pose, so the odometry frame coincides with the world frame at t = 0. With zero
systematic error and no slip it equals the truth up to the encoder resolution.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sonarslam.factors.se2 import wrap_angle
from sonarslam.errors import SonarslamError


class RobotError(SonarslamError):
    """Bad waypoints or robot parameters; the message names the field and the rule."""


@dataclass(frozen=True)
class Trajectory:
    """Piecewise constant-velocity motion.

    Phase k starts at ``t0[k]`` [s] from ``pose0[k]`` [x, y, yaw] and moves at ``v[k]`` [m/s],
    ``w[k]`` [rad/s] until ``t0[k + 1]`` (the last phase until ``t_end``).
    """

    t0: np.ndarray
    pose0: np.ndarray
    v: np.ndarray
    w: np.ndarray
    t_end: float

    @property
    def duration_s(self) -> float:
        return float(self.t_end - self.t0[0])

    def _phase(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.clip(np.asarray(t, dtype=float), self.t0[0], self.t_end)
        k = np.clip(np.searchsorted(self.t0, t, side="right") - 1, 0, len(self.t0) - 1)
        return k, t - self.t0[k]

    @staticmethod
    def _advance(pose: np.ndarray, v: np.ndarray, w: np.ndarray, tau: np.ndarray) -> np.ndarray:
        th0 = pose[..., 2]
        th = th0 + w * tau
        straight = np.abs(w) < 1e-12
        w_safe = np.where(straight, 1.0, w)
        # Exact arc: x = x0 + v/w (sin th - sin th0), y = y0 - v/w (cos th - cos th0); straight if w = 0.
        dx = np.where(straight, v * tau * np.cos(th0), v / w_safe * (np.sin(th) - np.sin(th0)))
        dy = np.where(straight, v * tau * np.sin(th0), -v / w_safe * (np.cos(th) - np.cos(th0)))
        return np.stack([pose[..., 0] + dx, pose[..., 1] + dy, wrap_angle(th)], axis=-1)

    def poses(self, t: np.ndarray) -> np.ndarray:
        """(N, 3) true poses at times ``t`` (held at the ends outside [t0[0], t_end])."""
        k, tau = self._phase(t)
        return self._advance(self.pose0[k], self.v[k], self.w[k], tau)

    def wheel_distances(self, t: np.ndarray, wheelbase_m: float) -> np.ndarray:
        """(N, 2) signed ground distance rolled by the left and right wheel since the start [m]."""
        rate = np.stack([self.v - self.w * wheelbase_m / 2, self.v + self.w * wheelbase_m / 2], axis=1)
        dur = np.diff(np.append(self.t0, self.t_end))
        cum = np.vstack([np.zeros((1, 2)), np.cumsum(rate * dur[:, None], axis=0)[:-1]])
        k, tau = self._phase(t)
        return cum[k] + rate[k] * tau[:, None]

    def distance_travelled(self, t: np.ndarray) -> np.ndarray:
        """(N,) path length of the robot's centre since the start [m]."""
        return self.wheel_distances(t, 0.0)[:, 0]

    def truncated(self, t_end: float) -> "Trajectory":
        """The same motion stopped at ``t_end`` (phases after it dropped)."""
        t_end = float(min(t_end, self.t_end))
        if t_end <= self.t0[0]:
            raise RobotError(f"cannot truncate a trajectory starting at {self.t0[0]} s to end at {t_end} s")
        n = int(np.searchsorted(self.t0, t_end, side="left"))
        return Trajectory(self.t0[:n], self.pose0[:n], self.v[:n], self.w[:n], t_end)


def plan_waypoints(waypoints: np.ndarray, speed_mps: float, turn_rate_radps: float,
                   start_yaw_rad: float | None = None) -> Trajectory:
    """Turn-in-place-then-drive motion through ``waypoints`` (W, 2) [m] (see the module docstring)."""
    wp = np.asarray(waypoints, dtype=float)
    if wp.ndim != 2 or wp.shape[1] != 2 or len(wp) < 2:
        raise RobotError(f"waypoints must have shape (W >= 2, 2), got {wp.shape}")
    if not np.all(np.isfinite(wp)):
        raise RobotError("waypoints must be finite")
    if not (np.isfinite(speed_mps) and speed_mps > 0):
        raise RobotError(f"speed_mps must be positive, got {speed_mps}")
    if not (np.isfinite(turn_rate_radps) and turn_rate_radps > 0):
        raise RobotError(f"turn_rate_radps must be positive, got {turn_rate_radps}")
    legs = np.diff(wp, axis=0)
    length = np.hypot(legs[:, 0], legs[:, 1])
    if np.any(length <= 0):
        k = int(np.flatnonzero(length <= 0)[0])
        raise RobotError(f"waypoints[{k}] and waypoints[{k + 1}] coincide: every leg needs a length")
    heading = np.arctan2(legs[:, 1], legs[:, 0])
    yaw = float(heading[0] if start_yaw_rad is None else start_yaw_rad)
    t, pose = 0.0, np.array([wp[0, 0], wp[0, 1], yaw])
    t0, pose0, v, w = [], [], [], []
    for k in range(len(legs)):
        turn = float(wrap_angle(heading[k] - pose[2]))
        if abs(turn) > 1e-12:
            dt = abs(turn) / turn_rate_radps
            t0.append(t), pose0.append(pose.copy()), v.append(0.0), w.append(np.sign(turn) * turn_rate_radps)
            t += dt
            pose = np.array([pose[0], pose[1], heading[k]])
        dt = length[k] / speed_mps
        t0.append(t), pose0.append(pose.copy()), v.append(speed_mps), w.append(0.0)
        t += dt
        pose = np.array([wp[k + 1, 0], wp[k + 1, 1], heading[k]])
    return Trajectory(np.array(t0), np.array(pose0), np.array(v), np.array(w), t)


@dataclass(frozen=True)
class OdometryModel:
    """Wheel-encoder odometry and its errors (see the module docstring)."""

    wheel_radius_m: float = 0.08        # thesis robot: 160 mm wheels
    wheelbase_m: float = 0.40           # not given in the thesis; a 25 kg indoor robot
    ticks_per_rev: int = 13000          # 500 pulses/rev on the motor shaft x 52:2 gearbox
    # Defaults: an uncalibrated robot, wheel radii 0.1 % apart and the wheelbase 1 % off, chosen so that
    # odometry-only maps are visibly distorted over the thesis' 40 m runs (as in its section 5.2.2) while
    # the drift within one short-term map (a few cm of travel) stays far inside the +-1 cell / +-3 deg search.
    radius_error_left: float = 0.0005   # true left radius = nominal * (1 + e)
    radius_error_right: float = -0.0005
    wheelbase_error: float = 0.01       # true wheelbase = nominal * (1 + e)
    slip_std: float = 0.01              # per wheel and odometry period, fraction of the rotation

    def __post_init__(self) -> None:
        for name in ("wheel_radius_m", "wheelbase_m"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise RobotError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("radius_error_left", "radius_error_right", "wheelbase_error"):
            if not (np.isfinite(getattr(self, name)) and abs(getattr(self, name)) < 0.5):
                raise RobotError(f"{name} must be a fraction in (-0.5, 0.5), got {getattr(self, name)}")
        if not (np.isfinite(self.slip_std) and 0 <= self.slip_std < 0.5):
            raise RobotError(f"slip_std must be in [0, 0.5), got {self.slip_std}")
        if int(self.ticks_per_rev) != self.ticks_per_rev or self.ticks_per_rev < 0:
            raise RobotError(f"ticks_per_rev must be a non-negative integer, got {self.ticks_per_rev}")


def simulate_odometry(traj: Trajectory, t: np.ndarray, model: OdometryModel,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Encoder readings and integrated odometry at times ``t`` (N,).

    Returns ``wheel_rotation`` (N, 2) [left, right] as counted by the encoders (ticks, or radians when
    ``ticks_per_rev`` is 0) and ``odom_pose`` (N, 3) starting at the true pose at ``t[0]``.
    """
    t = np.asarray(t, dtype=float)
    b_true = model.wheelbase_m * (1.0 + model.wheelbase_error)
    r_true = model.wheel_radius_m * (1.0 + np.array([model.radius_error_left, model.radius_error_right]))
    s = traj.wheel_distances(t, b_true)                      # true ground distance per wheel
    dphi = np.diff(s, axis=0) / r_true                        # wheel rotation per period [rad]
    if model.slip_std > 0:
        dphi = dphi * (1.0 + model.slip_std * rng.standard_normal(dphi.shape))
    phi = np.vstack([np.zeros((1, 2)), np.cumsum(dphi, axis=0)])
    if model.ticks_per_rev:
        counts = np.floor(phi * model.ticks_per_rev / (2 * np.pi)).astype(np.int64)
        dist = np.diff(counts, axis=0) * (2 * np.pi * model.wheel_radius_m / model.ticks_per_rev)
    else:
        counts = phi
        dist = np.diff(phi, axis=0) * model.wheel_radius_m
    ds = dist.mean(axis=1)
    dth = (dist[:, 1] - dist[:, 0]) / model.wheelbase_m
    start = traj.poses(t[:1])[0]
    th = start[2] + np.concatenate([[0.0], np.cumsum(dth)])
    mid = th[:-1] + dth / 2
    x = start[0] + np.concatenate([[0.0], np.cumsum(ds * np.cos(mid))])
    y = start[1] + np.concatenate([[0.0], np.cumsum(ds * np.sin(mid))])
    return counts, np.stack([x, y, wrap_angle(th)], axis=1)
