"""The Recording: what every reader produces and every back-end consumes.

All quantities are SI and REP-103 (x forward, y left, yaw counter-clockwise):
metres, radians, seconds. Readers convert at the edge; nothing in here knows
about millimetres or degrees.

A Recording holds
- an odometry stream: ``odom_t`` (N,) [s] strictly increasing, ``odom_pose`` (N, 3) [x m, y m, yaw rad]
  in the odometry frame (odom -> base_link);
- a stream of range readings, each with its own time, sensor index and range:
  ``range_t`` (M,) [s] non-decreasing, ``range_sensor`` (M,) int, ``range_m`` (M,) [m],
  NaN = no echo (nothing detected within the sensor's maximum range);
- the sensor ``ring`` (geometry in the robot frame);
- optional ground truth ``truth_t`` (K,), ``truth_pose`` (K, 3) in a world frame;
- free-form ``metadata`` (source, units converted from, ...) and ``rejected``: readings a reader
  refused by a rule, counted per reason (they are not in the arrays, but they are never silent).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sonarslam.errors import SonarslamError
from sonarslam.factors import se2

RADIATION_ULTRASOUND = 0
RADIATION_INFRARED = 1


class RecordingError(SonarslamError):
    """A Recording (or the file it came from) breaks a rule; the message names the field and the rule."""


@dataclass(frozen=True)
class Sensor:
    """One range sensor, its pose in the robot frame (base_link) and its beam."""

    x_m: float
    y_m: float
    yaw_rad: float
    beam_half_angle_rad: float
    min_range_m: float
    max_range_m: float
    radiation_type: int = RADIATION_ULTRASOUND

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "yaw_rad", "beam_half_angle_rad", "min_range_m", "max_range_m"):
            if not np.isfinite(getattr(self, name)):
                raise RecordingError(f"sensor field {name} must be finite, got {getattr(self, name)}")
        if not 0.0 < self.beam_half_angle_rad < np.pi / 2:
            raise RecordingError(
                f"sensor beam_half_angle_rad must be in (0, pi/2), got {self.beam_half_angle_rad}")
        if not 0.0 <= self.min_range_m < self.max_range_m:
            raise RecordingError(
                f"sensor needs 0 <= min_range_m < max_range_m, got {self.min_range_m}, {self.max_range_m}")
        if self.radiation_type not in (RADIATION_ULTRASOUND, RADIATION_INFRARED):
            raise RecordingError(f"sensor radiation_type must be 0 (ultrasound) or 1 (infrared), "
                                 f"got {self.radiation_type}")


@dataclass(frozen=True)
class Ring:
    """The sensors of a robot, in index order (reading ``range_sensor == i`` is ``sensors[i]``)."""

    name: str
    sensors: tuple[Sensor, ...]

    def __post_init__(self) -> None:
        if len(self.sensors) == 0:
            raise RecordingError(f"ring {self.name!r} has no sensors")
        object.__setattr__(self, "sensors", tuple(self.sensors))

    def __len__(self) -> int:
        return len(self.sensors)

    def poses(self) -> np.ndarray:
        """(S, 3) sensor poses [x m, y m, yaw rad] in the robot frame."""
        return np.array([[s.x_m, s.y_m, s.yaw_rad] for s in self.sensors], dtype=float)

    def beam_half_angles(self) -> np.ndarray:
        return np.array([s.beam_half_angle_rad for s in self.sensors], dtype=float)

    def min_ranges(self) -> np.ndarray:
        return np.array([s.min_range_m for s in self.sensors], dtype=float)

    def max_ranges(self) -> np.ndarray:
        return np.array([s.max_range_m for s in self.sensors], dtype=float)


def _check_1d(name: str, a: np.ndarray, n: int | None = None) -> None:
    if a.ndim != 1:
        raise RecordingError(f"{name} must be 1-D, got shape {a.shape}")
    if n is not None and len(a) != n:
        raise RecordingError(f"{name} has {len(a)} entries but must match {n}")


def _check_increasing(name: str, t: np.ndarray, strict: bool) -> None:
    if not np.all(np.isfinite(t)):
        bad = int(np.flatnonzero(~np.isfinite(t))[0])
        raise RecordingError(f"{name}[{bad}] is {t[bad]}: timestamps must be finite")
    d = np.diff(t)
    bad = np.flatnonzero(d <= 0) if strict else np.flatnonzero(d < 0)
    if len(bad):
        i = int(bad[0])
        rule = "strictly increasing (no duplicates)" if strict else "non-decreasing"
        raise RecordingError(f"{name}[{i + 1}] = {t[i + 1]!r} after {t[i]!r}: timestamps must be {rule}")


def _as_float(name: str, a: Any) -> np.ndarray:
    try:
        return np.asarray(a, dtype=float)
    except (TypeError, ValueError) as e:
        raise RecordingError(f"{name} must be numbers: {e}") from None


def _per_sensor_readings(range_t: Any, ranges: Any, n_sensors: int
                         ) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """(times, sensor indices, ranges) per sensor from either layout of ``Recording.from_arrays``."""
    if not isinstance(ranges, (list, tuple)):           # one (M, S) array: shared times
        t = _as_float("range_t", range_t)
        r = _as_float("ranges", ranges)
        if t.ndim != 1:
            raise RecordingError(f"range_t must be 1-D (M,) with ranges (M, S), got shape {t.shape}")
        if r.shape != (len(t), n_sensors):
            raise RecordingError(f"ranges has shape {r.shape}, must be (len(range_t), sensors of the ring) = "
                                 f"({len(t)}, {n_sensors})")
        return ([t] * n_sensors, [np.full(len(t), i, dtype=np.int64) for i in range(n_sensors)],
                [r[:, i] for i in range(n_sensors)])
    if not isinstance(range_t, (list, tuple)):           # else a list of per-sensor arrays, for both
        raise RecordingError("ranges is a list of per-sensor arrays, so range_t must be a list of one time "
                             "array per sensor too (or give ranges as one (M, S) array with range_t (M,))")
    if len(range_t) != n_sensors or len(ranges) != n_sensors:
        raise RecordingError(f"range_t and ranges have {len(range_t)} and {len(ranges)} per-sensor arrays, "
                             f"the ring has {n_sensors} sensors")
    times, sensors, values = [], [], []
    for i, (ti, ri) in enumerate(zip(range_t, ranges)):
        ti, ri = _as_float(f"range_t[{i}]", ti), _as_float(f"ranges[{i}]", ri)
        if ti.ndim != 1 or ri.shape != ti.shape:
            raise RecordingError(f"sensor {i}: range_t[{i}] has shape {ti.shape} and ranges[{i}] {ri.shape}; "
                                 f"they must be 1-D and of the same length")
        times.append(ti)
        sensors.append(np.full(len(ti), i, dtype=np.int64))
        values.append(ri)
    return times, sensors, values


@dataclass
class Recording:
    odom_t: np.ndarray
    odom_pose: np.ndarray
    range_t: np.ndarray
    range_sensor: np.ndarray
    range_m: np.ndarray
    ring: Ring
    truth_t: np.ndarray | None = None
    truth_pose: np.ndarray | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.odom_t = np.asarray(self.odom_t, dtype=float)
        self.odom_pose = np.asarray(self.odom_pose, dtype=float).reshape(-1, 3)
        self.range_t = np.asarray(self.range_t, dtype=float)
        self.range_sensor = np.asarray(self.range_sensor, dtype=np.int64)
        self.range_m = np.asarray(self.range_m, dtype=float)
        if self.truth_t is not None:
            self.truth_t = np.asarray(self.truth_t, dtype=float)
            self.truth_pose = np.asarray(self.truth_pose, dtype=float).reshape(-1, 3)
        self.validate()

    def validate(self) -> None:
        """Raise RecordingError naming the first broken rule."""
        _check_1d("odom_t", self.odom_t)
        if len(self.odom_t) < 1:
            raise RecordingError("odom_t is empty: a recording needs odometry")
        if self.odom_pose.shape != (len(self.odom_t), 3):
            raise RecordingError(f"odom_pose has shape {self.odom_pose.shape}, "
                                 f"must be ({len(self.odom_t)}, 3) to match odom_t")
        _check_increasing("odom_t", self.odom_t, strict=True)
        if not np.all(np.isfinite(self.odom_pose)):
            bad = int(np.flatnonzero(~np.isfinite(self.odom_pose).all(axis=1))[0])
            raise RecordingError(f"odom_pose[{bad}] = {self.odom_pose[bad]} must be finite")
        _check_1d("range_t", self.range_t)
        _check_1d("range_sensor", self.range_sensor, len(self.range_t))
        _check_1d("range_m", self.range_m, len(self.range_t))
        _check_increasing("range_t", self.range_t, strict=False)
        if len(self.range_sensor) and (self.range_sensor.min() < 0 or self.range_sensor.max() >= len(self.ring)):
            bad = int(np.flatnonzero((self.range_sensor < 0) | (self.range_sensor >= len(self.ring)))[0])
            raise RecordingError(f"range_sensor[{bad}] = {self.range_sensor[bad]} is not a sensor of ring "
                                 f"{self.ring.name!r} (0..{len(self.ring) - 1})")
        finite = np.isfinite(self.range_m)
        if np.any(np.isinf(self.range_m)):
            bad = int(np.flatnonzero(np.isinf(self.range_m))[0])
            raise RecordingError(f"range_m[{bad}] is {self.range_m[bad]}: use NaN for no echo, "
                                 f"infinite ranges have no meaning here")
        if np.any(self.range_m[finite] < 0):
            bad = int(np.flatnonzero(finite & (self.range_m < 0))[0])
            raise RecordingError(f"range_m[{bad}] = {self.range_m[bad]} is negative")
        if self.truth_t is not None:
            _check_1d("truth_t", self.truth_t)
            if self.truth_pose is None or self.truth_pose.shape != (len(self.truth_t), 3):
                raise RecordingError("truth_pose must have shape (len(truth_t), 3)")
            _check_increasing("truth_t", self.truth_t, strict=True)
            if not np.all(np.isfinite(self.truth_pose)):
                raise RecordingError("truth_pose must be finite")

    @classmethod
    def from_arrays(cls, odom_t, odom_pose, range_t, ranges, ring: "Ring | str",
                    truth_t=None, truth_pose=None, metadata: dict[str, Any] | None = None) -> "Recording":
        """A Recording from a robot's own arrays (SI units, REP-103 frames).

        - ``odom_t`` (N,) [s] strictly increasing, ``odom_pose`` (N, 3) [x m, y m, yaw rad] in the
          odometry frame;
        - the ranges [m] (NaN = no echo), in either of two layouts:
          * ``range_t`` (M,) and ``ranges`` (M, S) arrays: every sensor read at the same M times;
          * ``range_t`` and ``ranges`` lists (or tuples) of S 1-D arrays: sensor ``i`` has its own times
            ``range_t[i]`` and ranges ``ranges[i]`` (sensors fired in turn, or at their own rates);
        - ``ring``: a :class:`Ring`, or a preset name / ring YAML path (as ``--ring`` takes);
        - optional ground truth ``truth_t`` (K,), ``truth_pose`` (K, 3) in a world frame.

        The readings are merged in time order (stable: sensor index breaks ties). Raises
        :class:`RecordingError` naming the argument and the rule it breaks.
        """
        if isinstance(ring, str):
            from .rings import load_ring
            ring = load_ring(ring)
        if not isinstance(ring, Ring):
            raise RecordingError(f"ring must be a Ring or a preset name / ring file, got {type(ring).__name__}")
        n_s = len(ring)
        times, sensors, values = _per_sensor_readings(range_t, ranges, n_s)
        t = np.concatenate(times) if times else np.zeros(0)
        idx = np.concatenate(sensors) if sensors else np.zeros(0, dtype=np.int64)
        r = np.concatenate(values) if values else np.zeros(0)
        if not np.all(np.isfinite(t)):
            bad = int(np.flatnonzero(~np.isfinite(t))[0])
            raise RecordingError(f"range_t of sensor {int(idx[bad])} has a non-finite time {t[bad]}")
        order = np.lexsort((idx, t))
        odom_t = _as_float("odom_t", odom_t)
        odom_pose = _as_float("odom_pose", odom_pose)
        if odom_pose.ndim != 2 or odom_pose.shape[1:] != (3,):
            raise RecordingError(f"odom_pose must have shape (N, 3) [x m, y m, yaw rad], got {odom_pose.shape}")
        meta = {"source": "Recording.from_arrays", **(metadata or {})}
        return cls(odom_t, odom_pose, t[order], idx[order], r[order], ring,
                   None if truth_t is None else _as_float("truth_t", truth_t),
                   None if truth_pose is None else _as_float("truth_pose", truth_pose), meta)

    # --- derived views -------------------------------------------------------------------------
    @property
    def n_readings(self) -> int:
        return len(self.range_t)

    @property
    def duration_s(self) -> float:
        t0 = min(self.odom_t[0], self.range_t[0] if self.n_readings else self.odom_t[0])
        t1 = max(self.odom_t[-1], self.range_t[-1] if self.n_readings else self.odom_t[-1])
        return float(t1 - t0)

    def reading_poses(self, t: np.ndarray | None = None, poses: np.ndarray | None = None) -> np.ndarray:
        """(M, 3) robot pose of each reading, interpolated from odometry (or from the given stream)."""
        if t is None:
            t, poses = self.odom_t, self.odom_pose
        return se2.interpolate_poses(self.range_t, t, poses)

    def sensor_poses(self, robot_poses: np.ndarray) -> np.ndarray:
        """(M, 3) world pose of each reading's sensor, given the (M, 3) robot pose of each reading."""
        return se2.compose(robot_poses, self.ring.poses()[self.range_sensor])

    def with_ring(self, ring: Ring) -> "Recording":
        """The same data with another ring (e.g. ``--ring`` overriding a file's geometry)."""
        if len(ring) < (int(self.range_sensor.max()) + 1 if self.n_readings else 0):
            raise RecordingError(f"ring {ring.name!r} has {len(ring)} sensors but the recording uses "
                                 f"sensor index {int(self.range_sensor.max())}")
        return Recording(self.odom_t, self.odom_pose, self.range_t, self.range_sensor, self.range_m, ring,
                         self.truth_t, self.truth_pose, dict(self.metadata), dict(self.rejected))

    def time_slice(self, t0: float, t1: float) -> "Recording":
        """The part of the recording with t0 <= t <= t1 (for small tests and quick looks)."""
        o = (self.odom_t >= t0) & (self.odom_t <= t1)
        r = (self.range_t >= t0) & (self.range_t <= t1)
        tt = tp = None
        if self.truth_t is not None:
            g = (self.truth_t >= t0) & (self.truth_t <= t1)
            tt, tp = self.truth_t[g], self.truth_pose[g]
        return Recording(self.odom_t[o], self.odom_pose[o], self.range_t[r], self.range_sensor[r],
                         self.range_m[r], self.ring, tt, tp, dict(self.metadata), dict(self.rejected))
