"""Captures of the sonar board's serial stream (spec/sonar_packet.md) paired with an odometry CSV.

A capture is the raw bytes as received on the serial line (for example ``cat /dev/ttyUSB0 > run.sonarcap``),
with no host timestamps. The packets are decoded by ``pipeline.board_packet`` (both forms; a corrupt or
truncated packet is counted by its reason and skipped, never read as ranges).

Time of packet k: ``start_time_s + k * packet_period_s``. For the extended form k comes from its sequence
number (a lost packet leaves its slot empty; a wrap at 0x10000 is unrolled); for the thesis form k is the
packet's index in the stream, so a lost packet shifts the later ones (use the extended form when it matters).
The spec does not say when within a cycle each module was read, so the values of a packet share its time.

Odometry CSV: a header line ``t_s,x_m,y_m,yaw_rad`` then one pose per line (SI, REP-103).

Options (``--reader-option key=value``):
- ``odometry``: the odometry CSV; default: the capture's name with ``.odom.csv`` in place of its suffix.
- ``packet_period_s``: default 0.248, the board's commanded-loop cycle (five EZ0 modules of 49.6 ms, as the
  board simulator measures it).
- ``start_time_s``: time of packet 0; default: the first odometry stamp.
- the ring: ``--ring`` (default ``thesis-ez0-5``, the board's five EZ0 modules).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import numpy as np

from .. import board_packet
from ..recording import Ring
from ..rings import ring_from_name
from . import FormatError, is_number, make_recording, order_odometry

OPTIONS = {"odometry": None, "packet_period_s": 0.248, "start_time_s": None}
SUFFIXES = (".sonarcap",)
ODOM_HEADER = ["t_s", "x_m", "y_m", "yaw_rad"]


def read_odometry_csv(path: Path, rejected: Optional[dict[str, int]] = None) -> np.ndarray:
    """(N, 4) rows t, x, y, yaw of an odometry CSV, in order (``order_odometry``, counted in ``rejected``);
    errors name the line and the rule."""
    if not path.exists():
        raise FormatError(f"{path}: odometry CSV does not exist (give --reader-option odometry=PATH)")
    from . import decoding
    with decoding(path):
        lines = path.read_text().splitlines()
    if not lines or [c.strip() for c in lines[0].split(",")] != ODOM_HEADER:
        raise FormatError(f"line 1 of {path.name}: the header must be {','.join(ODOM_HEADER)}")
    rows, where = [], []
    for n, line in enumerate(lines[1:], 2):
        if not line.strip():
            continue
        f = [c.strip() for c in line.split(",")]
        if len(f) != 4:
            raise FormatError(f"line {n} of {path.name}: an odometry row needs 4 numbers, got {len(f)}")
        bad = next((x for x in f if not is_number(x)), None)
        if bad is not None:
            raise FormatError(f"line {n} of {path.name}: {bad!r} is not a number")
        rows.append([float(x) for x in f])
        where.append(f"line {n} of {path.name}")
    if len(rows) < 2:
        raise FormatError(f"{path.name}: needs at least two odometry rows")
    a = np.array(rows)
    if not np.all(np.isfinite(a)):
        k = int(np.flatnonzero(~np.isfinite(a).all(axis=1))[0])
        raise FormatError(f"{path.name}: odometry row {k + 1} is not finite")
    t, pose, _ = order_odometry(path, a[:, 0], a[:, 1:4], rejected if rejected is not None else {}, where)
    return np.c_[t, pose]


def packet_slots(packets: list, form_counts: dict[str, int]) -> np.ndarray:
    """Slot k of each packet: the unrolled sequence number (extended) or the stream index (thesis)."""
    if form_counts.get("thesis") and form_counts.get("extended"):
        raise FormatError("the capture mixes thesis and extended packets: their times cannot be aligned")
    if not form_counts.get("extended"):
        return np.arange(len(packets))
    seq = np.array([p.sequence for p in packets], dtype=np.int64)
    step = np.diff(seq) % 0x10000                  # forward distance between consecutive packets
    return np.concatenate([[0], np.cumsum(step)]) + seq[0]


def read(path: Path | str, ring: Optional[Ring] = None, **options: Any):
    path = Path(path)
    unknown = set(options) - set(OPTIONS)
    if unknown:
        raise FormatError(f"unknown board-capture reader option(s) {sorted(unknown)}; known: {sorted(OPTIONS)}")
    o = {**OPTIONS, **options}
    period = float(o["packet_period_s"])
    if not (np.isfinite(period) and period > 0):
        raise FormatError(f"board-capture option packet_period_s must be positive, got {o['packet_period_s']}")
    ring = ring or ring_from_name("thesis-ez0-5")
    odom_path = Path(o["odometry"]) if o["odometry"] else path.with_suffix(".odom.csv")
    odom_rejected: dict[str, int] = {}
    odom = read_odometry_csv(odom_path, odom_rejected)
    try:
        res = board_packet.read_capture(path, value_count=len(ring))
    except board_packet.BoardPacketError as e:
        raise FormatError(str(e)) from None
    if not res.packets:
        raise FormatError(f"{path.name}: no valid packet in {path.stat().st_size} bytes "
                          f"(rejected: {dict(res.errors) or 'none'})")
    forms: dict[str, int] = {}
    for p in res.packets:
        forms[p.form] = forms.get(p.form, 0) + 1
    slots = packet_slots(res.packets, forms)
    if np.any(np.diff(slots) == 0):
        raise FormatError(f"{path.name}: a packet repeats the previous sequence number "
                          f"(packet {int(np.flatnonzero(np.diff(slots) == 0)[0]) + 1})")
    t0 = float(o["start_time_s"]) if o["start_time_s"] is not None else float(odom[0, 0])
    t_pkt = t0 + (slots - slots[0]) * period
    ranges = res.ranges_m()                                    # (P, S), NaN = the board had no reading
    n_s = len(ring)
    range_t = np.repeat(t_pkt, n_s)
    range_sensor = np.tile(np.arange(n_s), len(t_pkt))
    rejected = {f"packet_{k}": v for k, v in res.errors.items() if v}
    rejected.update(odom_rejected)
    if res.lost:
        rejected["packet_lost_by_sequence"] = int(res.lost)
    meta = {"format": "board-capture", "odometry_file": str(odom_path), "packet_forms": forms,
            "packet_period_s": period, "start_time_s": t0, "noise_bytes": int(res.noise_bytes),
            "units_converted_from": {"ranges": "mm (4 hex digits, FFFF = no reading)"},
            "time_note": "packet times from the board's cycle (no host timestamps in a capture)"}
    return make_recording(path, odom[:, 0], odom[:, 1:4], range_t, range_sensor, ranges.ravel(), ring, meta,
                          rejected)
