"""What a log holds, and what ``sonarslam map`` would take from it (``sonarslam inspect FILE``).

``inspect_log(path, fmt=None, ring=None, options=None) -> dict`` has
- ``format`` (the reader chosen) and ``path``;
- ``contents``: for ROS logs the topics (type, count, rate), for text logs the record types and counts;
- ``recording``: what the reader makes of it (odometry count, duration, readings per sensor, reading rate,
  no-echo share, ring, rejected counts, units converted, the reader's notes), or ``error`` with the
  reader's message when the log does not load as it is;
- ``refused``: None, or the one-line reason ``sonarslam map`` would refuse the file (the reader's error,
  a damaged container, or a map beyond ``grid.max_cells`` of the config given); the CLI then exits 2
  after printing what it could read;
``format_inspection(d) -> str`` renders it for a terminal.

``log_features(rec, config=None) -> dict``: what kind of place a log was recorded in, measured without
SLAM (the readings placed at the raw odometry): the echo fraction (readings with an echo / all), the
mean echo range over the sensor's range, the free fraction of the odometry map's known cells (log-odds
< 0 among != 0), and the odometry path per known map area [m / m^2], as log10. ``evaluation.profiles``
suggests an environment profile from them.
"""
from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any, Optional

import numpy as np

from sonarslam.errors import user_path
from sonarslam.factors.odometry import path_length

from .readers import detect_format, load_recording
from .recording import RecordingError, Ring


def _contents(path: Path, fmt: str) -> dict[str, Any]:
    if fmt in ("rosbag", "mcap"):
        from .formats.rosbag import BagSource, RosOptions, choose_topics
        try:
            with BagSource(path) as src:
                dur = src.duration_s
                topics = [{"topic": t.name, "type": t.msgtype, "count": t.count,
                           "rate_hz": round(t.count / dur, 3) if dur > 0 else None} for t in src.topics()]
                out: dict[str, Any] = {"kind": "ros topics", "topics": topics, "start_s": src.start_s,
                                       "duration_s": dur}
                try:
                    plan = choose_topics(src, RosOptions())
                    out["default_topics"] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in plan.items()}
                except RecordingError as e:
                    out["default_topics_error"] = str(e)
                return out
        except RecordingError as e:
            return {"kind": "ros topics", "error": str(e)}
    if fmt in ("carmen", "player") or fmt.startswith(("udacity", "crazyflie", "hobby")) or fmt == "columns":
        from .formats import read_text_lines
        counts: Counter = Counter()
        try:
            lines = read_text_lines(path)
        except RecordingError as e:
            return {"kind": "text records", "error": str(e)}
        for line in lines:
            w = line.split()
            if not w or w[0].startswith("#"):
                continue
            if fmt == "carmen":
                counts[w[0]] += 1
            elif fmt == "player" and len(w) >= 7:
                kind = f"{int(w[5])}:{int(w[6])}" if w[5].isdigit() and w[6].isdigit() else "?"
                counts[f"{w[3]}:{w[4]} {kind}"] += 1
            else:
                counts["rows"] += 1
        return {"kind": "text records", "records": dict(counts)}
    if fmt == "matlab":
        from .formats.matlab import mat5_variables
        try:
            data = path.read_bytes()
            if len(data) >= 128 and data[126:128] in (b"IM", b"MI"):
                # Our own walk of the tags (scipy must not see a damaged one: SIGSEGV).
                return {"kind": "matlab variables",
                        "variables": {k: v["dims"] for k, v in mat5_variables(path, data).items()}}
            import scipy.io
            return {"kind": "matlab variables",
                    "variables": {k: list(shape) for k, shape, _ in scipy.io.whosmat(path)}}
        except Exception as e:  # noqa: BLE001
            return {"kind": "matlab variables", "error": str(e)}
    return {"kind": "unknown"}


