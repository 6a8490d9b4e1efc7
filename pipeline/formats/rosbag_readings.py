"""The readings of a ROS log, from the range messages its reader collected (``pipeline.formats.rosbag``):
``sensor_msgs/Range`` topics (one sensor each; the ring from TF when none is given), a
``sensor_msgs/LaserScan`` topic through a virtual ring, or the sparse-gslam Crazyflie ranger topic.

Each returns the ring used and the readings (stamps (M,), sensor indices (M,), ranges (M,) [m], NaN = no
echo), counts what it refuses in ``rejected`` and notes in ``meta`` where the geometry came from.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import numpy as np

from ..recording import Ring, Sensor
from sonarslam.factors.se2 import wrap_angle
from ..rings import ring_from_name
from ..virtual_ring import laser_to_readings
from . import FormatError, check_times

DEFAULT_LASER_RING = "pioneer-front8"

Readings = tuple[np.ndarray, np.ndarray, np.ndarray]


@dataclass
class ScanMessages:
    """A LaserScan topic as read: stamps, ranges and (angle_min, angle_increment) per message, and the
    first message's (frame, range_min, range_max, beam count)."""
    t: list = field(default_factory=list)
    r: list = field(default_factory=list)
    a: list = field(default_factory=list)
    meta: Optional[tuple] = None


def range_readings(path: Path, rtopics: list[str], ranges: dict[str, list], range_info: dict[str, tuple],
                   static, base: str, ring: Optional[Ring], meta: dict[str, Any]) -> tuple[Ring, Readings]:
    """Readings of the Range topics (sensor i = ``rtopics[i]``); ``ranges[topic]``: [(t, r, k)];
    ``range_info[topic]``: the first message's frame and beam fields; ``static``: the static TF tree."""
    if ring is None:
        ring = _ring_from_tf(path, rtopics, range_info, static, base)
        meta["ring_from"] = "TF + Range message fields"
    elif len(ring) < len(rtopics):
        raise FormatError(f"{path.name}: {len(rtopics)} range topics but ring {ring.name!r} has only "
                          f"{len(ring)} sensors")
    tt, ss, rr = [], [], []
    for i, topic in enumerate(rtopics):
        a = ranges.get(topic, [])
        if not a:
            continue
        arr = np.array([(t, r) for t, r, _ in a])
        check_times(path, "range", arr[:, 0], [f"{path.name}: topic {topic} message {k}" for _, _, k in a], strict=False)
        tt.append(arr[:, 0]); rr.append(arr[:, 1]); ss.append(np.full(len(arr), i))
    meta["range_topics"] = {i: t for i, t in enumerate(rtopics)}
    rt = np.concatenate(tt) if tt else np.zeros(0)
    rs = np.concatenate(ss) if ss else np.zeros(0, int)
    rm = np.concatenate(rr) if rr else np.zeros(0)
    return ring, (rt, rs, rm)


def scan_readings(path: Path, scan_topic: str, scan: ScanMessages, static, base: str, ring: Optional[Ring],
                  rejected: dict[str, int], meta: dict[str, Any]) -> tuple[Ring, Readings]:
    """Readings of a LaserScan topic through a virtual sonar ring (``pipeline.virtual_ring``)."""
    if not scan.t:
        raise FormatError(f"{path.name}: no messages on {scan_topic}")
    if ring is None:
        ring = ring_from_name(DEFAULT_LASER_RING)
        meta["ring_note"] = (f"laser log mapped through the default virtual ring {DEFAULT_LASER_RING!r}; "
                             f"give --ring to choose another")
    st = np.array(scan.t)
    check_times(path, "scan", st, [f"{path.name}: topic {scan_topic} message {k}" for k in range(len(st))])
    scans, angles, fovs = _scan_arrays(scan.r, scan.a)
    if scans.shape[1] == 0:
        raise FormatError(f"{path.name}: every message on {scan_topic} has 0 beams: nothing to map")
    frame, range_min, range_max, n_first = scan.meta
    lp = static.pose_in(frame, base)
    if lp is None:
        lp = np.zeros(3)
        meta["laser_pose_note"] = (f"no transform {base} -> {frame}: laser assumed at {base}")
    rt, rs, rm, rej, notes = laser_to_readings(st, scans, angles, lp, ring,
                                               laser_range_min_m=range_min, laser_range_max_m=range_max)
    for kk, v in rej.items():
        rejected[kk] += v
    n_beams = [len(r) for r in scan.r]
    if fovs is not None:
        # Scans of different fields of view: a cone that one scan does not cover has no reading at
        # that scan (not a no-echo one); it is refused and counted as for a cone no scan covers.
        keep = _covered_by_own_scan(st, rt, rs, fovs, lp, ring)
        if (~keep).any():
            rejected["outside_laser_fov"] += int((~keep).sum())
        rt, rs, rm = rt[keep], rs[keep], rm[keep]
        meta["laser_scan_note"] = (f"scans vary from message to message: {min(n_beams)}..{max(n_beams)} beams, "
                                   f"{len(set(map(tuple, fovs)))} distinct fields of view; each scan's own "
                                   f"angle_min and angle_increment are used")
    meta.update(notes)
    beams_meta = n_first if fovs is None else [min(n_beams), max(n_beams)]
    meta.update({"scan_topic": scan_topic, "laser_scans": len(st), "laser_beams": beams_meta,
                 "laser_range_min_m": range_min, "laser_range_max_m": range_max,
                 "laser_angles": "from the LaserScan messages (angle_min + i * angle_increment)"})
    return ring, (rt, rs, rm)


