"""The result of a run as one MCAP file that Foxglove and ROS 2 tools open as it is (OUT/result.mcap).

- ``write_results_mcap``: one MCAP (ROS 2 messages, CDR, like the native Recording) for Foxglove and ROS 2 tools:
  ``/map`` nav_msgs/msg/OccupancyGrid (0 free, 100 occupied, -1 unknown; frame ``map``),
  ``/map_grid`` foxglove_msgs/msg/Grid (float32 ``occupancy_probability`` per cell, row 0 = lowest y),
  ``/trajectory`` nav_msgs/msg/Path (corrected) and ``/odometry_path`` (raw odometry),
  ``/pose`` geometry_msgs/msg/PoseStamped per scan (the corrected pose at each odometry stamp),
  ``/tf`` map -> odom (the correction) and odom -> base_link (odometry), ``/tf_static`` base_link -> sonar_<i>,
  ``/sonar/<i>`` sensor_msgs/msg/Range (the raw readings, which Foxglove draws as cones at the corrected
  poses through the TF tree), ``/sonar/points_raw`` (echo points placed by odometry, frame ``odom``) and
  ``/sonar/points_corrected`` (placed by the corrected trajectory, frame ``map``) as sensor_msgs/msg/PointCloud2.
  The static map and paths are stamped at the start so they show from the first frame.
"""
from __future__ import annotations

import struct
from pathlib import Path
from typing import Any

import numpy as np

from .mcap_io import _msg_builders, _RosMcapWriter, _stamp_ns, typestore, yaw_to_quaternion
from .outputs import atomic_open
from .recording import Recording
from sonarslam.factors.se2 import compose, inverse

OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"

# foxglove_msgs (ROS 2) definitions, as published in the foxglove/schemas repository.
_FOXGLOVE_MSGS = {
    "foxglove_msgs/msg/Vector2": "float64 x\nfloat64 y\n",
    "foxglove_msgs/msg/PackedElementField": (
        "uint8 UNKNOWN=0\nuint8 UINT8=1\nuint8 INT8=2\nuint8 UINT16=3\nuint8 INT16=4\nuint8 UINT32=5\n"
        "uint8 INT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\nstring name\nuint32 offset\nuint8 type\n"),
    "foxglove_msgs/msg/Grid": (
        "builtin_interfaces/Time timestamp\nstring frame_id\ngeometry_msgs/Pose pose\nuint32 column_count\n"
        "foxglove_msgs/Vector2 cell_size\nuint32 row_stride\nuint32 cell_stride\n"
        "foxglove_msgs/PackedElementField[] fields\nuint8[] data\n"),
}


def _register_foxglove() -> None:
    from rosbags.typesys import get_types_from_msg
    ts = typestore()
    if "foxglove_msgs/msg/Grid" in ts.types:
        return
    types: dict = {}
    for name, text in _FOXGLOVE_MSGS.items():
        types.update(get_types_from_msg(text, name))
    ts.register(types)


def _pose_msg(T, x: float, y: float, yaw: float):
    qx, qy, qz, qw = yaw_to_quaternion(yaw)
    return T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
                                       orientation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))


def _cloud(T, header, xy: np.ndarray):
    fields = [T["sensor_msgs/msg/PointField"](name=n, offset=4 * k, datatype=7, count=1)
              for k, n in enumerate("xyz")]
    pts = np.zeros((len(xy), 3), dtype="<f4")
    pts[:, :2] = xy
    return T["sensor_msgs/msg/PointCloud2"](header=header, height=1, width=len(xy), fields=fields,
                                            is_bigendian=False, point_step=12, row_step=12 * len(xy),
                                            data=np.frombuffer(pts.tobytes(), dtype=np.uint8), is_dense=True)


