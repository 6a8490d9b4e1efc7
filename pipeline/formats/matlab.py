"""The thesis' Matlab workspace (``robot_state.mat``), read with scipy.io.

Variables (the thesis' offline client saved these; the layout below is what this reader requires):

- ``saved_readings``: (N, S) sonar ranges [mm], one row per 50 ms control cycle, column i = sensor i of the
  Pioneer P3-DX front ring (``pioneer-front8``, the listing's geometry) unless ``--ring`` says otherwise;
- ``saved_pose``: (N, 3) odometry pose per cycle: x [mm], y [mm], heading [deg] (CCW, REP-103 axes);
- optional ``saved_time``: (N,) cycle times [s]; without it, t = row * 0.05 s (the thesis' 50 ms cycle),
  which the metadata states.

Ranges of 0 mm or less, and non-finite values, are failed readings: refused and counted
(``range_invalid_value``). The thesis' "readings of 2000 mm or more left out of the model" is a model
setting (``sonar_model.model_max_range_m``), not a reader rule, so such readings are kept.
"""
from __future__ import annotations

import struct
import zlib
from collections import defaultdict
from pathlib import Path
from typing import Optional

import numpy as np

from ..recording import Recording, Ring, wrap_angle
from ..rings import ring_from_name
from . import FormatError, make_recording, order_odometry

CYCLE_S = 0.05

# MAT v5 data types (the MAT-File Format reference, table 1-1); anything else in a tag is damage.
_MI_TYPES = {1: 1, 2: 1, 3: 2, 4: 2, 5: 4, 6: 4, 7: 4, 9: 8, 12: 8, 13: 8, 14: 0, 15: 0, 16: 1, 17: 2, 18: 4}
_MI_MATRIX, _MI_COMPRESSED = 14, 15
_MAX_INFLATE = 1 << 30          # a compressed variable may not inflate beyond 1 GiB


def check_mat5_structure(path: Path, data: bytes) -> None:
    """Walk the data elements of a MAT v5 file and refuse one scipy must not see.

    scipy.io.loadmat (1.17) dereferences what a tag claims: a data element of type 0 inside a matrix
    crashed the interpreter (SIGSEGV, found by fuzz/run.py matlab). Every tag here must carry a known type
    and a size inside its parent; matrices are walked recursively, compressed elements are inflated
    (bounded) and walked too. Raises FormatError naming the byte offset.
    """
    if len(data) < 128:
        raise FormatError(f"{path.name}: a MAT v5 file has a 128-byte header, the file has {len(data)} bytes")
    endian = {b"IM": "<", b"MI": ">"}.get(data[126:128])
    if endian is None:
        raise FormatError(f"{path.name}: bytes 126-127 of a MAT v5 header must be 'IM' or 'MI'")

    def walk(buf: bytes, start: int, end: int, base: int, depth: int) -> None:
        if depth > 32:
            raise FormatError(f"{path.name}: byte {base + start}: MAT elements nested more than 32 deep")
        o = start
        while o < end:
            if end - o < 8:
                raise FormatError(f"{path.name}: byte {base + o}: a MAT data element tag is cut short")
            typ, n = struct.unpack_from(endian + "II", buf, o)
            if typ >> 16:                                    # small element: type and size in 4 bytes
                typ, n = typ & 0xFFFF, typ >> 16
                if n > 4 or typ not in _MI_TYPES or typ in (_MI_MATRIX, _MI_COMPRESSED):
                    raise FormatError(f"{path.name}: byte {base + o}: bad small MAT element (type {typ}, {n} bytes)")
                o += 8
                continue
            if typ not in _MI_TYPES:
                raise FormatError(f"{path.name}: byte {base + o}: unknown MAT data type {typ}")
            if n > end - o - 8:
                raise FormatError(f"{path.name}: byte {base + o}: a MAT element claims {n} bytes, "
                                  f"{end - o - 8} are left")
            if _MI_TYPES[typ] and n % _MI_TYPES[typ]:
                raise FormatError(f"{path.name}: byte {base + o}: {n} bytes is not a whole number of type-{typ} values")
            if typ == _MI_MATRIX:
                walk(buf, o + 8, o + 8 + n, base, depth + 1)
            elif typ == _MI_COMPRESSED:
                d = zlib.decompressobj()
                try:
                    inner = d.decompress(buf[o + 8:o + 8 + n], _MAX_INFLATE)
                except zlib.error as e:
                    raise FormatError(f"{path.name}: byte {base + o}: compressed MAT element is corrupt ({e})") from None
                if d.unconsumed_tail:
                    raise FormatError(f"{path.name}: byte {base + o}: compressed MAT element inflates beyond "
                                      f"{_MAX_INFLATE} bytes")
                walk(inner, 0, len(inner), base + o + 8, depth + 1)
            # Elements are padded to 8 bytes (compressed ones are not); padding may end at the parent's end.
            o = min(o + 8 + n + (0 if typ == _MI_COMPRESSED else -n % 8), end) if o + 8 + n <= end else end

    walk(data, 128, len(data), 0, 0)


