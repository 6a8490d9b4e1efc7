"""Back-ends, registered by name: ``run(recording, config, progress=None) -> BackendResult``.

To add one, import its module here and add one line to ``BACKENDS``.
"""
from __future__ import annotations

from typing import Callable

from . import graph, odometry, thesis
from .base import BackendResult, ProgressFn
from sonarslam.errors import SonarslamError

BACKENDS: dict[str, Callable[..., BackendResult]] = {
    "odometry": odometry.run,
    "thesis": thesis.run,
    "graph": graph.run,
}


class UnknownBackendError(SonarslamError):
    """A back-end name that is not registered."""


def get_backend(name: str) -> Callable[..., BackendResult]:
    """The ``run`` function of back-end ``name``; a clear error listing the known names otherwise."""
    try:
        return BACKENDS[name]
    except KeyError:
        raise UnknownBackendError(f"unknown backend {name!r}: known backends are "
                                  f"{', '.join(sorted(BACKENDS))}") from None


__all__ = ["BACKENDS", "BackendResult", "ProgressFn", "UnknownBackendError", "get_backend"]
