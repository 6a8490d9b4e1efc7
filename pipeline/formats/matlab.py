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

import math
import struct
import zlib
from collections import defaultdict
from pathlib import Path
from typing import Optional

import numpy as np

from ..recording import Recording, Ring
from sonarslam.factors.se2 import wrap_angle
from ..rings import ring_from_name
from . import FormatError, make_recording, order_odometry

CYCLE_S = 0.05

# MAT v5 data types (MAT-File Format reference, table 1-1) and their sizes; 14 = miMATRIX, 15 = miCOMPRESSED.
_MI_SIZE = {1: 1, 2: 1, 3: 2, 4: 2, 5: 4, 6: 4, 7: 4, 9: 8, 12: 8, 13: 8, 16: 1, 17: 2, 18: 4}
_MI_MATRIX, _MI_COMPRESSED, _MI_INT8, _MI_INT32, _MI_UINT32 = 14, 15, 1, 5, 6
_MX_CLASSES = {1: "cell", 2: "struct", 3: "object", 4: "char", 5: "sparse", 6: "double", 7: "single",
               8: "int8", 9: "uint8", 10: "int16", 11: "uint16", 12: "int32", 13: "uint32", 14: "int64",
               15: "uint64"}
_NUMERIC = set(range(6, 16))
_MAX_INFLATE = 1 << 30          # a compressed variable may not inflate beyond 1 GiB


def mat5_variables(path: Path, data: bytes) -> dict[str, dict]:
    """The variables of a MAT v5 file, ``{name: {"class", "dims", "checked"}}``, read by our own walk of
    its tags, so that scipy only ever sees variables whose every size has been checked.

    scipy.io.loadmat (1.17) trusts what a tag claims: a data element of type 0 and a sparse class over
    dense data both crashed the interpreter (SIGSEGV, found by fuzz/run.py matlab). Here every tag must
    carry a known type and a size inside its parent; a variable's array flags, dimensions and name are
    checked, and for numeric and char variables (``checked``) the real (and imaginary) part must hold
    exactly prod(dims) values. Compressed variables are inflated (at most 1 GiB). FormatError names the
    byte offset and the rule.
    """
    where = path.name
    if len(data) < 128:
        raise FormatError(f"{where}: a MAT v5 file has a 128-byte header, the file has {len(data)} bytes")
    e = {b"IM": "<", b"MI": ">"}.get(data[126:128])
    if e is None:
        raise FormatError(f"{where}: bytes 126-127 of a MAT v5 header must be 'IM' or 'MI'")
    walk = _Mat5Walk(where, e)
    out: dict[str, dict] = {}
    o = 128
    while o < len(data):
        at = o
        typ, p, n, o = walk.element(data, o, len(data), 0)
        if typ == _MI_COMPRESSED:
            d = zlib.decompressobj()
            try:
                inner = d.decompress(data[p:p + n], _MAX_INFLATE)
            except zlib.error as err:
                raise FormatError(f"{where}: byte {at}: compressed MAT variable is corrupt ({err})") from None
            if d.unconsumed_tail:
                raise FormatError(f"{where}: byte {at}: compressed MAT variable inflates beyond {_MAX_INFLATE} bytes")
            t2, p2, n2, _ = walk.element(inner, 0, len(inner), at)
            if t2 != _MI_MATRIX:
                raise FormatError(f"{where}: byte {at}: a compressed MAT element must hold a variable (type 14)")
            name, info = walk.matrix(inner, p2, p2 + n2, at)
        elif typ == _MI_MATRIX:
            if n == 0:
                continue
            name, info = walk.matrix(data, p, p + n, 0)
        else:
            raise FormatError(f"{where}: byte {at}: a top-level MAT element must be a variable (type 14 or 15), "
                              f"got type {typ}")
        out[name] = info
    return out


