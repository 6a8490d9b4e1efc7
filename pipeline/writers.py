"""Result files that other tools open as they are.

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
- ``write_g2o``: a pose graph (VERTEX_SE2 / EDGE_SE2 with the upper triangle of the information matrix).
"""
from __future__ import annotations

import struct
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from .mcap_io import _msg_builders, _RosMcapWriter, _stamp_ns, typestore, yaw_to_quaternion
from .outputs import atomic_open
from .recording import Recording
from sonarslam.factors.se2 import compose, inverse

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
    T = typestore().types
    header, odometry, transform, range_msg = _msg_builders()
    path = Path(path)
    t0_ns = _stamp_ns(float(t[0]))
    with atomic_open(path, "wb") as f:
        w = _RosMcapWriter(f)
        for topic, typ, latched in [("/map", "nav_msgs/msg/OccupancyGrid", True),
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
        # --- static: map, grid, paths, sensor transforms
        occ = grid.thresholded(occupied_prob, free_prob)
        ny, nx = occ.shape
        ox, oy = (float(v) for v in grid.origin_xy)
        c = float(grid.cell_size_m)
        info = T["nav_msgs/msg/MapMetaData"](map_load_time=header(t0_ns, "").stamp, resolution=c, width=nx,
                                             height=ny, origin=_pose_msg(T, ox, oy, 0.0))
        w.write("/map", T["nav_msgs/msg/OccupancyGrid"](header=header(t0_ns, "map"), info=info,
                                                        data=occ.astype(np.int8).ravel()), t0_ns)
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
        # --- over time: TF, poses, readings, echo points (time order)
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
        w.finish()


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


def g2o_text(poses: np.ndarray, edges: Iterable[tuple[int, int, Sequence[float], np.ndarray]],
             fixed: Sequence[int] = ()) -> str:
    """g2o 2-D pose graph: ``VERTEX_SE2 id x y theta``, ``EDGE_SE2 i j dx dy dtheta I11 I12 I13 I22 I23 I33``.

    No ``FIX`` lines by default: GTSAM's ``readG2o`` stops reading at one (g2o itself fixes vertex 0
    when nothing is fixed).
    """
    lines = [f"VERTEX_SE2 {k} {p[0]:.9f} {p[1]:.9f} {p[2]:.9f}" for k, p in enumerate(poses)]
    for k in fixed:
        lines.append(f"FIX {k}")
    for i, j, d, info in edges:
        info = np.asarray(info, dtype=float)
        if info.shape != (3, 3):
            raise ValueError(f"edge {i}-{j}: information matrix must be 3x3, got {info.shape}")
        up = [info[0, 0], info[0, 1], info[0, 2], info[1, 1], info[1, 2], info[2, 2]]
        lines.append(f"EDGE_SE2 {i} {j} {d[0]:.9f} {d[1]:.9f} {d[2]:.9f} " + " ".join(f"{v:.9g}" for v in up))
    return "\n".join(lines) + "\n"


def parse_g2o(text: str, source: str = "g2o") -> tuple[np.ndarray, list[tuple[int, int, np.ndarray, np.ndarray]]]:
    """(poses (N, 3), edges) of a 2-D g2o file; errors name the line."""
    verts: dict[int, tuple[float, float, float]] = {}
    edges = []
    for n, line in enumerate(text.splitlines(), 1):
        f = line.split()
        if not f or f[0].startswith("#") or f[0] == "FIX":
            continue
        try:
            if f[0] == "VERTEX_SE2":
                if len(f) != 5:
                    raise ValueError(f"VERTEX_SE2 needs 4 values, got {len(f) - 1}")
                verts[int(f[1])] = (float(f[2]), float(f[3]), float(f[4]))
            elif f[0] == "EDGE_SE2":
                if len(f) != 12:
                    raise ValueError(f"EDGE_SE2 needs 11 values, got {len(f) - 1}")
                v = [float(x) for x in f[3:]]
                info = np.array([[v[3], v[4], v[5]], [v[4], v[6], v[7]], [v[5], v[7], v[8]]])
                edges.append((int(f[1]), int(f[2]), np.array(v[:3]), info))
            else:
                raise ValueError(f"unknown record {f[0]!r}")
        except ValueError as e:
            raise ValueError(f"line {n} of {source}: {e}") from None
    ids = sorted(verts)
    if ids != list(range(len(ids))):
        raise ValueError(f"{source}: vertex ids must be 0..N-1")
    return np.array([verts[k] for k in ids]).reshape(-1, 3), edges
