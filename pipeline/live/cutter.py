"""Submaps cut as readings arrive: the incremental equivalent of ``graph.submaps.build_submaps``.

``SubmapCutter`` keeps the odometry and readings seen so far and, once a reading's pose is known (an
odometry sample later than it has arrived), the per-reading quantities ``build_submaps`` derives from the
whole recording: the interpolated odometry pose, cumulative path and rotation, the ``spaced_readings``
selection and the far-echo flag. Each is computed with the same arithmetic in the same order as the batch
(cumulative sums carried across chunks, ``np.unwrap`` replicated), so the values are bit-identical to the
batch's; a submap is closed by the same rule (``submaps.submap_end``) and fused by the same function
(``submaps.make_submap``), so the Submap objects are the batch's.

A submap [s, e) is known to be closed when reading e, the first reading of the next submap, has its pose;
at the end of the input (``finish``) every remaining reading is assigned as the batch assigns it.
"""
from __future__ import annotations

import dataclasses
from types import SimpleNamespace
from typing import Optional

import numpy as np

from ..backends.graph.submaps import Submap, make_submap, spaced_readings, submap_config, submap_end
from ..recording import Recording, Ring
from sonarslam.errors import SonarslamError
from sonarslam.factors.se2 import wrap_angle
from ..render import ReadingProjector, classify_readings


class LiveInputError(SonarslamError):
    """Input to the live mapper out of order or malformed."""


class _Buffer:
    """A growing numpy array (amortised O(1) append of chunks); ``view`` is the filled part."""

    def __init__(self, dtype, width: Optional[int] = None) -> None:
        shape = (1024,) if width is None else (1024, width)
        self._a = np.empty(shape, dtype=dtype)
        self.n = 0

    def extend(self, values: np.ndarray) -> None:
        k = len(values)
        if self.n + k > len(self._a):
            cap = max(2 * len(self._a), self.n + k)
            a = np.empty((cap,) + self._a.shape[1:], dtype=self._a.dtype)
            a[:self.n] = self._a[:self.n]
            self._a = a
        self._a[self.n:self.n + k] = values
        self.n += k

    @property
    def view(self) -> np.ndarray:
        return self._a[:self.n]


def _cumsum_from(last: float, steps: np.ndarray) -> np.ndarray:
    """``np.cumsum`` continued from ``last`` (the sum so far): the same sequential additions as one
    cumsum over the whole array."""
    return np.cumsum(np.r_[last, steps])[1:]


def _unwrap_corrections(dd: np.ndarray) -> np.ndarray:
    """``np.unwrap``'s per-step correction for yaw steps ``dd`` (period 2 pi), in numpy's arithmetic."""
    period = 2.0 * np.pi
    high = period / 2
    low = -high
    ddmod = np.mod(dd - low, period) + low
    np.copyto(ddmod, high, where=(ddmod == low) & (dd > 0))
    ph = ddmod - dd
    np.copyto(ph, 0, where=abs(dd) < high)
    return ph