class _Mat5Walk:
    """The checked reading of MAT v5 tags in one file (``where`` names it; ``e`` is its byte order);
    ``base`` is the offset in the file of the buffer read (a compressed variable is its own buffer)."""

    def __init__(self, where: str, e: str) -> None:
        self.where, self.e = where, e

    def element(self, buf: bytes, o: int, end: int, base: int) -> tuple[int, int, int, int]:
        """(type, payload start, payload size, next offset) of the element at o."""
        where, e = self.where, self.e
        if end - o < 8:
            raise FormatError(f"{where}: byte {base + o}: a MAT data element tag is cut short")
        typ, n = struct.unpack_from(e + "II", buf, o)
        if typ >> 16:                                        # small element: type and size in 4 bytes
            typ, n = typ & 0xFFFF, typ >> 16
            if n > 4 or typ not in _MI_SIZE:
                raise FormatError(f"{where}: byte {base + o}: bad small MAT element (type {typ}, {n} bytes)")
            return typ, o + 4, n, o + 8
        if typ not in _MI_SIZE and typ not in (_MI_MATRIX, _MI_COMPRESSED):
            raise FormatError(f"{where}: byte {base + o}: unknown MAT data type {typ}")
        if n > end - o - 8:
            raise FormatError(f"{where}: byte {base + o}: a MAT element claims {n} bytes, {end - o - 8} are left")
        if typ in _MI_SIZE and n % _MI_SIZE[typ]:
            raise FormatError(f"{where}: byte {base + o}: {n} bytes is not a whole number of type-{typ} values")
        pad = 0 if typ == _MI_COMPRESSED else -n % 8
        return typ, o + 8, n, min(o + 8 + n + pad, end)

    def matrix(self, buf: bytes, o: int, end: int, base: int) -> tuple[str, dict]:
        """The name and ``{"class", "dims", "checked"}`` of the variable whose payload is buf[o:end]."""
        where, e, element = self.where, self.e, self.element
        at = base + o
        typ, p, n, o = element(buf, o, end, base)
        if typ != _MI_UINT32 or n != 8:
            raise FormatError(f"{where}: byte {at}: a MAT variable starts with its array flags (2 uint32)")
        flags = struct.unpack_from(e + "I", buf, p)[0]
        cls, is_complex = flags & 0xFF, bool(flags & 0x800)
        if cls not in _MX_CLASSES:
            raise FormatError(f"{where}: byte {at}: unknown MAT array class {cls}")
        typ, p, n, o = element(buf, o, end, base)
        if typ != _MI_INT32 or n < 8:
            raise FormatError(f"{where}: byte {at}: a MAT variable's dimensions are >= 2 int32 values")
        dims = list(struct.unpack_from(e + f"{n // 4}i", buf, p))
        if min(dims) < 0:
            raise FormatError(f"{where}: byte {at}: negative MAT dimension {dims}")
        typ, p, n, o = element(buf, o, end, base)
        if typ != _MI_INT8:
            raise FormatError(f"{where}: byte {at}: a MAT variable's name is int8 text")
        name = bytes(buf[p:p + n]).decode("ascii", errors="replace")
        checked = False
        if cls in _NUMERIC or cls == 4:
            count = math.prod(dims)
            for part in ("real", "imaginary")[: 1 + is_complex]:
                typ, p, n, o = element(buf, o, end, base)
                if typ not in _MI_SIZE or n != count * _MI_SIZE[typ]:
                    raise FormatError(f"{where}: byte {at}: variable {name!r} ({'x'.join(map(str, dims))}) needs "
                                      f"{count} values in its {part} part, its data element holds "
                                      f"{n // _MI_SIZE.get(typ, 1)} of type {typ}")
            checked = True
        return name, {"class": _MX_CLASSES[cls], "dims": dims, "checked": checked}


_WANTED = ("saved_readings", "saved_pose", "saved_time")


def _loadmat(path: Path) -> dict:
    """scipy.io.loadmat of the variables this reader uses, once our own walk has checked them."""
    import scipy.io
    data = path.read_bytes()
    names = None
    if len(data) >= 128 and data[126:128] in (b"IM", b"MI"):
        variables = mat5_variables(path, data)
        for k in _WANTED:
            if k in variables and not variables[k]["checked"]:
                raise FormatError(f"{path.name}: variable {k} is a {variables[k]['class']} array; it must be a "
                                  f"numeric matrix")
        names = [k for k in _WANTED if k in variables]
        if len(names) < 2:
            have = sorted(variables)
            missing = next(k for k in _WANTED[:2] if k not in variables)
            raise FormatError(f"{path.name}: variable {missing} is missing (variables: {have})")
    try:
        return scipy.io.loadmat(path, variable_names=names)
    except NotImplementedError:
        raise FormatError(f"{path.name}: a Matlab v7.3 (HDF5) file; save it with -v7 (or -v6)") from None
    except Exception as e:  # noqa: BLE001 - scipy raises ValueError/TypeError/OSError for damaged files
        raise FormatError(f"{path.name}: not a readable Matlab .mat file ({type(e).__name__}: {e}); "
                          f"truncated or corrupt") from None


def read(path: Path | str, ring: Optional[Ring] = None, cycle_s: float = CYCLE_S) -> Recording:
    path = Path(path)
    m = _loadmat(path)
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
