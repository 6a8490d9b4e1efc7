"""CARMEN text logs (``.clf`` / ``.log``, plain or gzip): ODOM, FLASER, ROBOTLASER1, SONAR, TRUEPOS, PARAM.

Every line is ``NAME fields... ipc_timestamp ipc_hostname logger_timestamp``. Lines are parsed by counts,
not by positions: the message's own counts (FLASER ``n``, ROBOTLASER1 ``n`` and ``n_remissions``, SONAR
``n``) say where the fields end; the next token is the ipc timestamp (the time used here); host and logger
timestamp may be missing. ``#`` lines are comments; message names we do not use (NEFF, SYNC, RAWLASER...)
are counted in ``metadata["ignored_messages"]``; a line whose first token is not a message name is an
error.

- ``ODOM x y theta tv rv accel``: the odometry stream. Without ODOM lines, the odometry poses carried by
  the laser lines are used.
- ``TRUEPOS true_x true_y true_theta odom_x odom_y odom_theta``: ground truth.
- ``FLASER n r1..rn x y theta odom_x odom_y odom_theta``: a laser carries no angles. Convention chosen
  here (``flaser_angles="auto"``): 180 beams -> CARMEN/GMapping's 1 deg steps from -90 deg (-90..+89 deg);
  any other n -> n beams spread evenly over -90..+90 deg (step pi/(n-1), which matches the fr079 bag).
  ``flaser_angles="span"`` uses the even spread for 180 beams too (what the Freiburg bag converter did).
  The laser offset: PARAM ``robot_frontlaser_offset`` (metres forward) if present, else
  ``laser_offset_m`` (default 0, noted in the metadata; fr079's laser sits 0.04 m forward).
- ``ROBOTLASER1 laser_type start_angle fov angular_res max_range accuracy remission_mode n r1..rn
  n_rem rem... laser_x laser_y laser_theta robot_x robot_y robot_theta tv rv fwd_safety side_safety
  turn_axis``: angles from start_angle + i * angular_res; the laser offset = robot pose^-1 * laser pose.
- A laser log becomes a virtual sonar ring (``--ring``, default ``pioneer-front8``); ranges >=
  ``laser_max_range_m`` (default 80 m: the SICK reports 81.9 m for "no return"; ROBOTLASER1 lines carry
  their own max_range) are "no return", ranges < ``laser_min_range_m`` (default 0.1 m) invalid.
- ``SONAR cone_angle n r1..rn x1 y1 th1 ... xn yn thn``: cone_angle is the full cone; the ring comes from
  the first SONAR line's geometry, max range from ``sonar_max_range_m`` (default 5.0 m, CARMEN logs do
  not carry it); a range >= max range is no echo (NaN).

Time: the ipc_timestamp of each line; a stream going backwards is an error naming the line. Some logs have
broken stamps (the Radish "corrected" GMapping outputs print times with %g: csail's absolute stamps all
round to 1.13486e+09, freiburg-campus's are all 0, infinite-corridor's run negative); read them with
``time_source="line_order"`` (one line = 0.1 s, stated in the metadata). In GMapping outputs, the ODOM
line written just before each NEFF line carries an unset stamp; it is refused and counted.
"""
from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path
from typing import Any, Optional

import numpy as np

from ..recording import Recording, Ring, Sensor
from sonarslam.factors.se2 import between, wrap_angle
from ..rings import ring_from_name
from ..virtual_ring import laser_to_readings
from . import (FormatError, check_times, drop_repeated_odometry, is_number, make_recording,
               order_odometry, read_text_lines)

KNOWN = ("ODOM", "FLASER", "RLASER", "ROBOTLASER1", "SONAR", "TRUEPOS", "PARAM")
OPTIONS = {"flaser_angles": "auto", "laser_offset_m": None, "laser_max_range_m": 80.0,
           "laser_min_range_m": 0.1, "sonar_max_range_m": 5.0, "laser": None,
           "time_source": "auto"}
# time_source="line_order": synthetic time, one line = 0.1 s (not physical; keeps the file's order).
# time_source="auto" (default): the log's ipc stamps, unless more than 10 % of the odometry records repeat
# the previous stamp with another pose (stamps printed too coarsely, as in six of the Radish GMapping
# logs): then line order, with the reason in metadata["time_note"]. time_source="ipc" makes that an error.
LINE_PERIOD_S = 0.1