def inspect_log(path: str | Path, fmt: Optional[str] = None, ring: Optional[Ring] = None,
                options: Optional[dict] = None, config: Any = None, features: bool = False) -> dict[str, Any]:
    """Describe a log (see the module docstring). Never raises for a log that fails to load: the reader's
    error is returned in ``recording.error`` and ``refused``; an unknown format or a missing file still
    raises. ``config`` (default: the defaults) sets the map-size limit checked. ``features``: also
    ``log_features`` of a log ``map`` would take, in ``features`` (or ``features_error``)."""
    from .formats import decoding
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"{path}: file does not exist")
    with user_path(path, "log"):
        fmt = fmt or detect_format(path)
    try:
        with user_path(path, "log"), decoding(path):
            contents = _contents(path, fmt)
    except RecordingError as e:
        contents = {"kind": "unknown", "error": str(e)}
    d: dict[str, Any] = {"path": str(path), "format": fmt, "contents": contents, "refused": None}
    try:
        rec = load_recording(path, ring=ring, fmt=fmt, options=options)
    except RecordingError as e:
        d["recording"] = {"error": str(e)}
        d["refused"] = str(e)
        return d
    from .config import Config
    from .run import check_map_extent
    try:
        check_map_extent(rec, config if config is not None else Config())
    except RecordingError as e:
        d["refused"] = str(e)
    per = np.bincount(rec.range_sensor, minlength=len(rec.ring)) if rec.n_readings else np.zeros(len(rec.ring))
    dur = rec.duration_s
    no_echo = float(np.isnan(rec.range_m).mean()) if rec.n_readings else 0.0
    echo = rec.range_m[np.isfinite(rec.range_m)]
    d["recording"] = {
        "odometry_poses": int(len(rec.odom_t)),
        "odometry_rate_hz": round((len(rec.odom_t) - 1) / (rec.odom_t[-1] - rec.odom_t[0]), 3)
        if len(rec.odom_t) > 1 and rec.odom_t[-1] > rec.odom_t[0] else None,
        "start_s": float(min(rec.odom_t[0], rec.range_t[0] if rec.n_readings else rec.odom_t[0])),
        "duration_s": round(dur, 3),
        "odometry_path_m": round(float(path_length(rec.odom_pose)[-1]), 3),
        "readings": int(rec.n_readings),
        "readings_per_sensor": [int(x) for x in per],
        "reading_rate_hz": round(rec.n_readings / dur, 3) if dur > 0 else None,
        "no_echo_fraction": round(no_echo, 4),
        "range_m": ([round(float(np.min(echo)), 3), round(float(np.median(echo)), 3), round(float(np.max(echo)), 3)]
                    if len(echo) else None),
        "ring": {"name": rec.ring.name, "sensors": len(rec.ring),
                 "yaw_deg": [round(float(np.degrees(s.yaw_rad)), 1) for s in rec.ring.sensors],
                 "max_range_m": [round(s.max_range_m, 3) for s in rec.ring.sensors]},
        "ground_truth_poses": int(len(rec.truth_t)) if rec.truth_t is not None else 0,
        "rejected": dict(rec.rejected),
        "metadata": {k: v for k, v in rec.metadata.items() if k != "world"},
    }
    if features and not d["refused"]:
        try:
            d["features"] = log_features(rec, config)
        except RecordingError as e:
            d["features_error"] = str(e)
    return d


FEATURES = ("echo_fraction", "range_fraction", "free_fraction", "log10_path_per_area")


def log_features(rec: Any, config: Any = None) -> dict[str, float]:
    """The environment features of a Recording (module docstring) under ``config`` (default: the
    defaults; its sonar model decides which readings are used and how the odometry map is drawn)."""
    from .config import Config
    from .render import ReadingProjector, render_grid
    cfg = config if config is not None else Config()
    proj = ReadingProjector(rec, cfg)
    used = proj.used
    n = int(used.sum())
    if n == 0:
        raise RecordingError(f"{rec.metadata.get('source', 'the recording')}: no usable reading, so no "
                             f"environment features")
    echo = used & np.isfinite(rec.range_m)
    frac = rec.range_m[echo] / np.maximum(proj.R[echo], 1e-9)
    grid, _ = render_grid(rec, rec.reading_poses(), cfg)
    l = grid.logodds
    known = int((l != 0).sum())
    area = known * grid.cell_size_m ** 2
    path = float(path_length(rec.odom_pose)[-1])
    return {"echo_fraction": float(np.isfinite(rec.range_m).mean()),
            "range_fraction": float(np.mean(np.minimum(frac, 1.0))) if len(frac) else 1.0,
            "free_fraction": float((l < 0).sum() / known) if known else 0.0,
            "log10_path_per_area": float(np.log10(max(path, 1e-3) / max(area, 1e-6)))}


