"""Column-mapped CSV / whitespace text, described by a small YAML (or dict) of columns and units.

A description (all keys but ``ring``, ``odometry`` and ``ranges`` optional)::

    name: udacity-pioneer8
    ring: udacity8                 # preset name, ring YAML path, or an inline {name, sensors: [...]}
    delimiter: whitespace          # whitespace | "," | ";" | "tab"
    comment: "#"                   # lines starting with it are skipped
    header: false                  # true: the first non-comment row names the columns
    odometry:
      file: poses.txt              # relative to the description (or the data file); default: the data file
      time: {column: 0, unit: ms}  # or  rate_hz: 3.0  (no timestamps: t = row / rate, say so)
      pose: {x: {column: 1, unit: mm}, y: {column: 2, unit: mm}, yaw: {column: 3, unit: deci_deg}}
      # or, wheel increments with an absolute heading:
      # increments: {left: {column: 0}, right: {column: 1}, metres_per_count: 0.005,
      #              yaw: {column: 2, unit: deg, sign: -1}}
    ranges:
      file: measurement.txt
      time: {column: 0, unit: ms}  # or rate_hz, or omitted = the odometry's time (same rows)
      columns: [1, 2, 3, 4, 5, 6, 7, 8]      # sensor i = i-th column
      unit: mm
      no_echo: [5110]              # values that mean "nothing detected" -> NaN (no echo)
      invalid: []                  # values that mean a failed reading -> refused, counted
      # or per sensor: sensors: [{column: 3, unit: cm, no_echo: [0]}, ...]

Columns are 0-based indices or, with ``header: true``, names. Units: m, cm, mm, in; s, ms, us, ns;
rad, deg, deci_deg (0.1 deg); ``sign: -1`` flips an axis. Built-in presets (``PRESETS``): ``udacity-pioneer8``,
``crazyflie-csv``, ``hobby-bigwheelbot`` and ``hobby-bigwheelbot-old``; their assumptions are in the
preset's ``notes`` and copied into the Recording's metadata.
"""
from __future__ import annotations

import copy
import math
from collections import defaultdict
from pathlib import Path
from typing import Any, Optional

import numpy as np
import yaml

from ..recording import Recording, Ring
from sonarslam.factors.se2 import wrap_angle
from ..rings import load_ring, ring_from_dict
from . import (FormatError, check_times, is_number, make_recording, order_odometry,
               read_text_lines)

LENGTH = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
TIME = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
ANGLE = {"rad": 1.0, "deg": math.pi / 180.0, "deci_deg": math.pi / 1800.0}

_HOBBY_RING = {"name": "hobby-bigwheelbot", "sensors": [
    # Front and rear SRF05 sonars, left and right IR; positions unknown -> robot centre. SRF05: 3 cm - 4 m,
    # beam ~55 deg wide in its datasheet plot -> we take 20 deg half-angle. IR (Sharp-type): 0.1 m to the
    # 0.6 m the sketch clamps at, narrow beam (5 deg half-angle), facing +-45 deg (README).
    {"x_m": 0.0, "y_m": 0.0, "yaw_rad": 0.0, "beam_half_angle_rad": 0.349, "min_range_m": 0.03,
     "max_range_m": 4.0, "radiation_type": 0},
    {"x_m": 0.0, "y_m": 0.0, "yaw_rad": math.pi - 1e-9, "beam_half_angle_rad": 0.349, "min_range_m": 0.03,
     "max_range_m": 4.0, "radiation_type": 0},
    {"x_m": 0.0, "y_m": 0.0, "yaw_rad": math.pi / 4, "beam_half_angle_rad": 0.087, "min_range_m": 0.1,
     "max_range_m": 0.6, "radiation_type": 1},
    {"x_m": 0.0, "y_m": 0.0, "yaw_rad": -math.pi / 4, "beam_half_angle_rad": 0.087, "min_range_m": 0.1,
     "max_range_m": 0.6, "radiation_type": 1},
]}

