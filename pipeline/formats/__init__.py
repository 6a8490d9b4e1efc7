"""Log-format adapters: each module reads one family of formats into a ``Recording``.

Every adapter exposes ``read(path, ring=None, **options) -> Recording`` and is registered in
``pipeline/readers.py`` (picked by file type or ``--format``). Shared rules, implemented here:

- units are converted at the edge and recorded in ``metadata["units_converted_from"]``;
- readings a rule rejects are counted in ``Recording.rejected`` by reason, never dropped silently;
- bad input raises ``FormatError`` (a ``RecordingError``) naming the file, the line or message, the
  field and the rule broken;
- whatever a decompressor or third-party decoder throws on a damaged file (``decoding``) becomes a
  ``FormatError`` naming the file: ``pipeline.readers.load_recording`` reads every format inside it;
- odometry is put in order by one rule (``order_odometry``, see there) and what it moved or dropped is
  counted in ``Recording.rejected``.
"""
from __future__ import annotations

import contextlib
import gzip
import lzma
import struct
import zlib
from pathlib import Path
from typing import Any, Iterator, Optional

import numpy as np

from ..recording import Recording, RecordingError, Ring


class FormatError(RecordingError):
    """A log file breaks its format; the message names the file, line/message, field and rule."""


def _third_party_decode_errors() -> tuple[type[BaseException], ...]:
    out: list[type[BaseException]] = [zlib.error, EOFError, gzip.BadGzipFile, lzma.LZMAError, struct.error,
                                      MemoryError, OverflowError, UnicodeError, RecursionError]
    for mod, name in (("zstandard", "ZstdError"), ("mcap.exceptions", "McapError"),
                      ("rosbags.rosbag1", "ReaderError"), ("rosbags.rosbag2", "ReaderError"),
                      ("rosbags.serde", "SerdeError"), ("yaml", "YAMLError")):
        try:
            out.append(getattr(__import__(mod, fromlist=[name]), name))
        except (ImportError, AttributeError):
            pass
    return tuple(out)


DECODE_ERRORS = _third_party_decode_errors()
# Raised by a third-party decoder on malformed bytes (an index past a buffer, a missing key, a wrong
# type): a decoding failure when the innermost frame is outside sonarslam, a bug of ours otherwise.
_FOREIGN_ERRORS = (IndexError, KeyError, TypeError, AttributeError, AssertionError, ValueError,
                   NotImplementedError, OSError, SystemError)


def _raised_outside_sonarslam(e: BaseException) -> bool:
    """True if the innermost frame of ``e``'s traceback is in a third-party module (not sonarslam, and not
    numpy: numpy raising on our own call, np.array of ragged rows say, is ours to fix)."""
    tb = e.__traceback__
    if tb is None:
        return False
    while tb.tb_next is not None:
        tb = tb.tb_next
    module = str(tb.tb_frame.f_globals.get("__name__", ""))
    return not module.startswith(("sonarslam.", "numpy.", "__main__")) and module not in ("sonarslam", "numpy")


@contextlib.contextmanager
def decoding(path: Path | str, what: str = "") -> Iterator[None]:
    """The one rule for damaged input: inside this block, any failure to decode ``path`` (zlib.error,
    EOFError, zstandard.ZstdError, struct.error, MemoryError from a forged length, OverflowError,
    UnicodeDecodeError, the mcap / rosbags readers' own errors, or any exception raised inside a
    third-party decoder) becomes one ``FormatError`` naming the file (and ``what``: the record or line,
    where known). The project's own errors pass through unchanged."""
    try:
        yield
    except RecordingError:
        raise
    except DECODE_ERRORS as e:
        raise FormatError(_decode_message(path, what, e)) from None
    except _FOREIGN_ERRORS as e:
        if isinstance(e, (FileNotFoundError, PermissionError, IsADirectoryError)) or not _raised_outside_sonarslam(e):
            raise
        raise FormatError(_decode_message(path, what, e)) from None


