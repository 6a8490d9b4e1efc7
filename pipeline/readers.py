"""Log readers behind one entry point: ``load_recording(path, ring=None, fmt=None) -> Recording``.

Each format is one adapter registered in ``READERS`` with the file suffixes it claims; ``fmt`` picks one
by name. The native format is MCAP with ROS 2 messages (``mcap_io``).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

from . import mcap_io
from .recording import Recording, RecordingError, Ring


@dataclass(frozen=True)
class ReaderSpec:
    name: str
    suffixes: tuple[str, ...]
    read: Callable[[Path, Optional[Ring]], Recording]
    description: str


READERS: dict[str, ReaderSpec] = {}


def register(spec: ReaderSpec) -> None:
    READERS[spec.name] = spec


register(ReaderSpec("mcap", (".mcap",), lambda p, ring: mcap_io.read_recording(p, ring=ring),
                    "MCAP with ROS 2 messages in the sonarslam Recording layout"))


def detect_format(path: Path) -> str:
    name = path.name.lower()
    for spec in READERS.values():
        if any(name.endswith(s) for s in spec.suffixes):
            return spec.name
    raise RecordingError(f"{path}: cannot tell the log format from the file name; give --format "
                         f"({', '.join(sorted(READERS))})")


def load_recording(path: str | Path, ring: Ring | None = None, fmt: str | None = None) -> Recording:
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"{path}: file does not exist")
    name = fmt or detect_format(path)
    if name not in READERS:
        raise RecordingError(f"unknown format {name!r}: known formats are {', '.join(sorted(READERS))}")
    rec = READERS[name].read(path, ring)
    if ring is not None and rec.ring is not ring:
        rec = rec.with_ring(ring)
    return rec