PRESETS: dict[str, dict[str, Any]] = {
    "udacity-pioneer8": {
        "name": "udacity-pioneer8", "ring": "udacity8", "delimiter": "whitespace",
        "notes": "sonar_udacity_pioneer8: t in ms (213 ms between rows; the lab text's 'seconds' do not fit), "
                 "x, y in mm, theta in 0.1 deg, ranges in mm, 5110 = no echo; rows of the two files aligned.",
        "odometry": {"file": "poses.txt", "time": {"column": 0, "unit": "ms"},
                     "pose": {"x": {"column": 1, "unit": "mm"}, "y": {"column": 2, "unit": "mm"},
                              "yaw": {"column": 3, "unit": "deci_deg"}}},
        "ranges": {"file": "measurement.txt", "time": {"column": 0, "unit": "ms"},
                   "columns": [1, 2, 3, 4, 5, 6, 7, 8], "unit": "mm", "no_echo": [5110]},
    },
    "crazyflie-csv": {
        "name": "crazyflie-csv", "ring": "crazyflie4", "delimiter": ",", "header": True,
        "notes": "sparse_tof_crazyflie CSV dumps: pose = (x, y) of the onboard estimate + yaw from the "
                 "quaternion; ranges r0..r3 = right, front, left, back [m] at t_ranger.",
        "odometry": {"time": {"column": "t", "unit": "s"},
                     "pose": {"x": {"column": "x", "unit": "m"}, "y": {"column": "y", "unit": "m"},
                              "yaw": {"column": "yaw", "unit": "rad"}}},
        "ranges": {"time": {"column": "t_ranger", "unit": "s"}, "columns": ["r0", "r1", "r2", "r3"],
                   "unit": "m"},
    },
    "hobby-bigwheelbot": {
        "name": "hobby-bigwheelbot", "ring": _HOBBY_RING, "delimiter": ",",
        "notes": "ultrasonic_hobby_bigwheelbot (Lenc,Renc,Yaw,FrontSonar,RearSonar,LeftIR,RightIR,Servo1,Servo2): "
                 "NO timestamps: we assume one record every 1/3 s (the sketch sends every >300 ms); distance "
                 "= (L+R)/2 * 5 mm per count (the authors' scripts); yaw = -Yaw deg (the MPU6050 yaw is "
                 "clockwise, the Pangolin script negates it); sonar 0 cm = no echo (pulse timeout), IR 60 cm "
                 "= no echo (the sketch's clamp); sensors at the robot centre (no drawing).",
        "odometry": {"rate_hz": 3.0,
                     "increments": {"left": {"column": 0}, "right": {"column": 1}, "metres_per_count": 0.005,
                                    "yaw": {"column": 2, "unit": "deg", "sign": -1}}},
        "ranges": {"sensors": [{"column": 3, "unit": "cm", "no_echo": [0]},
                               {"column": 4, "unit": "cm", "no_echo": [0]},
                               {"column": 5, "unit": "cm", "no_echo": [60]},
                               {"column": 6, "unit": "cm", "no_echo": [60]}]},
    },
    "hobby-bigwheelbot-old": {
        "name": "hobby-bigwheelbot-old", "ring": _HOBBY_RING, "delimiter": ",",
        "notes": "ultrasonic_hobby_bigwheelbot Garage_Square runs, OLDER 5-field format, UNVERIFIED guess of the "
                 "dataset README: FrontSonar cm, ?, Yaw deg, Lenc, Renc; 1/3 s per record as the newer format.",
        "odometry": {"rate_hz": 3.0,
                     "increments": {"left": {"column": 3}, "right": {"column": 4}, "metres_per_count": 0.005,
                                    "yaw": {"column": 2, "unit": "deg", "sign": -1}}},
        "ranges": {"sensors": [{"column": 0, "unit": "cm", "no_echo": [0]}]},
    },
}


