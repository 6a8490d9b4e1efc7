"""The ``odometry`` back-end: the map from raw odometry (no correction); the baseline of every comparison."""
from __future__ import annotations

import time
from typing import Optional

from ..render import render_grid
from ..recording import Recording
from .base import BackendResult, ProgressFn


def run(recording: Recording, config, progress: Optional[ProgressFn] = None) -> BackendResult:
    """Poses = the recording's odometry; map = every used reading placed at its interpolated odometry pose."""
    t0 = time.perf_counter()
    poses_r = recording.reading_poses()
    t1 = time.perf_counter()
    grid, counts = render_grid(recording, poses_r, config, progress=progress)
    t2 = time.perf_counter()
    return BackendResult(backend="odometry", t=recording.odom_t.copy(), poses=recording.odom_pose.copy(),
                         grid=grid, counts=counts,
                         timings_s={"poses": t1 - t0, "render_map": t2 - t1}, extra={})