def read(path: Path | str, ring: Optional[Ring] = None, cycle_s: float = CYCLE_S) -> Recording:
    import scipy.io
    path = Path(path)
    data = path.read_bytes()
    if len(data) >= 128 and data[126:128] in (b"IM", b"MI"):
        check_mat5_structure(path, data)
    try:
        m = scipy.io.loadmat(path)
    except NotImplementedError:
        raise FormatError(f"{path.name}: a Matlab v7.3 (HDF5) file; save it with -v7 (or -v6)") from None
    except Exception as e:  # noqa: BLE001 - scipy raises ValueError/TypeError/OSError for damaged files
        raise FormatError(f"{path.name}: not a readable Matlab .mat file ({type(e).__name__}: {e}); "
                          f"truncated or corrupt") from None
    for key in ("saved_readings", "saved_pose"):
        if key not in m:
            have = sorted(k for k in m if not k.startswith("__"))
            raise FormatError(f"{path.name}: variable {key} is missing (variables: {have})")
    r = np.asarray(m["saved_readings"], dtype=float)
    p = np.asarray(m["saved_pose"], dtype=float)
    if r.ndim != 2:
        raise FormatError(f"{path.name}: saved_readings must be a matrix (cycles x sensors), got shape {r.shape}")
    if p.ndim != 2 or p.shape[1] != 3:
        raise FormatError(f"{path.name}: saved_pose must be (cycles x 3) [x mm, y mm, heading deg], got shape "
                          f"{p.shape}")
    if len(p) != len(r):
        raise FormatError(f"{path.name}: saved_pose has {len(p)} rows but saved_readings has {len(r)}; one row "
                          f"per cycle in both")
    meta = {"format": "thesis-matlab",
            "units_converted_from": {"saved_readings": "mm", "saved_pose": "mm, mm, deg"}}
    if "saved_time" in m:
        t = np.asarray(m["saved_time"], dtype=float).reshape(-1)
        if len(t) != len(r):
            raise FormatError(f"{path.name}: saved_time has {len(t)} entries but there are {len(r)} cycles")
        meta["time_from"] = "saved_time [s]"
    else:
        t = np.arange(len(r)) * float(cycle_s)
        meta["time_from"] = f"no saved_time: row * {cycle_s} s (the thesis' 50 ms cycle, assumed)"
    if not np.all(np.isfinite(p)):
        k = int(np.flatnonzero(~np.isfinite(p).all(axis=1))[0])
        raise FormatError(f"{path.name}: saved_pose row {k + 1} = {p[k]} is not finite")
    pose = np.c_[p[:, 0] / 1000.0, p[:, 1] / 1000.0, wrap_angle(np.radians(p[:, 2]))]
    rejected: dict[str, int] = defaultdict(int)
    ot, op, _ = order_odometry(path, t, pose, rejected, [f"{path.name}: saved_time row {k + 1}" for k in range(len(t))],
                               what="saved_time")
    if ring is None:
        ring = ring_from_name("pioneer-front8")
        meta["ring_from"] = "pioneer-front8 (the thesis listing's geometry)"
    n, s = r.shape
    if s > len(ring):
        raise FormatError(f"{path.name}: saved_readings has {s} columns but ring {ring.name!r} has {len(ring)} "
                          f"sensors")
    bad = ~np.isfinite(r) | (r <= 0)
    if bad.any():
        rejected["range_invalid_value"] += int(bad.sum())
    keep = ~bad.reshape(-1)
    return make_recording(path, ot, op, np.repeat(t, s)[keep], np.tile(np.arange(s), n)[keep],
                          (r / 1000.0).reshape(-1)[keep], ring, meta, dict(rejected))


def write(rec: Recording, path: Path | str) -> None:
    """Write a Recording whose readings come one row per odometry stamp as a thesis workspace (round trip)."""
    import scipy.io
    n = len(rec.odom_t)
    s = int(rec.range_sensor.max()) + 1 if rec.n_readings else len(rec.ring)
    idx = np.searchsorted(rec.odom_t, rec.range_t)
    if np.any(idx >= n) or np.any(rec.odom_t[np.minimum(idx, n - 1)] != rec.range_t):
        raise FormatError(f"{Path(path).name}: the thesis workspace needs every reading at an odometry stamp")
    r = np.zeros((n, s))                 # 0 mm = no reading in that cycle (refused on reading back)
    r[idx, rec.range_sensor] = np.where(np.isnan(rec.range_m), 0.0, rec.range_m * 1000.0)
    pose = np.c_[rec.odom_pose[:, :2] * 1000.0, np.degrees(rec.odom_pose[:, 2])]
    scipy.io.savemat(path, {"saved_readings": r, "saved_pose": pose, "saved_time": rec.odom_t})
