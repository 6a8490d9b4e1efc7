"""Output files of a run, each written atomically (temp file in the same folder, then rename).

- ``trajectory.tum``: ``t x y z qx qy qz qw``, single spaces, 9 decimals, z = 0 and a yaw quaternion
  (the format evo reads; a double space or a tab would break its reader).
- ``summary.json``, ``metrics.json``: JSON, sorted keys.
- ``config.yaml``: the exact configuration of the run.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from pathlib import Path
from typing import IO, Any, Iterator

import numpy as np

from sonarslam.errors import SonarslamError, user_path

from .recording import RecordingError


class OutputError(SonarslamError):
    """An output could not be written or read back."""


def default_file_mode() -> int:
    """The mode a plain ``open(path, "w")`` would give (0o666 less the umask); mkstemp makes 0o600."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "wb") -> Iterator[IO]:
    """Open a temp file beside ``path``; on success it replaces ``path``, on any error it is removed.

    Readers of ``path`` see the old file or the whole new one, never a half-written one.
    """
    path = Path(path)
    with user_path(path, "output"):       # a folder that cannot be made or written to: the user's path
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as f:
            yield f
        os.chmod(tmp, default_file_mode())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    with atomic_open(path, "wb") as f:
        f.write(data)


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def _finite_or_none(o):
    """JSON has no NaN/inf: write them as null."""
    if isinstance(o, dict):
        return {k: _finite_or_none(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite_or_none(v) for v in o]
    if isinstance(o, (float, np.floating)) and not math.isfinite(float(o)):
        return None
    return o


def json_text(obj: Any) -> str:
    return json.dumps(_finite_or_none(json.loads(json.dumps(obj, default=_json_default, allow_nan=True))),
                      indent=2, sort_keys=True) + "\n"


def write_json(path: str | Path, obj: Any) -> None:
    atomic_write_text(path, json_text(obj))


def tum_text(t: np.ndarray, poses: np.ndarray) -> str:
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for ti, (x, y, yaw) in zip(t, poses):
        lines.append(f"{ti:.9f} {x:.9f} {y:.9f} 0.000000000 0.000000000 0.000000000 "
                     f"{math.sin(yaw / 2):.9f} {math.cos(yaw / 2):.9f}")
    return "\n".join(lines) + "\n"


def write_tum(path: str | Path, t: np.ndarray, poses: np.ndarray) -> None:
    atomic_write_text(path, tum_text(t, poses))


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(t, poses (N, 3)) of a planar TUM file; errors name the line and the rule."""
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"{path}: file does not exist")
    ts, ps = [], []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        f = line.split()
        if len(f) != 8:
            raise RecordingError(f"line {n} of {path}: a TUM row needs 8 numbers, got {len(f)}")
        try:
            t, x, y, _z, qx, qy, qz, qw = map(float, f)
        except ValueError:
            raise RecordingError(f"line {n} of {path}: not a number in {line!r}") from None
        ts.append(t)
        ps.append((x, y, math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))))
    if not ts:
        raise RecordingError(f"{path}: no poses")
    t = np.array(ts)
    bad = np.flatnonzero(np.diff(t) <= 0)
    if len(bad):
        raise RecordingError(f"{path}: timestamps must increase (pose {bad[0] + 2} at {t[bad[0] + 1]})")
    return t, np.array(ps)


def write_map_server(grid, yaml_path: str | Path, occupied_prob: float = 0.7, free_prob: float = 0.3,
                     png_path: str | Path | None = None) -> None:
    """Write map.yaml + its PGM (named after the YAML stem) [+ a PNG]; everything is rendered before the
    first file is touched, each file is written atomically."""
    from sonarslam.gridmap import export
    yp = Path(yaml_path)
    pgm, text = export.to_map_server(grid, yp.stem + ".pgm", occupied_prob, free_prob)
    png = export.png_bytes(export.png_image(grid)) if png_path is not None else None
    atomic_write_bytes(yp.parent / (yp.stem + ".pgm"), pgm)
    if png is not None:
        atomic_write_bytes(Path(png_path), png)
    atomic_write_text(yp, text)
