"""Log-format adapters: each module reads one family of formats into a ``Recording``.

Every adapter exposes ``read(path, ring=None, **options) -> Recording`` and is registered in
``pipeline/readers.py`` (picked by file type or ``--format``). Shared rules, implemented here:

- units are converted at the edge and recorded in ``metadata["units_converted_from"]``;
- readings a rule rejects are counted in ``Recording.rejected`` by reason, never dropped silently;
- bad input raises ``FormatError`` (a ``RecordingError``) naming the file, the line or message, the
  field and the rule broken.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import numpy as np

from ..recording import Recording, RecordingError, Ring


class FormatError(RecordingError):
    """A log file breaks its format; the message names the file, line/message, field and rule."""


def check_times(path: Path | str, what: str, t: np.ndarray, where: Optional[list] = None,
                strict: bool = True) -> None:
    """Raise if ``t`` goes backwards (or repeats, when strict).

    ``where[k]`` names record k completely ("line 12 of run.clf", "run.bag: topic /odom message 3").
    """
    t = np.asarray(t, dtype=float)

    def loc(k: int) -> str:
        return where[k] if where is not None else f"{Path(path).name}: record {k}"
    if len(t) and not np.all(np.isfinite(t)):
        k = int(np.flatnonzero(~np.isfinite(t))[0])
        raise FormatError(f"{loc(k)}: {what} timestamp {t[k]} is not finite")
    d = np.diff(t)
    bad = np.flatnonzero(d <= 0 if strict else d < 0)
    if len(bad):
        k = int(bad[0]) + 1
        rule = "repeats" if d[k - 1] == 0 else "goes backwards"
        raise FormatError(f"{loc(k)}: {what} time {t[k]:.6f} {rule} (previous {t[k - 1]:.6f}); "
                          f"{what} timestamps must increase")


def drop_repeated_odometry(t: np.ndarray, pose: np.ndarray, rejected: dict[str, int]
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Drop odometry records whose stamp repeats the previous kept one; returns (t, pose, kept mask).

    A logger writing the same message twice gives ``odom_repeated_record``; a repeated stamp with another
    pose (stamps printed with too few digits, as in the Radish "corrected" logs) gives
    ``odom_repeated_stamp`` and the first record of the stamp is kept. Both are counted; a stamp going
    backwards is left in place so that ``check_times`` reports it with its line/message.
    """
    t = np.asarray(t, dtype=float)
    pose = np.asarray(pose, dtype=float)
    keep = np.ones(len(t), dtype=bool)
    if len(t) < 2:
        return t, pose, keep
    rep = np.r_[False, np.diff(t) == 0]
    same = rep & np.r_[False, np.all(np.diff(pose, axis=0) == 0, axis=1)]
    # A run of equal stamps: every record after the first is dropped (np.diff compares neighbours, so a
    # run a, a, a marks records 2 and 3).
    n_same, n_diff = int(same.sum()), int((rep & ~same).sum())
    if n_same:
        rejected["odom_repeated_record"] = rejected.get("odom_repeated_record", 0) + n_same
    if n_diff:
        rejected["odom_repeated_stamp"] = rejected.get("odom_repeated_stamp", 0) + n_diff
    keep = ~rep
    return t[keep], pose[keep], keep


def sorted_readings(t: np.ndarray, sensor: np.ndarray, r: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Readings in time order (stable by sensor index), as the Recording requires."""
    t = np.asarray(t, dtype=float)
    sensor = np.asarray(sensor, dtype=np.int64)
    r = np.asarray(r, dtype=float)
    o = np.lexsort((sensor, t))
    return t[o], sensor[o], r[o]


def make_recording(path: Path | str, odom_t, odom_pose, range_t, range_sensor, range_m, ring: Ring,
                   metadata: dict[str, Any], rejected: dict[str, int], truth_t=None, truth_pose=None
                   ) -> Recording:
    """Build the Recording; a rule it still breaks is reported against the file."""
    rt, rs, rm = sorted_readings(range_t, range_sensor, range_m)
    md = {"source": str(path)}
    md.update(metadata)
    try:
        return Recording(np.asarray(odom_t, float), np.asarray(odom_pose, float).reshape(-1, 3), rt, rs, rm,
                         ring, truth_t, truth_pose, md, {k: int(v) for k, v in rejected.items() if v})
    except FormatError:
        raise
    except RecordingError as e:
        raise FormatError(f"{Path(path).name}: {e}") from None


def open_text(path: Path):
    """Open a text log, plain or gzip (by magic bytes, not by name)."""
    import gzip
    with open(path, "rb") as f:
        magic = f.read(2)
    if magic == b"\x1f\x8b":
        return gzip.open(path, "rt", encoding="utf-8", errors="replace")
    return open(path, "r", encoding="utf-8", errors="replace")


def read_text_lines(path: Path) -> list[str]:
    """All lines of a (possibly gzipped) text log; a truncated gzip stream is a FormatError."""
    import gzip
    import zlib
    try:
        with open_text(path) as f:
            return f.read().splitlines()
    except (EOFError, gzip.BadGzipFile, zlib.error) as e:
        raise FormatError(f"{Path(path).name}: compressed stream is truncated or corrupt ({e})") from None


def is_number(x: str) -> bool:
    """True if ``float(x)`` parses (the readers check counts and numbers before they convert)."""
    try:
        float(x)
        return True
    except ValueError:
        return False