def format_inspection(d: dict[str, Any]) -> str:
    """A terminal rendering of ``inspect_log``'s dict."""
    out = [f"{d['path']}  (format: {d['format']})"]
    c = d.get("contents", {})
    if "error" in c:
        out.append(f"  contents: error: {c['error']}")
    elif c.get("kind") == "ros topics":
        out.append(f"  {len(c['topics'])} topics, {c['duration_s']:.1f} s")
        for t in c["topics"]:
            rate = f"{t['rate_hz']:.2f} Hz" if t["rate_hz"] is not None else "-"
            out.append(f"    {t['topic']:40s} {t['type']:36s} {t['count']:8d}  {rate}")
        if "default_topics" in c:
            out.append(f"  map would use: {c['default_topics']}")
        elif "default_topics_error" in c:
            out.append(f"  default topics: {c['default_topics_error']}")
    elif c.get("kind") == "text records":
        out.append("  records: " + ", ".join(f"{k} {v}" for k, v in sorted(c["records"].items())))
    elif c.get("kind") == "matlab variables":
        out.append("  variables: " + ", ".join(f"{k} {v}" for k, v in c["variables"].items()))
    r = d.get("recording", {})
    if "error" in r:
        out.append(f"  does not load as it is: {r['error']}")
        return "\n".join(out)
    if d.get("refused"):
        out.append(f"  map would refuse it: {d['refused']}")
    rate = f", {r['odometry_rate_hz']} Hz" if r["odometry_rate_hz"] else ""
    out.append(f"  odometry: {r['odometry_poses']} poses{rate}, path {r['odometry_path_m']} m, "
               f"duration {r['duration_s']} s")
    out.append(f"  readings: {r['readings']} ({r['reading_rate_hz']} /s), per sensor {r['readings_per_sensor']}, "
               f"no echo {100 * r['no_echo_fraction']:.1f} %, range min/median/max {r['range_m']} m")
    ring = r["ring"]
    out.append(f"  ring: {ring['name']} ({ring['sensors']} sensors, yaw {ring['yaw_deg']} deg, "
               f"max range {ring['max_range_m']} m)")
    if r["ground_truth_poses"]:
        out.append(f"  ground truth: {r['ground_truth_poses']} poses")
    if r["rejected"]:
        out.append(f"  refused by the reader: {r['rejected']}")
    md = r["metadata"]
    units = md.get("units_converted_from")
    if units:
        out.append(f"  units converted from: {units}")
    for k, v in md.items():
        if k in ("units_converted_from", "source"):
            continue
        out.append(f"  {k}: {v}")
    prof = d.get("profile")
    if prof:
        if "error" in prof:
            out.append(f"  environment profile: none suggested ({prof['error']})")
        else:
            f = prof["features"]
            out.append(f"  environment profile (a suggestion; `map` runs the defaults): {prof['name']}  "
                       f"->  sonarslam map LOG -c {prof['path']}")
            out.append(f"    from: echo fraction {f['echo_fraction']:.3f}, mean range / sensor range "
                       f"{f['range_fraction']:.3f}, free fraction of the odometry map {f['free_fraction']:.3f}, "
                       f"path per known area 10^{f['log10_path_per_area']:.2f} m/m^2")
            out.append("    distance to each profile (standardised features): "
                       + ", ".join(f"{k} {v:.2f}" for k, v in prof["distances"].items())
                       + f"; the fitting logs lie within {prof['radius']:.2f} of theirs")
            if prof.get("far"):
                out.append("    this log is unlike every profile (farther than twice that): the suggestion says little")
    return "\n".join(out)
