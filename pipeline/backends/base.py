"""What every back-end returns, and the signature every back-end has.

A back-end is a function ``run(recording, config, progress=None) -> BackendResult`` registered in
``sonarslam.pipeline.backends.BACKENDS``. It never writes files: ``pipeline.run`` owns the outputs.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Optional

import numpy as np

# progress(done, total, stage): called now and then on long work; the CLI turns it into a progress bar.
ProgressFn = Callable[[int, int, str], None]


@dataclass
class BackendResult:
    backend: str
    t: np.ndarray                 # (N,) [s] stamps of the corrected trajectory (the odometry stamps)
    poses: np.ndarray             # (N, 3) corrected robot pose [x m, y m, yaw rad] at each stamp
    grid: Any                     # sonarslam.gridmap.OccupancyGrid: the final log-odds map
    counts: dict[str, Any] = field(default_factory=dict)      # readings used / rejected by reason
    timings_s: dict[str, float] = field(default_factory=dict)  # wall time per stage [s]
    extra: dict[str, Any] = field(default_factory=dict)        # back-end specific summary entries
    # Optional optimised pose graph for the g2o export: (node poses (K, 3), edges [(i, j, (dx, dy, dyaw),
    # information 3x3)]).
    pose_graph: Optional[tuple[np.ndarray, list]] = None


def no_progress(done: int, total: int, stage: str) -> None:  # noqa: ARG001 - the null ProgressFn
    return None


def progress_or_null(progress: Optional[ProgressFn]) -> ProgressFn:
    return progress if progress is not None else no_progress


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity; the machine's count where that is unknown)."""
    import os
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:                     # not Linux
        return os.cpu_count() or 1