def preset(name: str) -> dict[str, Any]:
    if name not in PRESETS:
        raise FormatError(f"unknown column preset {name!r}: presets are {', '.join(sorted(PRESETS))}")
    return copy.deepcopy(PRESETS[name])


def load_description(path: Path) -> dict[str, Any]:
    from ..yaml_file import load_yaml_file
    d = load_yaml_file(path, "column description", FormatError)
    if not isinstance(d, dict):
        raise FormatError(f"{Path(path).name}: a column description must be a mapping")
    return d


class _Table:
    """The numeric rows of one text file, with column lookup by index or header name."""

    def __init__(self, path: Path, desc: dict):
        self.path = path
        delim = desc.get("delimiter", "whitespace")
        sep = {"whitespace": None, "tab": "\t"}.get(delim, delim)
        comment = desc.get("comment", "#")
        self.names: Optional[list[str]] = None
        rows, self.lines = [], []
        width = None
        for lineno, line in enumerate(read_text_lines(path), start=1):
            s = line.strip()
            if not s or (comment and s.startswith(comment)):
                continue
            f = [x.strip() for x in (s.split() if sep is None else s.split(sep))]
            if desc.get("header") and self.names is None:
                self.names = f
                width = len(f)
                continue
            if width is None:
                width = len(f)
            if len(f) != width:
                raise FormatError(f"line {lineno} of {path.name}: {len(f)} fields, expected {width} "
                                  f"(as in the {'header' if self.names else 'first row'})")
            try:
                rows.append([float(x) for x in f])
            except ValueError:
                bad = next(i for i, x in enumerate(f) if not is_number(x))
                raise FormatError(f"line {lineno} of {path.name}: field {bad} "
                                  f"{'(' + self.names[bad] + ') ' if self.names else ''}= {f[bad]!r} is not a number"
                                  ) from None
            self.lines.append(lineno)
        if not rows:
            raise FormatError(f"{path.name}: no data rows")
        self.a = np.array(rows, dtype=float)

    def col(self, ref, what: str) -> np.ndarray:
        if isinstance(ref, str):
            if not self.names or ref not in self.names:
                raise FormatError(f"{self.path.name}: {what} names column {ref!r}, which is not in the header "
                                  f"{self.names}")
            ref = self.names.index(ref)
        if not isinstance(ref, int) or not 0 <= ref < self.a.shape[1]:
            raise FormatError(f"{self.path.name}: {what} column {ref!r} is not one of the {self.a.shape[1]} columns")
        return self.a[:, ref]

    def where(self, k: int) -> str:
        return f"line {self.lines[k]} of {self.path.name}"



def _scale(spec: dict, table: dict, what: str, default: Optional[str] = None) -> float:
    unit = spec.get("unit", default)
    if unit not in table:
        raise FormatError(f"{what}: unit {unit!r} is not one of {sorted(table)}")
    return table[unit] * float(spec.get("sign", 1))


def _times(tab: _Table, spec: dict, what: str, units: dict) -> np.ndarray:
    if "rate_hz" in spec:
        rate = float(spec["rate_hz"])
        units[f"{what}.time"] = f"none in the file: row / {rate} Hz (assumed)"
        return np.arange(len(tab.a)) / rate
    if "time" not in spec:
        raise FormatError(f"{tab.path.name}: {what} needs 'time' (column and unit) or 'rate_hz'")
    t = tab.col(spec["time"].get("column"), f"{what}.time") * _scale(spec["time"], TIME, f"{what}.time", "s")
    units[f"{what}.time"] = spec["time"].get("unit", "s")
    return t