class OdometryTrack:
    """Odometry received so far with its unwrapped yaw, cumulative path [m] and rotation [rad], each equal
    bit for bit to what ``interpolate_poses`` and ``path_increments`` compute on the whole stream."""

    def __init__(self) -> None:
        self.t = _Buffer(float)
        self.pose = _Buffer(float, 3)
        self.yaw_unwrapped = _Buffer(float)
        self.cum_d = _Buffer(float)
        self.cum_r = _Buffer(float)
        self._corr = 0.0                  # np.unwrap's running correction sum

    def __len__(self) -> int:
        return self.t.n

    @property
    def t_last(self) -> float:
        return float(self.t.view[-1]) if self.t.n else -np.inf

    def extend(self, t: np.ndarray, pose: np.ndarray) -> None:
        t = np.asarray(t, dtype=float).reshape(-1)
        pose = np.asarray(pose, dtype=float).reshape(-1, 3)
        if len(t) != len(pose):
            raise LiveInputError(f"{len(t)} odometry stamps but {len(pose)} poses")
        if not len(t):
            return
        if not np.all(np.isfinite(t)) or not np.all(np.isfinite(pose)):
            raise LiveInputError("odometry stamps and poses must be finite")
        if np.any(np.diff(np.r_[self.t_last, t]) <= 0):
            raise LiveInputError(f"odometry stamps must increase strictly (got {t[0]:.6f} s after "
                                 f"{self.t_last:.6f} s)")
        head = self.t.n == 0
        both = pose if head else np.vstack([self.pose.view[-1:], pose])
        d = np.hypot(np.diff(both[:, 0]), np.diff(both[:, 1]))
        dy = np.diff(both[:, 2])
        dyaw = np.abs((dy + np.pi) % (2 * np.pi) - np.pi)
        corr = _cumsum_from(self._corr, _unwrap_corrections(dy))
        if len(corr):
            self._corr = float(corr[-1])
        yaw = both[1:, 2] + corr
        cum_d = _cumsum_from(self.cum_d.view[-1] if not head else 0.0, d)
        cum_r = _cumsum_from(self.cum_r.view[-1] if not head else 0.0, dyaw)
        self.t.extend(t)
        self.pose.extend(pose)
        self.yaw_unwrapped.extend(np.r_[pose[:1, 2], yaw] if head else yaw)
        self.cum_d.extend(np.r_[0.0, cum_d] if head else cum_d)
        self.cum_r.extend(np.r_[0.0, cum_r] if head else cum_r)

    def poses_at(self, tq: np.ndarray) -> np.ndarray:
        """(len(tq), 3) ``interpolate_poses(tq, t, pose)`` on the stream so far."""
        t, p = self.t.view, self.pose.view
        if len(t) == 1:
            return np.repeat(p[:1], len(tq), axis=0)
        out = np.empty((len(tq), 3))
        out[:, 0] = np.interp(tq, t, p[:, 0])
        out[:, 1] = np.interp(tq, t, p[:, 1])
        out[:, 2] = wrap_angle(np.interp(tq, t, self.yaw_unwrapped.view))
        return out


def _readings_only(ring: Ring, t: np.ndarray, sensor: np.ndarray, range_m: np.ndarray) -> Recording:
    """A Recording of these readings with a one-sample placeholder odometry (for the per-reading
    classification and projection, which do not look at the odometry)."""
    return Recording(np.array([t[0] if len(t) else 0.0]), np.zeros((1, 3)), t, sensor, range_m, ring)


