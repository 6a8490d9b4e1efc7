"""Player/Stage ``writelog`` text logs: position2d, sonar (with its geometry) and ranger.

Line header: ``time host robot interface index type subtype`` then the payload (``#`` lines are comments).
What is read (SI already; yaw in radians):

- ``position2d`` type 1 subtype 1 (data state): ``px py pa vx vy va stall`` -> odometry;
  type 4 subtype 1 (geometry): ``px py pa sl sw`` -> noted in the metadata only;
- ``sonar`` type 1 subtype 1 (ranges): ``count r0 .. r(count-1)`` [m];
  type 1 subtype 2 or type 4 subtype 1 (geometry): ``count`` then per sensor either ``x y yaw`` (Player 2)
  or ``x y z roll pitch yaw`` (Player 3) -- told apart by the number of values;
- ``ranger`` type 1 subtype 1 (ranges): ``count r...``; type 4 subtype 1 (geometry):
  ``px py pz proll ppitch pyaw sw sl sh element_count`` then per element ``x y z roll pitch yaw`` and then
  per element ``sw sl sh`` (a sonar-like ranger: one pose per element).

The ring: ``--ring`` if given, else the logged geometry with ``beam_half_angle_rad`` (default 15 deg, the
Pioneer sonar; a writelog geometry carries no cone) and ``max_range_m`` (default 5.0 m). Readings >=
max range are no echo (NaN). Several sonar/ranger devices: ``device="sonar:0"`` (default: the first
sonar, else the first ranger). Other interfaces are counted in ``metadata["ignored_interfaces"]``.
"""
from __future__ import annotations

import math
import re
from collections import defaultdict
from pathlib import Path
from typing import Any, Optional

import numpy as np

from ..recording import Recording, Ring, Sensor
from sonarslam.factors.se2 import wrap_angle
from . import (FormatError, check_times, is_number, make_recording, order_odometry,
               read_text_lines)

HEADER_RE = re.compile(r"^\d+(\.\d+)?\s+\d+\s+\d+\s+[a-z][a-z0-9_]*\s+\d+\s+\d+\s+\d+")


def looks_like_player(path: Path) -> bool:
    try:
        from . import open_text
        with open_text(path) as f:
            for _ in range(50):
                line = f.readline()
                if not line:
                    return False
                if line.startswith("#") or not line.strip():
                    continue
                return bool(HEADER_RE.match(line))
    except (OSError, UnicodeDecodeError):
        return False
    return False


def _nums(where: str, words: list[str], what: str) -> np.ndarray:
    try:
        return np.array([float(x) for x in words])
    except ValueError:
        bad = next(x for x in words if not is_number(x))
        raise FormatError(f"{where}: {what}: {bad!r} is not a number") from None



def read(path: Path | str, ring: Optional[Ring] = None, device: Optional[str] = None,
         beam_half_angle_rad: float = math.radians(15.0), max_range_m: float = 5.0) -> Recording:
    path = Path(path)
    log = _Log(path)
    for lineno, line in enumerate(read_text_lines(path), start=1):
        log.add_line(lineno, line)
    meta = log.meta
    if log.ignored:
        meta["ignored_interfaces"] = dict(log.ignored)
    if not log.odom:
        raise FormatError(f"{path.name}: no position2d data lines (type 1 subtype 1): no odometry")
    scans = log.scans
    if device is None:
        devs = sorted(d for d in scans if d.startswith("sonar:")) or sorted(scans)
        if not devs:
            raise FormatError(f"{path.name}: no sonar or ranger data lines")
        device = devs[0]
    if device not in scans:
        raise FormatError(f"{path.name}: device {device!r} has no data lines (devices: {sorted(scans)})")
    meta["device"] = device
    rows = scans[device]
    n = len(rows[0][1])
    for t, r, where in rows:
        if len(r) != n:
            raise FormatError(f"{where}: {device} has {len(r)} ranges, its first line had {n}")
    if ring is None:
        ring = _ring_from_geometry(path, device, log.geoms, n, beam_half_angle_rad, max_range_m, meta)
    elif len(ring) < n:
        raise FormatError(f"{path.name}: {device} has {n} ranges but ring {ring.name!r} has {len(ring)} sensors")
    rejected: dict[str, int] = defaultdict(int)
    oa = np.array(log.odom)
    ot, op, _ = order_odometry(path, oa[:, 0], oa[:, 1:], rejected, log.odom_where, what="position2d")
    op[:, 2] = wrap_angle(op[:, 2])
    t = np.array([x[0] for x in rows])
    check_times(path, device, t, [x[2] for x in rows], strict=False)
    r = np.vstack([x[1] for x in rows])
    bad = ~np.isfinite(r) | (r < 0)
    if bad.any():
        rejected["range_invalid_value"] += int(bad.sum())
    r = np.where(r >= ring.max_ranges()[:n], np.nan, r)
    keep = ~bad.reshape(-1)
    return make_recording(path, ot, op, np.repeat(t, n)[keep], np.tile(np.arange(n), len(t))[keep],
                          r.reshape(-1)[keep], ring, meta, dict(rejected))