class _RangeBytes:
    """CDR bytes of one sensor's sensor_msgs/msg/Range messages: one message serialised by rosbags, then
    only its fixed-width fields that change (the stamp, the range) patched in at their offsets. Byte for
    byte what ``serialize_cdr`` gives (checked on two probes at construction; if the layout is not the
    expected one, ``encode`` serialises every message instead), without building a message per reading."""

    def __init__(self, ts, range_msg, frame: str, sensor) -> None:
        self.ts, self.range_msg, self.frame, self.sensor = ts, range_msg, frame, sensor
        a = bytes(ts.serialize_cdr(range_msg(1_000_000_002, frame, sensor, 1.0), "sensor_msgs/msg/Range"))
        b = bytes(ts.serialize_cdr(range_msg(3_000_000_004, frame, sensor, 2.0), "sensor_msgs/msg/Range"))
        # little-endian CDR: 4-byte encapsulation header, stamp (int32 sec, uint32 nanosec), ..., range last
        self.ok = (a[:2] == b"\x00\x01" and a[4:12] == struct.pack("<iI", 1, 2) and b[4:12] == struct.pack("<iI", 3, 4)
                   and a[-4:] == struct.pack("<f", 1.0) and b[-4:] == struct.pack("<f", 2.0)
                   and a[12:-4] == b[12:-4])
        self.template = a
        self.range_at = len(a) - 4

    def encode(self, t_ns: int, r: float) -> bytes:
        if not self.ok:
            return bytes(self.ts.serialize_cdr(self.range_msg(t_ns, self.frame, self.sensor, r),
                                               "sensor_msgs/msg/Range"))
        buf = bytearray(self.template)
        struct.pack_into("<iI", buf, 4, t_ns // 1_000_000_000, t_ns % 1_000_000_000)
        struct.pack_into("<f", buf, self.range_at, r)
        return bytes(buf)


def _write_bytes(w, topic: str, data: bytes, t_ns: int) -> None:
    """``_RosMcapWriter.write`` of an already serialised message (same record, same sequence numbers)."""
    cid = w.channels[topic]
    w.w.add_message(cid, log_time=t_ns, data=data, publish_time=t_ns, sequence=w.sequence[cid])
    w.sequence[cid] += 1


def write_results_mcap(path: str | Path, rec: Recording, t: np.ndarray, poses: np.ndarray, grid: Any,
                       occupied_prob: float, free_prob: float, pose_rate_hz: float = 20.0) -> None:
    """Write the map, trajectories and readings of a result (see the module docstring). Atomic."""
    _register_foxglove()
    path = Path(path)
    t0_ns = _stamp_ns(float(t[0]))
    with atomic_open(path, "wb") as f:
        w = _RosMcapWriter(f)
        for topic, typ, latched in [("/map", OCCUPANCY_GRID, True),
                                    ("/map_grid", "foxglove_msgs/msg/Grid", True),
                                    ("/trajectory", "nav_msgs/msg/Path", True),
                                    ("/odometry_path", "nav_msgs/msg/Path", True),
                                    ("/tf_static", "tf2_msgs/msg/TFMessage", True),
                                    ("/tf", "tf2_msgs/msg/TFMessage", False),
                                    ("/pose", "geometry_msgs/msg/PoseStamped", False),
                                    ("/sonar/points_raw", "sensor_msgs/msg/PointCloud2", False),
                                    ("/sonar/points_corrected", "sensor_msgs/msg/PointCloud2", False)]:
            w.channel(topic, typ, latched=latched)
        for i in range(len(rec.ring)):
            w.channel(f"/sonar/{i}", "sensor_msgs/msg/Range")
        _write_latched(w, rec, t, poses, grid, occupied_prob, free_prob, t0_ns)
        _write_timeline(w, rec, t, poses, pose_rate_hz)
        w.finish()


def occupancy_grid_msg(trinary: np.ndarray, origin_xy, cell_size_m: float, t_ns: int):
    """nav_msgs/msg/OccupancyGrid (a rosbags typestore message) of an int8 (ny, nx) map of 100 occupied /
    0 free / -1 unknown, row 0 = lowest y, cell (0, 0)'s corner at ``origin_xy`` [m]; frame ``map``,
    stamped (and loaded) at ``t_ns``. Serialise with ``typestore().serialize_cdr(msg, OCCUPANCY_GRID)``."""
    T = typestore().types
    header = _msg_builders()[0]
    ny, nx = trinary.shape
    info = T["nav_msgs/msg/MapMetaData"](map_load_time=header(t_ns, "").stamp, resolution=float(cell_size_m),
                                         width=nx, height=ny,
                                         origin=_pose_msg(T, float(origin_xy[0]), float(origin_xy[1]), 0.0))
    return T[OCCUPANCY_GRID](header=header(t_ns, "map"), info=info, data=trinary.astype(np.int8).ravel())


def _write_latched(w: "_RosMcapWriter", rec: Recording, t: np.ndarray, poses: np.ndarray, grid: Any,
                   occupied_prob: float, free_prob: float, t0_ns: int) -> None:
    """The messages written once, at the first pose stamp: map, grid, paths, sensor transforms."""
    T = typestore().types
    header, _, transform, _ = _msg_builders()
    occ = grid.thresholded(occupied_prob, free_prob)
    ny, nx = occ.shape
    ox, oy = (float(v) for v in grid.origin_xy)
    c = float(grid.cell_size_m)
    w.write("/map", occupancy_grid_msg(occ, grid.origin_xy, c, t0_ns), t0_ns)
    prob = grid.probability().astype("<f4")
    field = T["foxglove_msgs/msg/PackedElementField"](name="occupancy_probability", offset=0, type=7)
    w.write("/map_grid", T["foxglove_msgs/msg/Grid"](
        timestamp=header(t0_ns, "").stamp, frame_id="map", pose=_pose_msg(T, ox, oy, 0.0),
        column_count=nx, cell_size=T["foxglove_msgs/msg/Vector2"](x=c, y=c), row_stride=4 * nx,
        cell_stride=4, fields=[field], data=np.frombuffer(prob.tobytes(), dtype=np.uint8)), t0_ns)
    for topic, frame, traj in (("/trajectory", "map", poses), ("/odometry_path", "odom", rec.odom_pose)):
        stamped = [T["geometry_msgs/msg/PoseStamped"](header=header(_stamp_ns(ti), frame),
                                                      pose=_pose_msg(T, *p)) for ti, p in zip(t, traj)]
        w.write(topic, T["nav_msgs/msg/Path"](header=header(t0_ns, frame), poses=stamped), t0_ns)
    w.write("/tf_static", T["tf2_msgs/msg/TFMessage"](transforms=[
        transform(t0_ns, "base_link", f"sonar_{i}", s.x_m, s.y_m, s.yaw_rad)
        for i, s in enumerate(rec.ring.sensors)]), t0_ns)


def _write_timeline(w: "_RosMcapWriter", rec: Recording, t: np.ndarray, poses: np.ndarray,
                    pose_rate_hz: float) -> None:
    """The messages over time, in time order: TF and pose (decimated to ``pose_rate_hz``), the echo
    points since the previous pose (raw and corrected), each reading."""
    T = typestore().types
    header, _, transform, range_msg = _msg_builders()
    odom_at_t = np.array([np.interp(t, rec.odom_t, rec.odom_pose[:, 0]),
                          np.interp(t, rec.odom_t, rec.odom_pose[:, 1]),
                          np.interp(t, rec.odom_t, np.unwrap(rec.odom_pose[:, 2]))]).T
    correction = compose(poses, inverse(odom_at_t))        # map -> odom at each stamp
    keep = _decimate(t, pose_rate_hz)
    events: list[tuple[int, int, int]] = [(_stamp_ns(t[k]), 0, k) for k in keep]
    events += [(_stamp_ns(tt), 1, k) for k, tt in enumerate(rec.range_t)]
    events.sort()
    from sonarslam.factors.se2 import interpolate_poses
    rp_raw = rec.reading_poses()
    rp_cor = interpolate_poses(rec.range_t, t, poses)
    sp = rec.ring.poses()[rec.range_sensor]
    ok = np.isfinite(rec.range_m)
    end_local = np.c_[sp[:, 0] + np.cos(sp[:, 2]) * np.nan_to_num(rec.range_m),
                      sp[:, 1] + np.sin(sp[:, 2]) * np.nan_to_num(rec.range_m), np.zeros(len(sp))]
    end_raw, end_cor = compose(rp_raw, end_local)[:, :2], compose(rp_cor, end_local)[:, :2]
    last_cloud_k = 0
    range_ns = np.round(rec.range_t * 1e9).astype(np.int64)
    range_bytes = [_RangeBytes(w.ts, range_msg, f"sonar_{i}", s) for i, s in enumerate(rec.ring.sensors)]
    topics = [f"/sonar/{i}" for i in range(len(rec.ring))]
    sensor_of = rec.range_sensor.tolist()
    range_of = np.where(np.isnan(rec.range_m), np.inf, rec.range_m).tolist()
    for t_ns, kind, k in events:
        if kind == 0:
            w.write("/tf", T["tf2_msgs/msg/TFMessage"](transforms=[
                transform(t_ns, "map", "odom", *correction[k]),
                transform(t_ns, "odom", "base_link", *odom_at_t[k])]), t_ns)
            w.write("/pose", T["geometry_msgs/msg/PoseStamped"](header=header(t_ns, "map"),
                                                                pose=_pose_msg(T, *poses[k])), t_ns)
            # echo points since the previous pose message, one cloud each
            # the last cloud also takes the readings after the last pose stamp
            hi = (len(range_ns) if k == keep[-1] else
                  int(np.searchsorted(range_ns, t_ns, side="right")))
            idx = np.flatnonzero(ok[last_cloud_k:hi]) + last_cloud_k
            if len(idx):
                w.write("/sonar/points_raw", _cloud(T, header(t_ns, "odom"), end_raw[idx]), t_ns)
                w.write("/sonar/points_corrected", _cloud(T, header(t_ns, "map"), end_cor[idx]), t_ns)
            last_cloud_k = max(last_cloud_k, hi)
        else:
            i = sensor_of[k]
            _write_bytes(w, topics[i], range_bytes[i].encode(t_ns, range_of[k]), t_ns)


def _decimate(t: np.ndarray, rate_hz: float) -> np.ndarray:
    """Indices of stamps at most ``rate_hz`` apart (always the first and the last)."""
    if rate_hz <= 0 or len(t) < 2:
        return np.arange(len(t))
    keep, last = [0], t[0]
    for k in range(1, len(t)):
        if t[k] - last >= 1.0 / rate_hz - 1e-9:
            keep.append(k)
            last = t[k]
    if keep[-1] != len(t) - 1:
        keep.append(len(t) - 1)
    return np.array(keep)
