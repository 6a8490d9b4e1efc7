"""Small logs made by the project's writers (and rosbags' ROS 1 / rosbag2 writers), for tests and fuzz seeds.

Nothing here is cut from the datasets: every file is synthesised from a few lines of numbers.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from sonarslam.pipeline.recording import Recording
from sonarslam.pipeline.rings import ring_from_name


def _ros1_types():
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS1_NOETIC)
    return ts, ts.types


def _header(T, seq: int, t: float, frame: str):
    ns = int(round(t * 1e9))
    return T["std_msgs/msg/Header"](seq=seq, stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                                    frame_id=frame)


def _odometry(T, seq: int, t: float, x: float, y: float, yaw: float):
    V, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                       orientation=Q(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))
    return T["nav_msgs/msg/Odometry"](
        header=_header(T, seq, t, "odom"), child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=V(x=0.0, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36)))


def _scan(T, seq: int, t: float, ranges: np.ndarray, angle_min: float, angle_increment: float):
    return T["sensor_msgs/msg/LaserScan"](
        header=_header(T, seq, t, "laser"), angle_min=float(angle_min),
        angle_max=float(angle_min + (len(ranges) - 1) * angle_increment), angle_increment=float(angle_increment),
        time_increment=0.0, scan_time=0.0, range_min=0.05, range_max=30.0,
        ranges=np.asarray(ranges, dtype=np.float32), intensities=np.zeros(0, dtype=np.float32))


def wall_range(angles: np.ndarray, x: float, wall_x: float = 3.0) -> np.ndarray:
    """Ranges from a laser at (x, 0) heading +x to the wall x = wall_x (inf = no return beyond 30 m)."""
    with np.errstate(divide="ignore"):
        r = (wall_x - x) / np.cos(angles)
    return np.where((np.cos(angles) > 0.05) & (r < 30.0), r, np.inf)


def ros1_scan_bag(path: Path, scan_t: Sequence[float], odom_t: Sequence[float],
                  beams: Optional[Sequence[int]] = None, angle_min: Optional[Sequence[float]] = None,
                  speed_m_s: float = 0.1, odom_seq: Optional[Sequence[int]] = None) -> Path:
    """A ROS 1 bag: /odom (nav_msgs/Odometry, straight drive along x at ``speed_m_s``) and /scan
    (sensor_msgs/LaserScan of the wall x = 3 m), each message with its own beam count and angle_min
    (default 181 beams from -90 deg in 1 deg steps). ``odom_seq`` sets header.seq of the odometry."""
    from rosbags.rosbag1 import Writer
    ts, T = _ros1_types()
    path = Path(path)
    events = [(t, 0, k) for k, t in enumerate(odom_t)] + [(t, 1, k) for k, t in enumerate(scan_t)]
    inc = math.radians(1.0)
    with Writer(path) as w:
        co = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
        cs = w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
        for t, kind, k in sorted(events):
            ns = int(round(t * 1e9))
            if kind == 0:
                seq = odom_seq[k] if odom_seq is not None else k
                msg = _odometry(T, seq, t, speed_m_s * (t - odom_t[0]), 0.0, 0.0)
                w.write(co, ns, ts.serialize_ros1(msg, "nav_msgs/msg/Odometry"))
            else:
                n = beams[k] if beams is not None else 181
                a0 = angle_min[k] if angle_min is not None else -math.pi / 2
                a = a0 + inc * np.arange(n)
                msg = _scan(T, k, t, wall_range(a, speed_m_s * (t - odom_t[0])), a0, inc)
                w.write(cs, ns, ts.serialize_ros1(msg, "sensor_msgs/msg/LaserScan"))
    return path


def rosbag2_scan_folder(path: Path, n: int = 12) -> Path:
    """A rosbag2 folder (sqlite3 storage) with /odom and /scan, as a ROS 2 recorder writes it."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    path = Path(path)
    inc = math.radians(1.0)
    with Writer(path, version=8) as w:
        co = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
        cs = w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
        for k in range(n):
            t = 10.0 + 0.1 * k
            ns = int(round(t * 1e9))
            hdr = lambda frame: T["std_msgs/msg/Header"](  # noqa: E731
                stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame)
            V, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
            odom = T["nav_msgs/msg/Odometry"](
                header=hdr("odom"), child_frame_id="base_link",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=0.01 * k, y=0.0, z=0.0),
                    orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0)), covariance=np.zeros(36)),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=T["geometry_msgs/msg/Twist"](
                    linear=V(x=0.0, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=0.0)), covariance=np.zeros(36)))
            w.write(co, ns, ts.serialize_cdr(odom, "nav_msgs/msg/Odometry"))
            a = -math.pi / 2 + inc * np.arange(181)
            scan = T["sensor_msgs/msg/LaserScan"](
                header=hdr("laser"), angle_min=-math.pi / 2, angle_max=math.pi / 2, angle_increment=inc,
                time_increment=0.0, scan_time=0.0, range_min=0.05, range_max=30.0,
                ranges=np.asarray(wall_range(a, 0.01 * k), np.float32), intensities=np.zeros(0, np.float32))
            w.write(cs, ns, ts.serialize_cdr(scan, "sensor_msgs/msg/LaserScan"))
    return path


def multirate_recording(duration_s: float = 4.0) -> Recording:
    """The thesis ring with its sensors firing at different rates: sensor i at 20 / (i + 1) Hz, each on
    its own clock (offset 7 ms per sensor); odometry at 10 Hz."""
    ring = ring_from_name("thesis-ez0-5")
    ot = 50.0 + np.arange(0.0, duration_s, 0.1)
    odom = np.c_[0.1 * (ot - ot[0]), np.zeros(len(ot)), np.zeros(len(ot))]
    rt, rs = [], []
    for i in range(len(ring)):
        t = ot[0] + 0.007 * i + np.arange(0.0, duration_s - 0.1, (i + 1) / 20.0)
        rt.append(t)
        rs.append(np.full(len(t), i))
    rt, rs = np.concatenate(rt), np.concatenate(rs)
    rm = np.random.default_rng(3).uniform(0.3, 3.0, len(rt))
    o = np.lexsort((rs, rt))
    return Recording(ot, odom, rt[o], rs[o], rm[o], ring, metadata={"source": "multirate"})