class CoarseStampsError(FormatError):
    """The log's stamps are too coarse to order its records (see time_source)."""

    def __init__(self, msg: str, count: int, total: int):
        super().__init__(msg)
        self.count, self.total = count, total


def looks_like_carmen(path: Path) -> bool:
    """A CARMEN log: its first non-comment line starts with a known message name."""
    try:
        for line in read_text_lines_head(path, 50):
            w = line.split()
            if not w or w[0].startswith("#"):
                continue
            return w[0] in KNOWN or w[0] in ("NEFF", "SYNC", "RAWLASER1", "ROBOTLASER2", "GPSNMEA")
    except (OSError, UnicodeDecodeError, EOFError):
        return False
    return False


def read_text_lines_head(path: Path, n: int) -> list[str]:
    from . import open_text
    out = []
    with open_text(path) as f:
        for _ in range(n):
            line = f.readline()
            if not line:
                break
            out.append(line)
    return out


class _Line:
    """Token access with errors naming the line, the message and the count rule."""

    def __init__(self, fname: str, lineno: int, words: list[str], line_order: bool = False):
        self.fname, self.lineno, self.w, self.line_order = fname, lineno, words, line_order
        self.name = words[0]

    def where(self) -> str:
        return f"line {self.lineno} of {self.fname}"

    def numbers(self, start: int, count: int, what: str) -> np.ndarray:
        got = self.w[start:start + count]
        bad = next((i for i, x in enumerate(got) if not is_number(x)), None)
        if len(got) < count or bad is not None:
            # Too few numbers when the line ends, or when the first non-number is the trailer's host name
            # (``... ipc_timestamp host logger_timestamp``): a count problem, reported as such.
            first = start + bad if bad is not None else len(self.w)
            if first >= len(self.w) or first == len(self.w) - 2:
                n_numbers = first - start - (1 if first == len(self.w) - 2 else 0)
                raise FormatError(f"{self.where()}: {self.name} needs {what}, got {max(n_numbers, 0)}")
            raise FormatError(f"{self.where()}: {self.name} field {first} = {self.w[first]!r} is not a number "
                              f"({what})")
        return np.array([float(x) for x in got])

    def count(self, i: int, what: str) -> int:
        if i >= len(self.w):
            raise FormatError(f"{self.where()}: {self.name} ends before its {what}")
        try:
            v = float(self.w[i])
        except ValueError:
            raise FormatError(f"{self.where()}: {self.name} {what} = {self.w[i]!r} is not a number") from None
        if v != int(v) or v < 0:
            raise FormatError(f"{self.where()}: {self.name} {what} = {self.w[i]} must be a count >= 0")
        return int(v)

    def stamp(self, i: int) -> float:
        if self.line_order:
            return self.lineno * LINE_PERIOD_S
        if i >= len(self.w):
            raise FormatError(f"{self.where()}: {self.name} has no ipc_timestamp after its {i - 1} fields "
                              f"(the line is cut short)")
        try:
            t = float(self.w[i])
        except ValueError:
            raise FormatError(f"{self.where()}: {self.name} ipc_timestamp {self.w[i]!r} is not a number; the "
                              f"line has more or fewer fields than its counts say") from None
        if not math.isfinite(t):
            raise FormatError(f"{self.where()}: {self.name} ipc_timestamp {self.w[i]} is not finite")
        return t



