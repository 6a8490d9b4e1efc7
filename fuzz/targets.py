"""Fuzz targets: every reader and parser of sonarslam, through the functions ``map`` and ``inspect`` call.

``TARGETS[name](data: bytes)`` writes ``data`` as the file (or files) of that format into a scratch folder
and reads it the way the CLI does. The rule checked (issue 17): bad input raises the project's own
bad-input error (a ``sonarslam.errors.SonarslamError``: RecordingError / FormatError / RingError,
ConfigError, WorldError, SuiteError, RelationsError, ...), which the CLI prints as one line with exit 2;
any other exception is a finding. Multi-file formats take their files from one input split at ``SEP``.

Used by ``fuzz/run.py`` (atheris, coverage-guided) and by ``tests/test_fuzz_seeds.py`` (the seeds).
"""
from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Callable

SEP = b"\n%%--8<--%%\n"


class Finding(AssertionError):
    pass


def expected(e: BaseException) -> bool:
    """True for the project's bad-input errors (what the CLI turns into one line and exit 2)."""
    from sonarslam.errors import SonarslamError
    return isinstance(e, SonarslamError)


_SCRATCH: Path | None = None


def scratch() -> Path:
    """A per-process scratch folder (in /dev/shm where it exists), emptied before every input."""
    global _SCRATCH
    if _SCRATCH is None:
        base = "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else None
        _SCRATCH = Path(tempfile.mkdtemp(prefix="sonarslam-fuzz-", dir=base))
    for p in _SCRATCH.iterdir():
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    return _SCRATCH


def _parts(data: bytes, n: int) -> list[bytes]:
    parts = data.split(SEP, n - 1)
    return parts + [b""] * (n - len(parts))


def _inspect_and_map_load(path: Path, fmt: str | None = None) -> dict:
    """What ``sonarslam inspect`` and ``sonarslam map`` do with a log up to the back-end: inspect (which
    loads it, and checks the map size) and render its description both ways."""
    from sonarslam.pipeline.inspect_log import format_inspection, inspect_log
    from sonarslam.pipeline.outputs import json_text
    d = inspect_log(path, fmt=fmt)
    format_inspection(d)
    json_text(d)
    return d


def _one_file(name: str, fmt: str | None = None) -> Callable[[bytes], None]:
    def run(data: bytes) -> dict:
        p = scratch() / name
        p.write_bytes(data)
        return _inspect_and_map_load(p, fmt)
    return run


def _rosbag2(data: bytes) -> None:
    meta, db = _parts(data, 2)
    d = scratch() / "bag2"
    d.mkdir()
    (d / "metadata.yaml").write_bytes(meta)
    (d / "bag2.db3").write_bytes(db)             # the name rosbags' writer gives it in metadata.yaml
    return _inspect_and_map_load(d)


def _columns(data: bytes) -> None:
    desc, odom, ranges = _parts(data, 3)
    d = scratch()
    (d / "log.txt").write_bytes(odom)
    (d / "log.txt.ranges.txt").write_bytes(ranges)
    p = d / "log.txt.columns.yaml"
    p.write_bytes(desc)
    return _inspect_and_map_load(p, "columns")


PRESET_FILES = {  # preset -> the data files it reads, in the order of the input's parts
    "udacity-pioneer8": ("poses.txt", "measurement.txt"),
    "crazyflie-csv": ("flight.csv",),
    "hobby-bigwheelbot": ("Data.txt",),
    "hobby-bigwheelbot-old": ("Data.txt",),
}


def _column_presets(data: bytes) -> None:
    names = sorted(PRESET_FILES)
    preset = names[data[0] % len(names)] if data else names[0]
    files = PRESET_FILES[preset]
    d = scratch()
    for name, part in zip(files, _parts(data[1:], len(files))):
        (d / name).write_bytes(part)
    return _inspect_and_map_load(d / files[0], preset)


def _board_capture(data: bytes) -> None:
    cap, odom = _parts(data, 2)
    d = scratch()
    (d / "run.sonarcap").write_bytes(cap)
    (d / "run.odom.csv").write_bytes(odom)
    return _inspect_and_map_load(d / "run.sonarcap")


def _relations(data: bytes) -> None:
    from sonarslam.evaluation.relations import load_relations
    p = scratch() / "run.relations"
    p.write_bytes(data)
    load_relations(p)


def _config(data: bytes) -> None:
    from sonarslam.pipeline.config import dump_config, load_config
    p = scratch() / "config.yaml"
    p.write_bytes(data)
    dump_config(load_config(p))


def _ring(data: bytes) -> None:
    from sonarslam.pipeline.rings import load_ring
    p = scratch() / "ring.yaml"
    p.write_bytes(data)
    load_ring(str(p))


def _world(data: bytes) -> None:
    from sonarslam.evaluation.sim.world import World
    p = scratch() / "world.yaml"
    p.write_bytes(data)
    w = World.load(p)
    w.to_yaml()
    w.bounds()


def _suite(data: bytes) -> None:
    from sonarslam.evaluation.suite_schema import load_suite
    p = scratch() / "suite.yaml"
    p.write_bytes(data)
    load_suite(p, datasets_root=p.parent)


TARGETS: dict[str, Callable[[bytes], None]] = {
    "mcap": _one_file("run.mcap"),
    "rosbag1": _one_file("run.bag"),
    "rosbag2": _rosbag2,
    "carmen": _one_file("run.clf"),
    "carmen-gz": _one_file("run.clf.gz"),
    "player": _one_file("run.plog"),
    "matlab": _one_file("run.mat"),
    "columns": _columns,
    "column-presets": _column_presets,
    "board-capture": _board_capture,
    "relations": _relations,
    "config": _config,
    "ring": _ring,
    "world": _world,
    "suite": _suite,
}


def run_one(name: str, data: bytes) -> None:
    """Run target ``name`` on ``data``; raise ``Finding`` (chained) for anything but an expected error."""
    try:
        TARGETS[name](data)
    except Exception as e:  # noqa: BLE001 - the point: everything else is a finding
        if not expected(e):
            raise