def crazyflie_readings(path: Path, ranger_topic: str, cf_ranger: dict[int, tuple], cf_state: dict[int, tuple],
                       ring: Optional[Ring], rejected: dict[str, int], meta: dict[str, Any]) -> tuple[Ring, Readings]:
    """Readings of the Crazyflie ranger messages (by header.seq) that have a state message of the same seq."""
    if ring is None:
        ring = ring_from_name("crazyflie4")
    seqs = sorted(cf_ranger)
    unpaired = [s for s in seqs if s not in cf_state]
    if unpaired:
        rejected["ranger_without_state_seq"] += 4 * len(unpaired)
    seqs = [s for s in seqs if s in cf_state]
    t = np.array([cf_ranger[s][0] for s in seqs])
    check_times(path, "ranger", t, [f"{path.name}: topic {ranger_topic} message {cf_ranger[s][3]}"
                                    for s in seqs], strict=False)
    r = np.vstack([cf_ranger[s][1] for s in seqs]) if seqs else np.zeros((0, 4))
    bad = ~np.isfinite(r) | (r < 0)
    if bad.any():
        rejected["range_invalid_value"] += int(bad.sum())
    rt = np.repeat(t, 4)[~bad.reshape(-1)]
    rs = np.tile(np.arange(4), len(t))[~bad.reshape(-1)]
    rm = r.reshape(-1)[~bad.reshape(-1)]
    meta["ranges_from"] = f"{ranger_topic} raw[0..3] = right, front, left, back [m]"
    return ring, (rt, rs, rm)


def _scan_arrays(scan_r: list, scan_a: list) -> tuple[np.ndarray, np.ndarray, Optional[np.ndarray]]:
    """(ranges (N, B), beam angles (B,) or (N, B), per-scan fields of view (N, 2) or None) of a scan topic.

    Each LaserScan carries its own beam count, angle_min and angle_increment; scans with fewer beams are
    padded with NaN ranges at NaN angles, which ``virtual_ring`` never reads as a return or a failed beam.
    ``fovs`` is None when every scan has the same beams and angles.
    """
    n_beams = np.array([len(r) for r in scan_r])
    sa = np.array(scan_a, dtype=float).reshape(-1, 2)
    if np.all(n_beams == n_beams[0]) and np.all(sa == sa[0]):
        return np.vstack(scan_r).reshape(len(scan_r), -1), sa[0, 0] + np.arange(n_beams[0]) * sa[0, 1], None
    b = int(n_beams.max())
    ranges = np.full((len(scan_r), b), np.nan)
    angles = np.full((len(scan_r), b), np.nan)
    for k, r in enumerate(scan_r):
        ranges[k, :len(r)] = r
        angles[k, :len(r)] = sa[k, 0] + np.arange(len(r)) * sa[k, 1]
    last = sa[:, 0] + np.maximum(n_beams - 1, 0) * sa[:, 1]
    fovs = np.c_[np.minimum(sa[:, 0], last), np.maximum(sa[:, 0], last)]
    return ranges, angles, fovs


def _covered_by_own_scan(scan_t: np.ndarray, rt: np.ndarray, rs: np.ndarray, fovs: np.ndarray,
                         laser_pose: np.ndarray, ring: Ring) -> np.ndarray:
    """Mask of readings whose sensor's cone is (partly) inside the field of view of its own scan."""
    from ..virtual_ring import cone_coverage
    k = np.searchsorted(scan_t, rt)
    keep = np.ones(len(rt), dtype=bool)
    for fov in np.unique(fovs, axis=0):
        cov = cone_coverage(ring, laser_pose, float(fov[0]), float(fov[1]))
        mine = np.all(fovs[k] == fov, axis=1)
        keep[mine] = cov[rs[mine]] > 0.0
    return keep


def _ring_from_tf(path: Path, rtopics, range_info, static, base: str) -> Ring:
    sensors = []
    for i, topic in enumerate(rtopics):
        if topic not in range_info:
            raise FormatError(f"{path.name}: topic {topic} has no messages, so sensor {i}'s beam is unknown; "
                              f"give --ring NAME|FILE")
        frame, fov, rmin, rmax, rad = range_info[topic]
        pose = static.pose_in(frame, base)
        if pose is None:
            raise FormatError(f"{path.name}: no static transform {base} -> {frame} (frame of {topic}), so "
                              f"sensor {i}'s pose is unknown; give --ring NAME|FILE")
        try:
            sensors.append(Sensor(float(pose[0]), float(pose[1]), float(wrap_angle(pose[2])), fov / 2.0,
                                  max(rmin, 0.0), rmax, rad))
        except Exception as e:  # noqa: BLE001 - Sensor raises RecordingError naming the field
            raise FormatError(f"{path.name}: topic {topic}: {e}") from None
    return Ring("from-tf", tuple(sensors))