def read(path: Path | str, ring: Optional[Ring] = None, description: Any = None, **options) -> Recording:
    """Read column-mapped text. ``path`` is a data file (with ``description`` a preset name, a dict or a
    description YAML path) or a description YAML itself (whose ``file`` keys name the data).

    A description is user input: a key it lacks or a value of the wrong kind (a list where a mapping is
    needed, text where a number is) is a FormatError naming the key, not a KeyError/TypeError."""
    try:
        return _read(Path(path), ring, description, **options)
    except KeyError as e:
        raise FormatError(f"{Path(path).name}: the column description lacks key {e} (see the description "
                          f"format in pipeline/formats/columns.py)") from None
    except (TypeError, AttributeError, ValueError) as e:
        if isinstance(e, FormatError) or type(e).__module__.startswith("sonarslam."):
            raise
        raise FormatError(f"{Path(path).name}: a value of the column description has the wrong kind "
                          f"({type(e).__name__}: {' '.join(str(e).split())[:120]})") from None


def _read(path: Path, ring: Optional[Ring], description: Any, **options) -> Recording:
    if options:
        raise FormatError(f"unknown column reader option(s) {sorted(options)}; known: ['description']")
    desc, tables = _description(path, description)
    units: dict[str, str] = {}
    rejected: dict[str, int] = defaultdict(int)
    od = desc["odometry"]
    otab = tables.table(od)
    ot = _times(otab, od, "odometry", units)
    pose = _odometry_pose(otab, od, units)
    ot2, pose2, _ = order_odometry(otab.path, ot, pose, rejected, [otab.where(k) for k in range(len(ot))])
    rd = desc["ranges"]
    rtab = tables.table(rd)
    if "time" in rd or "rate_hz" in rd:
        rt = _times(rtab, rd, "ranges", units)
    elif rtab is otab:
        rt = ot
    else:
        raise FormatError("column description: ranges in another file than the odometry need 'time' or 'rate_hz'")
    check_times(rtab.path, "ranges", rt, [rtab.where(k) for k in range(len(rt))], strict=False)
    n_sensors, tt, ss, rr = _readings(rtab, rd, rt, units, rejected)
    if ring is None:
        r = desc.get("ring")
        if r is None:
            raise FormatError(f"column description {desc.get('name', '')!r}: no 'ring'; give --ring")
        ring = ring_from_dict(r, desc.get("name", "ring")) if isinstance(r, dict) else load_ring(str(r))
    if len(ring) < n_sensors:
        raise FormatError(f"{rtab.path.name}: {n_sensors} range columns but ring {ring.name!r} has {len(ring)}")
    meta = {"format": f"columns:{desc.get('name', 'custom')}", "units_converted_from": units,
            "files": [str(p) for p in tables.tables]}
    if desc.get("notes"):
        meta["assumptions"] = desc["notes"]
    return make_recording(otab.path, ot2, pose2, np.concatenate(tt), np.concatenate(ss), np.concatenate(rr),
                          ring, meta, dict(rejected))


class _Tables:
    """The data files a description names, each parsed once (``table(section)``)."""

    def __init__(self, desc: dict, base_dir: Path, data: Optional[Path]) -> None:
        self.desc, self.base_dir, self.data = desc, base_dir, data
        self.tables: dict[Path, _Table] = {}

    def table(self, spec: dict) -> _Table:
        f = spec.get("file")
        # A preset naming a file ("poses.txt") applies to that file's folder: the data path given may be
        # either of the two files.
        p = (self.base_dir / f) if f else self.data
        if p is None:
            raise FormatError("column description: no data file given and no 'file' key")
        if not p.exists():
            raise FormatError(f"{p}: data file named by the column description does not exist")
        if p not in self.tables:
            self.tables[p] = _Table(p, self.desc)
        return self.tables[p]