def parse(path: Path | str, time_source: str = "ipc") -> dict[str, Any]:
    """Parse a CARMEN log into per-message arrays (no unit or frame decisions yet).

    ``time_source="line_order"`` stamps every line with its line number * LINE_PERIOD_S instead of its
    ipc_timestamp (for logs whose stamps are broken, see ``read``)."""
    if time_source not in ("ipc", "line_order"):
        raise FormatError(f"CARMEN reader option time_source={time_source!r}: must be auto, ipc or line_order")
    path = Path(path)
    fname = path.name
    out: dict[str, Any] = {"odom": [], "odom_where": [], "truth": [], "truth_where": [],
                           "flaser": [], "robotlaser": [], "sonar": [], "params": {},
                           "ignored": defaultdict(int), "counts": defaultdict(int),
                           "odom_line": [], "gmapping_odom_lines": set()}
    prev = None
    for lineno, raw in enumerate(read_text_lines(path), start=1):
        w = raw.split()
        if not w or w[0].startswith("#"):
            continue
        name = w[0]
        if not (name[0].isalpha() and (name.isupper() or name.replace("_", "").isalnum())):
            raise FormatError(f"line {lineno} of {fname}: unknown message type {name!r} (a CARMEN line starts "
                              f"with a message name such as ODOM or FLASER)")
        L = _Line(fname, lineno, w, time_source == "line_order")
        out["counts"][name] += 1
        if name == "NEFF" and prev is not None and prev[0] == "ODOM":
            out["gmapping_odom_lines"].add(prev[1])
        prev = (name, lineno)
        if name == "ODOM":
            v = L.numbers(1, 6, "6 numbers (x y theta tv rv accel)")
            out["odom"].append((L.stamp(7), v[0], v[1], v[2]))
            out["odom_where"].append(L.where())
            out["odom_line"].append(lineno)
        elif name == "TRUEPOS":
            v = L.numbers(1, 6, "6 numbers (true_x true_y true_theta odom_x odom_y odom_theta)")
            out["truth"].append((L.stamp(7), v[0], v[1], v[2]))
            out["truth_where"].append(L.where())
        elif name in ("FLASER", "RLASER"):
            n = L.count(1, "beam count n")
            v = L.numbers(2, n + 6, f"n + 6 = {n + 6} numbers after n (ranges, laser pose, odometry pose)")
            if name == "FLASER":
                out["flaser"].append((L.stamp(2 + n + 6), v[:n], v[n:n + 3], v[n + 3:n + 6], L.where()))
            else:
                out["ignored"]["RLASER"] += 1
        elif name == "ROBOTLASER1":
            head = L.numbers(1, 7, "7 numbers (laser_type start_angle fov angular_res max_range accuracy "
                                   "remission_mode)")
            n = L.count(8, "beam count n")
            r = L.numbers(9, n, f"{n} ranges")
            nrem = L.count(9 + n, "remission count")
            base = 10 + n + nrem
            tail = L.numbers(base, 11, "11 numbers after the remissions (laser pose, robot pose, tv rv, "
                                       "forward/side safety, turn axis)")
            out["robotlaser"].append((L.stamp(base + 11), head, r, tail[0:3], tail[3:6], L.where()))
        elif name == "SONAR":
            cone = L.numbers(1, 1, "a cone angle")[0]
            n = L.count(2, "sonar count n")
            v = L.numbers(3, 4 * n, f"n ranges + 3n geometry numbers = {4 * n}")
            out["sonar"].append((L.stamp(3 + 4 * n), cone, v[:n], v[n:].reshape(n, 3), L.where()))
        elif name == "PARAM":
            if len(w) < 3:
                raise FormatError(f"{L.where()}: PARAM needs a name and a value, got {len(w) - 1} fields")
            out["params"][w[1]] = w[2]
        else:
            out["ignored"][name] += 1
    return out