class SubmapCutter:
    """Readings and odometry in, finished Submaps out, as ``build_submaps`` would cut the whole stream.

    ``config``: the run's Config (the ``graph`` section's ``submaps``, ``lines`` and ``heading`` rules).
    """

    def __init__(self, ring: Ring, config) -> None:
        self.ring = ring
        self.cfg = config.graph
        self.sub_config = submap_config(config)
        self.c = float(config.grid.cell_size_m)
        self.odometry = OdometryTrack()
        self.range_t = _Buffer(float)
        self.range_sensor = _Buffer(np.int64)
        self.range_m = _Buffer(float)
        # per-reading quantities of the first n_ready readings (those whose pose is known)
        self.odom_r = _Buffer(float, 3)
        self.dist_r = _Buffer(float)
        self.rot_r = _Buffer(float)
        self.keep = _Buffer(bool)
        self.far = _Buffer(bool)
        self.used = _Buffer(bool)
        self._last_used: dict[int, tuple[float, float]] = {}   # sensor -> (path, rotation) of its last used reading
        self.start = 0                       # first reading of the open submap
        self._prev = None                    # (path, rotation) at the previous anchor
        self.n_closed = 0

    @property
    def n_ready(self) -> int:
        return self.dist_r.n

    @property
    def n_readings(self) -> int:
        return self.range_t.n

    def add_odometry(self, t, pose) -> None:
        self.odometry.extend(t, pose)

    def add_readings(self, t, sensor, range_m) -> None:
        t = np.asarray(t, dtype=float).reshape(-1)
        sensor = np.asarray(sensor, dtype=np.int64).reshape(-1)
        range_m = np.asarray(range_m, dtype=float).reshape(-1)
        if not (len(t) == len(sensor) == len(range_m)):
            raise LiveInputError(f"readings: {len(t)} stamps, {len(sensor)} sensors, {len(range_m)} ranges")
        if not len(t):
            return
        last = self.range_t.view[-1] if self.range_t.n else -np.inf
        if not np.all(np.isfinite(t)) or np.any(np.diff(np.r_[last, t]) < 0):
            raise LiveInputError(f"reading stamps must be finite and non-decreasing (got {t[0]:.6f} s after "
                                 f"{last:.6f} s)")
        if sensor.min() < 0 or sensor.max() >= len(self.ring):
            raise LiveInputError(f"reading of sensor {int(sensor.max() if sensor.max() >= len(self.ring) else sensor.min())}"
                                 f": ring {self.ring.name!r} has sensors 0..{len(self.ring) - 1}")
        self.range_t.extend(t)
        self.range_sensor.extend(sensor)
        self.range_m.extend(range_m)

    def _derive(self, final: bool) -> None:
        """The per-reading quantities of the readings whose pose became known (all of them if ``final``)."""
        if not len(self.odometry):
            return
        a = self.n_ready
        rt = self.range_t.view
        b = self.n_readings if final else int(np.searchsorted(rt, self.odometry.t_last, side="left"))
        if b <= a:
            return
        t, sens, rng = rt[a:b], self.range_sensor.view[a:b], self.range_m.view[a:b]
        odo = self.odometry
        self.odom_r.extend(odo.poses_at(t))
        dist = np.interp(t, odo.t.view, odo.cum_d.view)
        rot = np.interp(t, odo.t.view, odo.cum_r.view)
        used, _ = classify_readings(_readings_only(self.ring, t, sens, rng), self.sub_config.sonar_model)
        # spaced_readings on this chunk preceded by each sensor's last used reading: the same bins compared
        pre = sorted(self._last_used)
        pre_d = np.array([self._last_used[s][0] for s in pre])
        pre_r = np.array([self._last_used[s][1] for s in pre])
        sub = self.cfg.submaps
        keep = spaced_readings(SimpleNamespace(range_sensor=np.r_[np.array(pre, dtype=np.int64), sens]),
                               np.r_[np.ones(len(pre), bool), used], np.r_[pre_d, dist], np.r_[pre_r, rot],
                               sub.reading_spacing_m, sub.reading_spacing_rad)[len(pre):]
        for s in np.unique(sens[used]):
            k = int(np.flatnonzero(used & (sens == s))[-1])
            self._last_used[int(s)] = (float(dist[k]), float(rot[k]))
        if sub.occupied_max_range_m is not None:
            far = np.isfinite(rng) & (np.nan_to_num(rng, nan=0.0) >= sub.occupied_max_range_m)
        else:
            far = np.zeros(len(t), dtype=bool)
        self.dist_r.extend(dist)
        self.rot_r.extend(rot)
        self.used.extend(used)
        self.keep.extend(keep)
        self.far.extend(far)

    def poll(self, final: bool = False) -> list[Submap]:
        """The submaps that closed since the last call (with ``final``: every reading assigned)."""
        self._derive(final)
        out = []
        sub = self.cfg.submaps
        while self.start < self.n_ready:
            s = self.start
            keep_w = self.keep.view[s:]
            dist_w, rot_w = self.dist_r.view[s:], self.rot_r.view[s:]
            m_w = len(keep_w)
            e = submap_end(sub, np.r_[0, np.cumsum(keep_w)], dist_w, rot_w, 0, m_w)
            if e == m_w and not (final and self.n_ready == self.n_readings):
                break                        # reading e has not been seen yet: the submap may grow
            out.append(self._close(s, s + e))
        return out

    def _close(self, s: int, e: int) -> Submap:
        if self._prev is None:
            self._prev = (self.dist_r.view[0], self.rot_r.view[0])
        sl = slice(s, e)
        win = _readings_only(self.ring, self.range_t.view[sl].copy(), self.range_sensor.view[sl].copy(),
                             self.range_m.view[sl].copy())
        proj = ReadingProjector(win, self.sub_config)
        far = self.far.view[sl] if self.cfg.submaps.occupied_max_range_m is not None else None
        sm = make_submap(self.cfg, self.c, proj, win, self.odom_r.view[sl], self.dist_r.view[sl],
                         self.rot_r.view[sl], self.keep.view[sl], far, self.n_closed, 0, e - s, *self._prev)
        sm = dataclasses.replace(sm, start=s, stop=e)
        self._prev = (self.dist_r.view[s], self.rot_r.view[s])
        self.start = e
        self.n_closed += 1
        return sm

    def recording(self, **kwargs) -> Recording:
        """Everything received, as a Recording (copies)."""
        return Recording(self.odometry.t.view.copy(), self.odometry.pose.view.copy(), self.range_t.view.copy(),
                         self.range_sensor.view.copy(), self.range_m.view.copy(), self.ring, **kwargs)