class _Log:
    """What the lines of a writelog hold, line by line (``add_line``)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.odom: list[tuple] = []
        self.odom_where: list[str] = []
        self.scans: dict[str, list] = defaultdict(list)         # "sonar:0" -> [(t, ranges, where)]
        self.geoms: dict[str, np.ndarray] = {}                 # device -> (n, 3) sensor poses
        self.ignored: dict[str, int] = defaultdict(int)
        self.meta: dict[str, Any] = {"format": "player-writelog",
                                     "units_converted_from": "none (Player logs are SI)"}

    def add_line(self, lineno: int, line: str) -> None:
        s = line.strip()
        if not s or s.startswith("#"):
            return
        w = s.split()
        where = f"line {lineno} of {self.path.name}"
        if len(w) < 7:
            raise FormatError(f"{where}: a writelog line needs the 7 header fields (time host robot interface "
                              f"index type subtype), got {len(w)}")
        try:
            t = float(w[0])
            idx, typ, sub = int(w[4]), int(w[5]), int(w[6])
        except ValueError:
            raise FormatError(f"{where}: header fields time/index/type/subtype must be numbers: {w[:7]}") from None
        iface, payload = w[3], w[7:]
        dev = f"{iface}:{idx}"
        if iface == "position2d" and (typ, sub) == (1, 1):
            if len(payload) < 7:
                raise FormatError(f"{where}: position2d data needs 7 numbers (px py pa vx vy va stall), "
                                  f"got {len(payload)}")
            v = _nums(where, payload[:3], "position2d pose")
            self.odom.append((t, v[0], v[1], v[2]))
            self.odom_where.append(where)
        elif iface == "position2d" and (typ, sub) == (4, 1):
            self.meta["position2d_geometry"] = [float(x) for x in _nums(where, payload[:5], "position2d geometry")]
        elif iface in ("sonar", "ranger") and (typ, sub) == (1, 1):
            if not payload:
                raise FormatError(f"{where}: {iface} data needs a count")
            n = _count(where, payload[0], iface)
            if len(payload) - 1 != n:
                raise FormatError(f"{where}: {iface} data says {n} ranges, got {len(payload) - 1}")
            self.scans[dev].append((t, _nums(where, payload[1:], f"{iface} ranges"), where))
        elif (iface == "sonar" and (typ, sub) in ((1, 2), (4, 1))):
            self.geoms[dev] = _sonar_geometry(where, payload)
        elif iface == "ranger" and (typ, sub) == (4, 1):
            self.geoms[dev] = _ranger_geometry(where, payload)
        else:
            self.ignored[f"{iface} {typ}:{sub}"] += 1


def _sonar_geometry(where: str, payload: list[str]) -> np.ndarray:
    n = _count(where, payload[0] if payload else "", "sonar geometry")
    vals = _nums(where, payload[1:], "sonar geometry")
    if n == 0 or len(vals) not in (3 * n, 6 * n):
        raise FormatError(f"{where}: sonar geometry says {n} poses, needs {3 * n} (x y yaw) or {6 * n} "
                          f"(x y z roll pitch yaw) numbers, got {len(vals)}")
    per = len(vals) // n
    g = vals.reshape(n, per)
    return np.c_[g[:, 0], g[:, 1], g[:, per - 1]]


def _ranger_geometry(where: str, payload: list[str]) -> np.ndarray:
    vals = _nums(where, payload, "ranger geometry")
    if len(vals) < 10:
        raise FormatError(f"{where}: ranger geometry needs 9 device numbers and an element count, got "
                          f"{len(vals)} numbers")
    n = int(vals[9])
    if len(vals) != 10 + 6 * n + 3 * n:
        raise FormatError(f"{where}: ranger geometry with {n} elements needs {10 + 9 * n} numbers, got "
                          f"{len(vals)}")
    g = vals[10:10 + 6 * n].reshape(n, 6)
    return np.c_[g[:, 0], g[:, 1], g[:, 5]]


def _ring_from_geometry(path: Path, device: str, geoms: dict[str, np.ndarray], n: int,
                        beam_half_angle_rad: float, max_range_m: float, meta: dict[str, Any]) -> Ring:
    if device not in geoms:
        raise FormatError(f"{path.name}: no geometry line for {device} (type 4 subtype 1): sensor poses "
                          f"unknown; give --ring NAME|FILE")
    g = geoms[device]
    if len(g) != n:
        raise FormatError(f"{path.name}: {device} geometry has {len(g)} sensors but its data lines {n}")
    meta["ring_from"] = (f"{device} geometry; beam half-angle {beam_half_angle_rad:.4f} rad and max range "
                         f"{max_range_m} m assumed (writelog carries neither)")
    return Ring(f"player-{device.replace(':', '')}", tuple(
        Sensor(float(x), float(y), float(wrap_angle(a)), beam_half_angle_rad, 0.0, max_range_m)
        for x, y, a in g))


def _count(where: str, tok: str, what: str) -> int:
    try:
        v = float(tok)
    except ValueError:
        raise FormatError(f"{where}: {what} count {tok!r} is not a number") from None
    if v != int(v) or v < 0:
        raise FormatError(f"{where}: {what} count {tok} must be a whole number >= 0")
    return int(v)