def read(path: Path | str, ring: Optional[Ring] = None, **options) -> Recording:
    """Read a CARMEN log into a Recording (see the module docstring for the conventions and options)."""
    path = Path(path)
    unknown = set(options) - set(OPTIONS)
    if unknown:
        raise FormatError(f"unknown CARMEN reader option(s) {sorted(unknown)}; known: {sorted(OPTIONS)}")
    o = dict(OPTIONS)
    o.update(options)
    if o["time_source"] == "auto":
        try:
            return read(path, ring, **{**options, "time_source": "ipc"})
        except CoarseStampsError as e:
            rec = read(path, ring, **{**options, "time_source": "line_order"})
            rec.metadata["time_note"] = (f"time_source=auto fell back to line order ({e.count} of {e.total} "
                                         f"odometry records repeat the previous stamp with another pose); "
                                         + rec.metadata.get("time_note", ""))
            return rec
    p = parse(path, o["time_source"])
    rejected: dict[str, int] = defaultdict(int)
    meta: dict[str, Any] = {"format": "carmen", "carmen_messages": dict(p["counts"]),
                            "units_converted_from": "none (CARMEN logs are SI)"}
    if p["params"]:
        meta["carmen_params"] = dict(p["params"])
    if p["ignored"]:
        meta["ignored_messages"] = dict(p["ignored"])

    # Odometry: ODOM lines, else the odometry poses of the laser lines.
    if p["odom"]:
        oa = np.array(p["odom"])
        where = p["odom_where"]
        meta["odometry_from"] = "ODOM"
    else:
        rows = [(t, *od) for t, _, _, od, _ in p["flaser"]] + [(t, *rp) for t, _, _, _, rp, _ in p["robotlaser"]]
        where = [x[-1] for x in p["flaser"]] + [x[-1] for x in p["robotlaser"]]
        if not rows:
            raise FormatError(f"{path.name}: no ODOM lines and no laser lines carrying odometry")
        oa = np.array(rows)
        meta["odometry_from"] = "odometry poses of the laser lines (no ODOM lines)"
    # GMapping's output logs (the Radish "corrected" logs) write, after each scan, an ODOM line with the
    # corrected pose and an unset stamp (0, 3.7, 1e-153...) followed by a NEFF line: such ODOM lines have
    # no time, so they are refused and counted (``gmapping_odom_unset_stamp``).
    if o["time_source"] == "line_order":
        meta["time_note"] = (f"time_source=line_order: stamps are line number * {LINE_PERIOD_S} s, not the "
                             f"log's ipc_timestamps (durations and rates are not physical)")
    elif p["odom"] and p["gmapping_odom_lines"]:
        bad = np.isin(np.array(p["odom_line"]), np.array(sorted(p["gmapping_odom_lines"])))
        rejected["gmapping_odom_unset_stamp"] += int(bad.sum())
        oa = oa[~bad]
        where = [w for w, b in zip(where, bad) if not b]
    rep = defaultdict(int)
    ot, op, kept = drop_repeated_odometry(oa[:, 0], oa[:, 1:4], rep)
    if rep.get("odom_repeated_stamp", 0) > 0.1 * len(oa):
        first = where[int(np.flatnonzero(~kept)[0])]
        raise CoarseStampsError(f"{first}: {rep['odom_repeated_stamp']} of {len(oa)} odometry records repeat "
                                f"the previous stamp with another pose (first here): the stamps are too coarse "
                                f"or broken; read with time_source=line_order", rep["odom_repeated_stamp"], len(oa))
    for k, v in rep.items():
        rejected[k] += v
    ot, op, _ = order_odometry(path, ot, op, rejected, [w for w, k in zip(where, kept) if k], what="ODOM")
    op[:, 2] = wrap_angle(op[:, 2])

    truth_t = truth_pose = None
    if p["truth"]:
        ta = np.array(p["truth"])
        tt, tp, tk = drop_repeated_odometry(ta[:, 0], ta[:, 1:4], defaultdict(int))
        check_times(path, "TRUEPOS", tt, [w for w, k in zip(p["truth_where"], tk) if k])
        truth_t, truth_pose = tt, tp

    if p["sonar"]:
        rt, rs, rm, ring = _sonar(path, p["sonar"], ring, o, rejected, meta)
    elif p["flaser"] or p["robotlaser"]:
        rt, rs, rm, ring = _laser(path, p, ring, o, rejected, meta)
    else:
        raise FormatError(f"{path.name}: no range data (no SONAR, FLASER or ROBOTLASER1 lines)")
    return make_recording(path, ot, op, rt, rs, rm, ring, meta, dict(rejected), truth_t, truth_pose)