def _description(path: Path, description: Any) -> tuple[dict, _Tables]:
    """The description (a preset name, a mapping, a YAML path, or ``path`` itself when it is the YAML)
    and the data files it applies to."""
    if description is None:
        if path.suffix.lower() in (".yaml", ".yml"):
            desc, base_dir, data = load_description(path), path.parent, None
        else:
            raise FormatError(f"{path.name}: a column-mapped text log needs a description (a preset: "
                              f"{', '.join(sorted(PRESETS))}, or a YAML of columns and units)")
    else:
        if isinstance(description, dict):
            desc = copy.deepcopy(description)
        elif str(description) in PRESETS:
            desc = preset(str(description))
        else:
            desc = load_description(Path(description))
        base_dir, data = path.parent, path
    for key in ("odometry", "ranges"):
        if not isinstance(desc.get(key), dict):
            raise FormatError(f"column description {desc.get('name', '')!r}: needs a '{key}' mapping")
    return desc, _Tables(desc, base_dir, data)


def _odometry_pose(otab: _Table, od: dict, units: dict[str, str]) -> np.ndarray:
    """(N, 3) odometry poses [m, m, rad] from pose columns or from encoder increments and a heading."""
    if "pose" in od:
        ps = od["pose"]
        try:
            x = otab.col(ps["x"]["column"], "odometry.x") * _scale(ps["x"], LENGTH, "odometry.x", "m")
            y = otab.col(ps["y"]["column"], "odometry.y") * _scale(ps["y"], LENGTH, "odometry.y", "m")
            yaw = otab.col(ps["yaw"]["column"], "odometry.yaw") * _scale(ps["yaw"], ANGLE, "odometry.yaw", "rad")
        except KeyError as e:
            raise FormatError(f"column description: odometry.pose needs x, y and yaw with a column ({e})") from None
        units.update({"odometry.x": ps["x"].get("unit", "m"), "odometry.y": ps["y"].get("unit", "m"),
                      "odometry.yaw": ps["yaw"].get("unit", "rad")})
    elif "increments" in od:
        inc = od["increments"]
        m = float(inc.get("metres_per_count", 1.0))
        left = otab.col(inc["left"]["column"], "odometry.left")
        right = otab.col(inc["right"]["column"], "odometry.right")
        heading = np.unwrap(otab.col(inc["yaw"]["column"], "odometry.yaw")
                            * _scale(inc["yaw"], ANGLE, "odometry.yaw", "rad"))
        d = 0.5 * (left + right) * m
        # Integrate with the mean heading of each step (the heading is absolute, from an IMU).
        mid = np.r_[heading[0], 0.5 * (heading[1:] + heading[:-1])]
        x, y, yaw = np.cumsum(d * np.cos(mid)), np.cumsum(d * np.sin(mid)), heading
        units.update({"odometry.increments": f"encoder counts x {m} m", "odometry.yaw":
                      f"{inc['yaw'].get('unit', 'rad')} x sign {inc['yaw'].get('sign', 1)}"})
    else:
        raise FormatError("column description: odometry needs 'pose' or 'increments'")
    return np.c_[x, y, wrap_angle(yaw)]


