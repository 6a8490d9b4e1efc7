"""sonarslam: occupancy-grid mapping for robots with a few sonars or ToF rangers and wheel odometry.

The public API, for a robot's own data::

    import numpy as np
    import sonarslam

    rec = sonarslam.Recording.from_arrays(odom_t, odom_pose, range_t, ranges, ring="thesis-ez0-5")
    cfg = sonarslam.Config()                      # or sonarslam.load_config("my.yaml")
    result = sonarslam.map_recording(rec, cfg)    # result.t, result.poses, result.grid
    sonarslam.write_outputs("out/", rec, result, cfg)

``load_recording(path)`` reads any supported log instead. Every bad input raises
:class:`SonarslamError` (a ValueError) with a one-line message naming the file or field.

The names are imported on first use, so ``import sonarslam`` (and ``import sonarslam.gridmap``) stays
light: the layers below (gridmap, factors, pipeline, evaluation) never import this package's API.
"""
from __future__ import annotations

import importlib
from importlib.metadata import PackageNotFoundError, version
from typing import Any

from .errors import SonarslamError

try:
    __version__ = version("sonarslam")
except PackageNotFoundError:  # pragma: no cover - running from a source tree that was never installed
    __version__ = "0+unknown"

_LAZY = {
    "Recording": "sonarslam.pipeline.recording",
    "RecordingError": "sonarslam.pipeline.recording",
    "Ring": "sonarslam.pipeline.recording",
    "Sensor": "sonarslam.pipeline.recording",
    "Config": "sonarslam.pipeline.config",
    "load_config": "sonarslam.pipeline.config",
    "load_ring": "sonarslam.pipeline.rings",
    "load_recording": "sonarslam.pipeline.readers",
    "map_recording": "sonarslam.pipeline.run",
    "write_outputs": "sonarslam.pipeline.run",
}

__all__ = ["__version__", "SonarslamError", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'sonarslam' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