def _sonar(path, rows, ring, o, rejected, meta):
    t = np.array([r[0] for r in rows])
    check_times(path, "SONAR", t, [r[-1] for r in rows], strict=False)
    n = len(rows[0][2])
    for r in rows:
        if len(r[2]) != n:
            raise FormatError(f"{r[-1]}: SONAR has {len(r[2])} sonars, the first SONAR line had {n}")
    rmax = _number_option(o, "sonar_max_range_m")
    if ring is None:
        cone, geom = rows[0][1], rows[0][3]
        ring = Ring("carmen-sonar", tuple(Sensor(float(x), float(y), float(wrap_angle(th)), cone / 2.0, 0.0, rmax)
                                          for x, y, th in geom))
        meta["ring_from"] = f"first SONAR line geometry; max range {rmax} m (option sonar_max_range_m)"
    elif len(ring) < n:
        raise FormatError(f"{path.name}: SONAR lines have {n} sonars but ring {ring.name!r} has {len(ring)}")
    r = np.vstack([x[2] for x in rows])
    maxes = ring.max_ranges()[:n]
    bad = ~np.isfinite(r) | (r < 0)
    if bad.any():
        rejected["range_invalid_value"] += int(bad.sum())
    r = np.where(r >= maxes, np.nan, r)          # CARMEN writes the max range for "no echo"
    keep = ~bad.reshape(-1)
    return (np.repeat(t, n)[keep], np.tile(np.arange(n), len(t))[keep], r.reshape(-1)[keep], ring)


def _number_option(o: dict, key: str) -> float:
    """A numeric reader option, finite; FormatError naming it otherwise."""
    v = o[key]
    if isinstance(v, bool) or not isinstance(v, (int, float, str)) or not is_number(str(v)) \
            or not math.isfinite(float(v)):
        raise FormatError(f"CARMEN reader option {key}={v!r}: must be a finite number")
    return float(v)


def _flaser_angles(n: int, mode: str) -> tuple[np.ndarray, str]:
    if mode not in ("auto", "span", "carmen"):
        raise FormatError(f"CARMEN reader option flaser_angles={mode!r}: must be auto, carmen or span")
    if n == 180 and mode in ("auto", "carmen"):
        return np.radians(-90.0 + np.arange(n)), "180 beams: 1 deg steps from -90 deg (CARMEN/GMapping)"
    if mode == "carmen":
        return -np.pi / 2 + np.arange(n) * np.pi / n, f"{n} beams: steps of pi/{n} from -90 deg"
    return -np.pi / 2 + np.arange(n) * (np.pi / (n - 1) if n > 1 else 0.0), \
        f"{n} beams spread evenly over -90..+90 deg (step pi/{n - 1})"