def _decode_message(path: Path | str, what: str, e: BaseException) -> str:
    msg = " ".join(str(e).split())
    if len(msg) > 160:
        msg = msg[:157] + "..."
    where = f"{Path(path).name}{': ' + what if what else ''}"
    if isinstance(e, MemoryError):
        return f"{where}: a size claimed by the file does not fit in memory (MemoryError); the file is corrupt"
    kind = type(e).__name__ if type(e).__name__ != "error" else f"{type(e).__module__}.error"   # zlib, struct
    return f"{where}: cannot be decoded ({kind}{': ' + msg if msg else ''}); the file is truncated or corrupt"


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


# Out-of-order odometry is reordered only when the disorder is local: at most this share of the samples
# arrive behind a later stamp, none by more than this lag. A log whose stamps jump back further (a
# clock reset, stamps printed too coarsely) is refused, naming the first sample.
OUT_OF_ORDER_MAX_FRACTION = 0.10
OUT_OF_ORDER_MAX_LAG_S = 1.0


def order_odometry(path: Path | str, t, pose, rejected: dict[str, int], where: Optional[list[str]] = None,
                   seq=None, what: str = "odometry") -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The one rule for the order of an odometry stream, used by every reader; returns (t, pose, where).

    1. A publisher's sequence counter (ROS 1 ``header.seq``, given as ``seq``), when it numbers the
       samples uniquely but goes backwards while the stamps do not: the stamps are arrival times
       (intel.orig.bag: stamps 1 ms apart in bursts up to 3 s apart, 688 backward steps of seq) and the
       counter is the order the poses were measured in. The poses are put in counter order on the same
       stamps. A stamp that goes backwards is measured time and wins over the counter (step 2).
    2. Stamps going backwards: a sample whose stamp is behind a stamp already seen is a late delivery.
       If such samples are few (<= 10 %) and none is more than 1 s behind, the stream is sorted by stamp;
       otherwise the stamps cannot be trusted to order it and the first such sample is an error.
    3. Repeated stamps: the first sample of the stamp is kept (``drop_repeated_odometry``).
    Every sample moved by step 1 or 2 is counted in ``rejected["odometry_out_of_order"]``. A sample whose
    pose leaves the path and comes back while its stamp and counter are in order is kept: that is the
    back-end's matter (the graph back-end's despike), not a reader's.
    """
    t = np.asarray(t, dtype=float)
    pose = np.asarray(pose, dtype=float).reshape(-1, 3)
    where = list(where) if where is not None else [f"{Path(path).name}: {what} record {k}" for k in range(len(t))]
    if len(t) and not np.all(np.isfinite(t)):
        check_times(path, what, t, where)            # names the first non-finite stamp
    moved = 0
    if len(t) > 1 and np.all(np.diff(t) >= 0) and seq is not None:
        s = np.asarray(seq, dtype=np.int64)
        if len(s) == len(t) and len(np.unique(s)) == len(s) and np.any(np.diff(s) < 0):
            behind = np.r_[False, s[1:] < np.maximum.accumulate(s)[:-1]]
            o = np.argsort(s, kind="stable")
            pose = pose[o]
            where = [where[k] for k in o]
            moved += int(behind.sum())
    if len(t) > 1 and np.any(np.diff(t) < 0):
        runmax = np.maximum.accumulate(t)
        behind = np.r_[False, t[1:] < runmax[:-1]]
        lag = float(np.max((runmax[:-1] - t[1:])[behind[1:]]))
        if behind.sum() <= OUT_OF_ORDER_MAX_FRACTION * len(t) and lag <= OUT_OF_ORDER_MAX_LAG_S:
            o = np.argsort(t, kind="stable")
            t, pose, where = t[o], pose[o], [where[k] for k in o]
            moved += int(behind.sum())
        else:
            try:
                check_times(path, what, t, where, strict=False)
            except FormatError as e:
                raise FormatError(f"{e} ({int(behind.sum())} of {len(t)} samples arrive behind an earlier "
                                  f"stamp, up to {lag:.3f} s: too many or too far to reorder)") from None
    if moved:
        rejected["odometry_out_of_order"] = rejected.get("odometry_out_of_order", 0) + moved
    t, pose, kept = drop_repeated_odometry(t, pose, rejected)
    where = [w for w, k in zip(where, kept) if k]
    check_times(path, what, t, where)
    return t, pose, where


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