def _readings(rtab: _Table, rd: dict, rt: np.ndarray, units: dict[str, str],
              rejected: dict[str, int]) -> tuple[int, list, list, list]:
    """The number of range columns, and the readings' stamps, sensor indices and ranges [m] (lists of
    arrays): a wide table (a column per sensor) or a long one (``long``: a row per reading)."""
    if rd.get("long"):
        # Long table: one row per reading, with the sensor index in its own column.
        sidx = rtab.col(rd["sensor_column"], "ranges.sensor_column")
        if np.any(sidx != np.round(sidx)) or np.any(sidx < 0):
            k = int(np.flatnonzero((sidx != np.round(sidx)) | (sidx < 0))[0])
            raise FormatError(f"{rtab.where(k)}: sensor index {sidx[k]} is not a whole number >= 0")
        n_s = int(sidx.max()) + 1 if len(sidx) else 0
        raw = rtab.col(rd["range_column"], "ranges.range_column")
        v = raw * _scale(rd, LENGTH, "ranges", "m")
        v = np.where(np.isin(raw, rd.get("no_echo", [])), np.nan, v)
        inv = np.isin(raw, rd.get("invalid", [])) | (raw < 0)
        if inv.any():
            rejected["range_invalid_value"] += int(inv.sum())
        units["ranges"] = rd.get("unit", "m")
        return n_s, [rt[~inv]], [sidx[~inv].astype(np.int64)], [v[~inv]]
    if "sensors" in rd:
        sensors = rd["sensors"]
    elif "columns" in rd:
        sensors = [{"column": c, "unit": rd.get("unit", "m"), "no_echo": rd.get("no_echo", []),
                    "invalid": rd.get("invalid", [])} for c in rd["columns"]]
    else:
        raise FormatError("column description: ranges need 'columns' or 'sensors'")
    tt, ss, rr = [], [], []
    for i, s in enumerate(sensors):
        raw = rtab.col(s["column"], f"ranges sensor {i}")
        v = raw * _scale(s, LENGTH, f"ranges sensor {i}", "m")
        inv = np.isin(raw, s.get("invalid", [])) | ~np.isfinite(raw) | (raw < 0)
        if inv.any():
            rejected["range_invalid_value"] += int(inv.sum())
        v = np.where(np.isin(raw, s.get("no_echo", [])), np.nan, v)
        tt.append(rt[~inv]); ss.append(np.full(int((~inv).sum()), i)); rr.append(v[~inv])
        units[f"ranges.{i}"] = s.get("unit", "m") + (f", no echo = {s['no_echo']}" if s.get("no_echo") else "")
    return len(sensors), tt, ss, rr


def sniff_preset(path: Path) -> Optional[str]:
    """The built-in preset a data file looks like, or None."""
    try:
        from . import open_text
        with open_text(path) as f:
            head = [f.readline() for _ in range(5)]
    except (OSError, UnicodeDecodeError):
        return None
    first = head[0].strip()
    if first.startswith("# Crazyflie"):
        return "crazyflie-csv"
    if path.name in ("measurement.txt", "poses.txt") and (path.parent / "poses.txt").exists() \
            and (path.parent / "measurement.txt").exists():
        return "udacity-pioneer8"
    f = first.split(",")
    if all(is_number(x) for x in f):
        if len(f) == 9:
            return "hobby-bigwheelbot"
        if len(f) == 5:
            return "hobby-bigwheelbot-old"
    return None


def write(rec: Recording, path: Path | str) -> dict[str, Any]:
    """Write a Recording as one whitespace text file and return its column description.

    One row per odometry stamp: ``t_s x_m y_m yaw_rad``; readings go to ``<path>.ranges.txt`` as
    ``t_s sensor range_m`` (NaN = no echo) -- a long table, since sensors fire at their own times. The
    description (``<path>.columns.yaml``) reads both back (``read(description_path)``).
    """
    path = Path(path)
    rpath = path.with_name(path.name + ".ranges.txt")
    np.savetxt(path, np.c_[rec.odom_t, rec.odom_pose], fmt="%.9f", header="t_s x_m y_m yaw_rad")
    np.savetxt(rpath, np.c_[rec.range_t, rec.range_sensor, rec.range_m], fmt="%.9f",
               header="t_s sensor range_m")
    desc = {"name": "sonarslam-columns", "ring": _ring_dict(rec.ring), "delimiter": "whitespace",
            "odometry": {"file": path.name, "time": {"column": 0, "unit": "s"},
                         "pose": {"x": {"column": 1, "unit": "m"}, "y": {"column": 2, "unit": "m"},
                                  "yaw": {"column": 3, "unit": "rad"}}},
            "ranges": {"file": rpath.name, "long": True, "time": {"column": 0, "unit": "s"},
                       "sensor_column": 1, "range_column": 2, "unit": "m"}}
    path.with_name(path.name + ".columns.yaml").write_text(yaml.safe_dump(desc, sort_keys=False))
    return desc


def _ring_dict(ring: Ring) -> dict:
    from ..rings import ring_to_dict
    return ring_to_dict(ring)