def _laser(path, p, ring, o, rejected, meta):
    kinds = [k for k, rows in (("FLASER", p["flaser"]), ("ROBOTLASER1", p["robotlaser"])) if rows]
    kind = o["laser"] or kinds[0]
    if kind not in kinds:
        raise FormatError(f"{path.name}: option laser={kind!r} but the log has {kinds}")
    if len(kinds) > 1:
        meta["laser_note"] = f"log has {kinds}; using {kind} (option laser)"
    if ring is None:
        ring = ring_from_name("pioneer-front8")
        meta["ring_note"] = ("laser log mapped through the default virtual ring 'pioneer-front8'; give --ring "
                             "to choose another")
    lmin, lmax = _number_option(o, "laser_min_range_m"), _number_option(o, "laser_max_range_m")
    if kind == "FLASER":
        rows = p["flaser"]
        n = len(rows[0][1])
        for r in rows:
            if len(r[1]) != n:
                raise FormatError(f"{r[-1]}: FLASER has {len(r[1])} beams, the first FLASER line had {n}")
        angles, note = _flaser_angles(n, o["flaser_angles"])
        meta["laser_angles"] = note
        if "robot_frontlaser_offset" in p["params"]:
            off_text = p["params"]["robot_frontlaser_offset"]
            off = float(off_text) if is_number(off_text) else math.nan
            if not math.isfinite(off):
                raise FormatError(f"{path.name}: PARAM robot_frontlaser_offset = {off_text!r} must be a finite "
                                  f"number of metres")
            meta["laser_offset_from"] = f"PARAM robot_frontlaser_offset = {off} m"
        elif o["laser_offset_m"] is not None:
            off = _number_option(o, "laser_offset_m")
            meta["laser_offset_from"] = f"option laser_offset_m = {off} m"
        else:
            off = 0.0
            meta["laser_offset_from"] = "none given: laser assumed at base_link (option laser_offset_m)"
        laser_pose = np.array([off, 0.0, 0.0])
        t = np.array([r[0] for r in rows])
        scans = np.vstack([r[1] for r in rows])
    else:
        rows = p["robotlaser"]
        n = len(rows[0][2])
        h0 = rows[0][1]
        for r in rows:
            if len(r[2]) != n or r[1][1] != h0[1] or r[1][3] != h0[3]:
                raise FormatError(f"{r[-1]}: ROBOTLASER1 beam count or angles differ from the first line's")
        angles = h0[1] + np.arange(n) * h0[3]
        meta["laser_angles"] = f"ROBOTLASER1 start_angle {h0[1]} + i * angular_res {h0[3]}"
        lmax = min(lmax, float(h0[4])) if h0[4] > 0 else lmax
        offs = np.array([between(r[4], r[3]) for r in rows])
        laser_pose = np.median(offs, axis=0)
        if np.ptp(offs[:, :2], axis=0).max() > 0.01:
            meta["laser_offset_note"] = "laser offset varies by more than 1 cm between lines; median used"
        meta["laser_offset_from"] = "ROBOTLASER1 laser pose relative to robot pose (median)"
        t = np.array([r[0] for r in rows])
        scans = np.vstack([r[2] for r in rows])
    check_times(path, kind, t, [r[-1] for r in rows], strict=False)
    if n == 0:
        raise FormatError(f"{rows[0][-1]}: {kind} has 0 beams: a laser log needs beams to map")
    rt, rs, rm, rej, notes = laser_to_readings(t, scans, angles, laser_pose, ring, lmin, lmax)
    for k, v in rej.items():
        rejected[k] += v
    meta.update(notes)
    meta.update({"laser": kind, "laser_scans": len(t), "laser_beams": n, "laser_range_min_m": lmin,
                 "laser_range_max_m": lmax})
    return rt, rs, rm, ring


def write(rec: Recording, path: Path | str) -> None:
    """Write a Recording as a CARMEN log: ODOM lines and SONAR lines (with the ring's geometry).

    Readings must come in scans: all sensors of the ring at one stamp (what a SONAR line holds).
    No echo is written as the sensor's max range (CARMEN's convention). Temp file + rename.
    """
    path = Path(path)
    n = len(rec.ring)
    halves = rec.ring.beam_half_angles()
    if np.ptp(halves) > 1e-12:
        raise FormatError(f"{path.name}: CARMEN SONAR lines carry one cone angle; ring {rec.ring.name!r} has "
                          f"several")
    ut, idx = np.unique(rec.range_t, return_inverse=True)
    counts = np.bincount(idx, minlength=len(ut))
    if len(ut) and (counts != n).any():
        k = int(np.flatnonzero(counts != n)[0])
        raise FormatError(f"{path.name}: readings at t={ut[k]:.6f} cover {counts[k]} of {n} sensors; a SONAR "
                          f"line needs every sensor")
    grid = np.full((len(ut), n), np.nan)
    grid[idx, rec.range_sensor] = rec.range_m
    grid = np.where(np.isnan(grid), rec.ring.max_ranges()[None, :], grid)
    geom = " ".join(f"{s.x_m:.6f} {s.y_m:.6f} {s.yaw_rad:.6f}" for s in rec.ring.sensors)
    events = [(t, 0, k) for k, t in enumerate(rec.odom_t)] + [(t, 1, k) for k, t in enumerate(ut)]
    events.sort()
    lines = ["# written by sonarslam", "# message formats: ODOM SONAR"]
    for t, kind, k in events:
        if kind == 0:
            x, y, th = rec.odom_pose[k]
            lines.append(f"ODOM {x:.6f} {y:.6f} {th:.6f} 0 0 0 {t:.6f} sonarslam {t:.6f}")
        else:
            rs = " ".join(f"{v:.4f}" for v in grid[k])
            lines.append(f"SONAR {2 * halves[0]:.6f} {n} {rs} {geom} {t:.6f} sonarslam {t:.6f}")
    from ..outputs import atomic_write_text
    atomic_write_text(path, "\n".join(lines) + "\n")
