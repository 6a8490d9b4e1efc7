"""Inputs of the live mapper: chunks of odometry and readings in time order.

``replay_chunks`` plays a Recording back at ``rate`` times real time (``math.inf``: as fast as the mapper
takes them); the robot source is ``robot.robot_chunks``. A chunk says when it was due (wall clock), so the
mapper's lag behind its input is ``now - due`` once the chunk is processed.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Iterator, Optional

import numpy as np

from sonarslam.errors import SonarslamError
from ..recording import Recording


class LiveSourceError(SonarslamError):
    """A live source that cannot be opened or read as asked."""


@dataclass
class Chunk:
    """Input received together: odometry (N,) stamps [s] and (N, 3) poses, readings (M,) stamps [s],
    sensor indices, ranges [m] (NaN: no echo); ``t_end`` the log time it covers up to [s]; ``due_wall``
    the perf_counter time at which it was (or, in a replay, would have been) received."""

    odom_t: np.ndarray
    odom_pose: np.ndarray
    range_t: np.ndarray
    range_sensor: np.ndarray
    range_m: np.ndarray
    t_end: float
    due_wall: float
    truth: Optional[tuple[np.ndarray, np.ndarray]] = None     # (stamps, (K, 3) poses) where known
    queued: int = 0                                           # chunks waiting behind this one
    notes: dict = field(default_factory=dict)


def parse_rate(text: str) -> float:
    """``--rate``: a positive factor of real time, or ``max``."""
    if str(text).strip().lower() == "max":
        return math.inf
    try:
        r = float(text)
    except ValueError:
        raise LiveSourceError(f"--rate {text!r}: expected a positive number or 'max'") from None
    if not (r > 0 and math.isfinite(r)):
        raise LiveSourceError(f"--rate {text!r}: expected a positive number or 'max'")
    return r


def replay_chunks(rec: Recording, rate: float, chunk_s: Optional[float] = None,
                  clock=time.perf_counter, sleep=time.sleep) -> Iterator[Chunk]:
    """``rec`` in chunks of ``chunk_s`` of log time (default 0.1 s at a finite rate, 1 s at ``max``), each
    released when its end is due at ``rate`` times real time."""
    if not rate > 0:
        raise LiveSourceError(f"rate must be positive, got {rate}")
    if chunk_s is None:
        chunk_s = 1.0 if math.isinf(rate) else 0.1
    t0 = float(min(rec.odom_t[0], rec.range_t[0] if rec.n_readings else rec.odom_t[0]))
    t_last = float(max(rec.odom_t[-1], rec.range_t[-1] if rec.n_readings else rec.odom_t[-1]))
    n = max(1, int(math.ceil((t_last - t0) / chunk_s)))
    wall0 = clock()
    io = ir = 0
    for k in range(1, n + 1):
        t_end = t_last if k == n else t0 + k * chunk_s
        jo = len(rec.odom_t) if k == n else int(np.searchsorted(rec.odom_t, t_end, side="right"))
        jr = rec.n_readings if k == n else int(np.searchsorted(rec.range_t, t_end, side="right"))
        due = wall0 + (t_end - t0) / rate if math.isfinite(rate) else clock()
        wait = due - clock()
        if wait > 0:
            sleep(wait)
        yield Chunk(rec.odom_t[io:jo], rec.odom_pose[io:jo], rec.range_t[ir:jr], rec.range_sensor[ir:jr],
                    rec.range_m[ir:jr], t_end, due)
        io, ir = jo, jr
