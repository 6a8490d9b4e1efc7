"""ROS logs without a ROS install: ROS 1 bags, rosbag2 folders and ROS 2 MCAP files (``rosbags``).

What becomes the Recording (topic names are options; defaults are found automatically):

- odometry: ``nav_msgs/Odometry`` (``odom_topic``; default ``/odom`` if present, else the Odometry topic
  with most messages), header stamps; without an Odometry topic, the ``tf2_msgs/TFMessage`` transforms
  ``odom_frame -> base_frame`` on ``/tf`` (default the pair odom -> base_link / base_footprint);
- ranges, by ``source`` (default: the first kind present, in this order):
  - ``range``: ``sensor_msgs/Range``, one topic per sensor (``range_topics``; default every Range topic,
    sorted by name with numbers in numeric order; sensor i = i-th topic). Geometry from the static
    transforms base_frame -> the messages' frame_id (chains of /tf_static are composed) and from the
    messages' field_of_view / min_range / max_range / radiation_type, or from ``--ring``. REP 117:
    +inf = no echo (NaN), -inf = too close and NaN = invalid (both counted in ``rejected``);
  - ``scan``: ``sensor_msgs/LaserScan`` (``scan_topic``) turned into a virtual sonar ring
    (``pipeline/virtual_ring.py``) with the ring given (default ``pioneer-front8``, noted in the
    metadata); the laser's mounting pose from TF base_frame -> the scan's frame_id (identity if absent,
    noted). Beams outside [range_min, range_max] are "no return"; the scan's own angle_min and
    angle_increment are used;
  - ``crazyflie``: the sparse-gslam Crazyflie bags, ``infrastructure/msg/RawData`` (Header + float32[]
    raw; the type is registered from its definition): ``/crazyflie2/state_xyzv`` raw[0..1] = x, y [m],
    ``/crazyflie2/state_ranger_qxyzw`` raw[0..3] = ranges [m] (right, front, left, back) and raw[5..8] =
    attitude quaternion (x, y, z, w) giving the yaw; the two topics are paired by header.seq
    (sparse-gslam's ROSBagDataProvider does the same); default ring ``crazyflie4``.

Files: a ROS 1 bag is recognised by its ``#ROSBAG V2.0`` magic whatever its suffix (the Crazyflie bags
are called ``*.log``); a folder with ``metadata.yaml`` or a ``.mcap`` / ``.db3`` file is rosbag2.
"""
from __future__ import annotations

import math
import re
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Optional

import numpy as np

from ..recording import Ring
from sonarslam.factors.se2 import compose
from . import FormatError, make_recording, order_odometry
from .rosbag_readings import ScanMessages, crazyflie_readings, range_readings, scan_readings

ROS1_MAGIC = b"#ROSBAG V2.0"
RAWDATA_TYPE = "infrastructure/msg/RawData"
# The message definition of sparse-gslam's custom type (infrastructure/msg/RawData.msg).
RAWDATA_MSGDEF = "std_msgs/Header header\nfloat32[] raw\n"
CRAZYFLIE_STATE_TOPIC = "/crazyflie2/state_xyzv"
CRAZYFLIE_RANGER_TOPIC = "/crazyflie2/state_ranger_qxyzw"

T_ODOM = "nav_msgs/msg/Odometry"
T_TF = "tf2_msgs/msg/TFMessage"
T_RANGE = "sensor_msgs/msg/Range"
T_SCAN = "sensor_msgs/msg/LaserScan"


@dataclass
class RosOptions:
    """Reader options (all optional; ``None`` = found automatically)."""

    source: str = "auto"                       # auto | range | scan | crazyflie
    odom_topic: Optional[str] = None
    scan_topic: Optional[str] = None
    range_topics: Optional[list[str]] = None
    tf_topic: str = "/tf"
    tf_static_topic: str = "/tf_static"
    odom_frame: Optional[str] = None
    base_frame: Optional[str] = None
    crazyflie_state_topic: str = CRAZYFLIE_STATE_TOPIC
    crazyflie_ranger_topic: str = CRAZYFLIE_RANGER_TOPIC
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, d: Optional[dict]) -> "RosOptions":
        d = dict(d or {})
        known = {f for f in cls.__dataclass_fields__ if f != "extra"}
        unknown = set(d) - known
        if unknown:
            raise FormatError(f"unknown ROS reader option(s) {sorted(unknown)}; known: {sorted(known)}")
        if d.get("source", "auto") not in ("auto", "range", "scan", "crazyflie"):
            raise FormatError(f"ROS reader option source={d['source']!r}: must be auto, range, scan or crazyflie")
        if isinstance(d.get("range_topics"), str):
            d["range_topics"] = [t for t in d["range_topics"].split(",") if t]
        return cls(**d)


def is_ros1_bag(path: Path) -> bool:
    if not path.is_file():
        return False
    with open(path, "rb") as f:
        return f.read(len(ROS1_MAGIC)) == ROS1_MAGIC


def is_rosbag2(path: Path) -> bool:
    return (path.is_dir() and (path / "metadata.yaml").exists()) or path.suffix.lower() in (".mcap", ".db3")


@dataclass
class Topic:
    name: str
    msgtype: str
    count: int


class BagSource:
    """Messages of a ROS 1 bag or a rosbag2 recording, deserialised with a typestore that also knows every
    type whose definition the bag carries (and ``infrastructure/msg/RawData``)."""

    def __init__(self, path: Path):
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore
        self.path = Path(path)
        self.ros1 = is_ros1_bag(self.path)
        try:
            if self.ros1:
                from rosbags.rosbag1 import Reader as R1
                self.reader = R1(self.path)
            elif is_rosbag2(self.path):
                from rosbags.rosbag2 import Reader as R2
                self.reader = R2(self.path)
            else:
                raise FormatError(f"{self.path.name}: neither a ROS 1 bag (no '#ROSBAG V2.0' magic) nor a "
                                  f"rosbag2 folder/.mcap/.db3")
            self.reader.open()
        except FormatError:
            raise
        except Exception as e:  # noqa: BLE001 - rosbags raises several types for damaged files
            raise FormatError(f"{self.path.name}: cannot open as a {'ROS 1 bag' if self.ros1 else 'rosbag2'} "
                              f"({type(e).__name__}: {e}); the file is truncated or corrupt") from None
        self.ts = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        new: dict = {}
        if RAWDATA_TYPE not in self.ts.fielddefs:
            new.update(get_types_from_msg(RAWDATA_MSGDEF, RAWDATA_TYPE))
        self.undecodable: dict[str, str] = {}
        for c in self.reader.connections:
            if c.msgtype in self.ts.fielddefs or c.msgtype in new:
                continue
            data = getattr(getattr(c, "msgdef", None), "data", "") or ""
            if not data:
                self.undecodable[c.topic] = c.msgtype
                continue
            try:
                types = get_types_from_msg(data, c.msgtype)
            except Exception as e:  # noqa: BLE001
                self.undecodable[c.topic] = f"{c.msgtype} (definition does not parse: {e})"
                continue
            new.update({k: v for k, v in types.items() if k not in self.ts.fielddefs})
        if new:
            self.ts.register(new)

    def close(self) -> None:
        self.reader.close()

    def __enter__(self) -> "BagSource":
        return self

    def __exit__(self, *a) -> None:
        self.close()

    def topics(self) -> list[Topic]:
        agg: dict[str, Topic] = {}
        for c in self.reader.connections:
            if c.topic in agg:
                agg[c.topic].count += c.msgcount
            else:
                agg[c.topic] = Topic(c.topic, c.msgtype, c.msgcount)
        return sorted(agg.values(), key=lambda t: t.name)

    @property
    def start_s(self) -> float:
        return self.reader.start_time * 1e-9

    @property
    def duration_s(self) -> float:
        return self.reader.duration * 1e-9

    def messages(self, topics: Iterable[str]) -> Iterable[tuple[str, int, int, Any]]:
        """(topic, index on topic, log time ns, message) in log-time order."""
        want = set(topics)
        conns = [c for c in self.reader.connections if c.topic in want]
        counters: dict[str, int] = defaultdict(int)
        try:
            for c, t_ns, raw in self.reader.messages(connections=conns):
                k = counters[c.topic]
                counters[c.topic] += 1
                try:
                    msg = (self.ts.deserialize_ros1(raw, c.msgtype) if self.ros1
                           else self.ts.deserialize_cdr(raw, c.msgtype))
                except Exception as e:  # noqa: BLE001 - any decoding failure is a corrupt message
                    raise FormatError(f"{self.path.name}: topic {c.topic} message {k} (log time {t_ns} ns) "
                                      f"does not decode as {c.msgtype}: {e}") from None
                yield c.topic, k, t_ns, msg
        except FormatError:
            raise
        except Exception as e:  # noqa: BLE001 - a chunk cut short surfaces here
            raise FormatError(f"{self.path.name}: reading messages failed ({type(e).__name__}: {e}); "
                              f"the file is truncated or corrupt") from None


def _stamp(msg) -> float:
    s = msg.header.stamp
    return s.sec + s.nanosec * 1e-9


def _yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _frame(name: str) -> str:
    return name.lstrip("/")


def _natural_key(s: str):
    return [int(p) if p.isdigit() else p for p in re.split(r"(\d+)", s)]


def _need_type(path: Path, topics: dict[str, Topic], topic: str, msgtype: str, role: str) -> None:
    if topic not in topics:
        raise FormatError(f"{path.name}: no topic {topic} for {role}; topics are "
                          f"{', '.join(f'{t.name} ({t.msgtype})' for t in topics.values())}")
    if topics[topic].msgtype != msgtype:
        raise FormatError(f"{path.name}: topic {topic} has message type {topics[topic].msgtype}; {role} "
                          f"needs {msgtype}")


def choose_topics(src: BagSource, opts: RosOptions) -> dict[str, Any]:
    """The topics a read would use (also shown by ``sonarslam inspect``)."""
    path = src.path
    topics = {t.name: t for t in src.topics()}
    by_type: dict[str, list[Topic]] = defaultdict(list)
    for t in topics.values():
        by_type[t.msgtype].append(t)
    plan: dict[str, Any] = {}
    # Odometry
    if opts.odom_topic:
        _need_type(path, topics, opts.odom_topic, T_ODOM, "odometry")
        plan["odometry"] = ("topic", opts.odom_topic)
    elif by_type[T_ODOM]:
        names = [t.name for t in by_type[T_ODOM]]
        plan["odometry"] = ("topic", "/odom" if "/odom" in names
                            else max(by_type[T_ODOM], key=lambda t: t.count).name)
    elif opts.tf_topic in topics and topics[opts.tf_topic].msgtype == T_TF:
        plan["odometry"] = ("tf", opts.tf_topic)
    elif (opts.crazyflie_state_topic in topics and topics[opts.crazyflie_state_topic].msgtype == RAWDATA_TYPE):
        plan["odometry"] = ("crazyflie", opts.crazyflie_state_topic)
    else:
        raise FormatError(f"{path.name}: no odometry: no {T_ODOM} topic and no {opts.tf_topic} transforms; "
                          f"give odom_topic (topics: {', '.join(sorted(topics))})")
    # Ranges
    source = opts.source
    if source == "auto":
        if opts.range_topics or by_type[T_RANGE]:
            source = "range"
        elif opts.scan_topic or by_type[T_SCAN]:
            source = "scan"
        elif opts.crazyflie_ranger_topic in topics:
            source = "crazyflie"
        else:
            raise FormatError(f"{path.name}: no range data: no {T_RANGE}, {T_SCAN} or Crazyflie "
                              f"{RAWDATA_TYPE} topics (topics: {', '.join(sorted(topics))})")
    plan["source"] = source
    if source == "range":
        rt = opts.range_topics or sorted((t.name for t in by_type[T_RANGE]), key=_natural_key)
        if not rt:
            raise FormatError(f"{path.name}: source=range but there is no {T_RANGE} topic")
        for t in rt:
            _need_type(path, topics, t, T_RANGE, "a range sensor")
        plan["range_topics"] = list(rt)
    elif source == "scan":
        if opts.scan_topic:
            _need_type(path, topics, opts.scan_topic, T_SCAN, "the laser")
            plan["scan_topic"] = opts.scan_topic
        else:
            scans = by_type[T_SCAN]
            if not scans:
                raise FormatError(f"{path.name}: source=scan but there is no {T_SCAN} topic")
            names = [t.name for t in scans]
            plan["scan_topic"] = "/scan" if "/scan" in names else max(scans, key=lambda t: t.count).name
    else:
        for t in (opts.crazyflie_state_topic, opts.crazyflie_ranger_topic):
            _need_type(path, topics, t, RAWDATA_TYPE, "the Crazyflie reader")
        plan["crazyflie_topics"] = [opts.crazyflie_state_topic, opts.crazyflie_ranger_topic]
        if plan["odometry"][0] != "crazyflie" and opts.odom_topic is None:
            plan["odometry"] = ("crazyflie", opts.crazyflie_state_topic)
    for role, t in [("odometry", plan["odometry"][1])] + [("ranges", x) for x in
                                                           plan.get("range_topics", []) + [plan.get("scan_topic")]
                                                           + plan.get("crazyflie_topics", []) if x]:
        if t in src.undecodable:
            raise FormatError(f"{path.name}: topic {t} ({role}) has message type {src.undecodable[t]}, which "
                              f"the bag does not define and the typestore does not know")
    return plan


class _StaticTf:
    """Static transforms parent -> child as 2-D poses; resolves a frame into base_frame by chaining."""

    def __init__(self) -> None:
        self.parent: dict[str, tuple[str, np.ndarray]] = {}

    def add(self, tf) -> None:
        child = _frame(tf.child_frame_id)
        if child not in self.parent:
            tr, q = tf.transform.translation, tf.transform.rotation
            self.parent[child] = (_frame(tf.header.frame_id), np.array([tr.x, tr.y, _yaw(q)]))

    def pose_in(self, frame: str, base: str) -> Optional[np.ndarray]:
        pose = np.zeros(3)
        f, seen = _frame(frame), set()
        while f != base:
            if f in seen or f not in self.parent:
                return None
            seen.add(f)
            p, rel = self.parent[f]
            pose = compose(rel, pose)
            f = p
        return pose


def read(path: Path | str, ring: Optional[Ring] = None, **options) -> Any:
    """Read a ROS 1 bag / rosbag2 recording into a Recording (see the module docstring for options)."""
    path = Path(path)
    opts = RosOptions.from_dict(options)
    with BagSource(path) as src:
        plan = choose_topics(src, opts)
        return _read(src, plan, opts, ring)


def _read(src: BagSource, plan: dict, opts: RosOptions, ring: Optional[Ring]):
    """The Recording of the chosen topics: collect the messages, then odometry, then readings."""
    path = src.path
    rejected: dict[str, int] = defaultdict(int)
    meta: dict[str, Any] = {"format": "ros1-bag" if src.ros1 else "rosbag2",
                            "odometry_from": f"{plan['odometry'][0]} {plan['odometry'][1]}",
                            "range_source": plan["source"]}
    msgs = _Messages(path, plan, opts, rejected)
    for topic, k, t_ns, msg in src.messages(_wanted_topics(src, plan, opts)):
        msgs.add(topic, k, msg)
    ot, op, base = _odometry(msgs, opts, meta)
    if plan["source"] == "range":
        ring, (rt, rs, rm) = range_readings(path, plan["range_topics"], msgs.ranges, msgs.range_info,
                                            msgs.static, base, ring, meta)
    elif plan["source"] == "scan":
        ring, (rt, rs, rm) = scan_readings(path, plan["scan_topic"], msgs.scan, msgs.static, base, ring,
                                           rejected, meta)
    else:
        ring, (rt, rs, rm) = crazyflie_readings(path, opts.crazyflie_ranger_topic, msgs.cf_ranger,
                                                msgs.cf_state, ring, rejected, meta)
    meta["units_converted_from"] = "none (ROS messages are SI)"
    return make_recording(path, ot, op, rt, rs, rm, ring, meta, dict(rejected))


def _wanted_topics(src: BagSource, plan: dict, opts: RosOptions) -> set[str]:
    odom_kind, odom_topic = plan["odometry"]
    wanted = {opts.tf_static_topic}
    if odom_kind in ("topic", "tf"):
        wanted.add(odom_topic)
    wanted |= set(plan.get("range_topics", [])) | set(plan.get("crazyflie_topics", []))
    if plan.get("scan_topic"):
        wanted.add(plan["scan_topic"])
    names = {t.name for t in src.topics()}
    if opts.tf_topic in names and (odom_kind == "tf" or opts.tf_static_topic not in names):
        wanted.add(opts.tf_topic)          # without /tf_static, sensor mounts may be on /tf
    return wanted


class _Messages:
    """What a read keeps of each message of the chosen topics, in log order (``add``)."""

    def __init__(self, path: Path, plan: dict, opts: RosOptions, rejected: dict[str, int]) -> None:
        self.path, self.plan, self.opts, self.rejected = path, plan, opts, rejected
        self.odom_kind, self.odom_topic = plan["odometry"]
        self.static = _StaticTf()
        self.odom: list[tuple[float, float, float, float]] = []
        self.odom_where: list[str] = []
        self.odom_seq: list = []                              # ROS 1 header.seq (None in ROS 2)
        self.tf_pairs: dict[tuple[str, str], list] = defaultdict(list)
        self.ranges: dict[str, list] = defaultdict(list)     # topic -> [(t, r, k)]
        self.range_info: dict[str, tuple] = {}
        self.scan = ScanMessages()
        self.cf_state: dict[int, tuple] = {}
        self.cf_ranger: dict[int, tuple] = {}

    def add(self, topic: str, k: int, msg) -> None:
        opts, plan, path = self.opts, self.plan, self.path
        if topic == opts.tf_static_topic:
            for tf in msg.transforms:
                self.static.add(tf)
        elif topic == opts.tf_topic and topic != self.odom_topic:
            for tf in msg.transforms:
                if _frame(tf.child_frame_id) not in ("base_link", "base_footprint"):
                    self.static.add(tf)
        elif self.odom_kind == "topic" and topic == self.odom_topic:
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            self.odom.append((_stamp(msg), p.x, p.y, _yaw(q)))
            self.odom_seq.append(getattr(msg.header, "seq", None))
            self.odom_where.append(f"{path.name}: topic {topic} message {k}")
        elif self.odom_kind == "tf" and topic == self.odom_topic:
            for tf in msg.transforms:
                pair = (_frame(tf.header.frame_id), _frame(tf.child_frame_id))
                tr, q = tf.transform.translation, tf.transform.rotation
                s = tf.header.stamp
                self.tf_pairs[pair].append((s.sec + s.nanosec * 1e-9, tr.x, tr.y, _yaw(q),
                                            f"{path.name}: topic {topic} message {k}"))
        elif topic in plan.get("range_topics", ()):
            self._add_range(topic, k, msg)
        elif topic == plan.get("scan_topic"):
            rr = np.asarray(msg.ranges, dtype=float)
            if self.scan.meta is None:
                self.scan.meta = (_frame(msg.header.frame_id), float(msg.range_min), float(msg.range_max), len(rr))
            self.scan.t.append(_stamp(msg))
            self.scan.r.append(rr)
            self.scan.a.append((float(msg.angle_min), float(msg.angle_increment)))
        elif topic == opts.crazyflie_state_topic and "crazyflie_topics" in plan:
            raw = np.asarray(msg.raw, dtype=float)
            if len(raw) < 2:
                raise FormatError(f"{path.name}: topic {topic} message {k}: field raw has {len(raw)} values, "
                                  f"needs >= 2 (x, y)")
            self.cf_state.setdefault(int(msg.header.seq), (_stamp(msg), raw[0], raw[1], k))
        elif topic == opts.crazyflie_ranger_topic and "crazyflie_topics" in plan:
            raw = np.asarray(msg.raw, dtype=float)
            if len(raw) < 9:
                raise FormatError(f"{path.name}: topic {topic} message {k}: field raw has {len(raw)} values, "
                                  f"needs >= 9 (4 ranges, up range, quaternion x y z w)")
            self.cf_ranger.setdefault(int(msg.header.seq), (_stamp(msg), raw[:4].copy(), raw[5:9].copy(), k))

    def _add_range(self, topic: str, k: int, msg) -> None:
        r = float(msg.range)
        self.range_info.setdefault(topic, (_frame(msg.header.frame_id), float(msg.field_of_view),
                                           float(msg.min_range), float(msg.max_range), int(msg.radiation_type)))
        if math.isnan(r):
            self.rejected["range_nan_invalid"] += 1       # REP 117: NaN = invalid measurement
            return
        if r == -math.inf:
            self.rejected["range_too_close"] += 1         # REP 117: -inf = too close to measure
            return
        if r < 0:
            raise FormatError(f"{self.path.name}: topic {topic} message {k}: field range = {r} is negative "
                              f"(REP 117 allows -inf only)")
        self.ranges[topic].append((_stamp(msg), math.nan if r == math.inf else r, k))


def _odometry(msgs: _Messages, opts: RosOptions, meta: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, str]:
    """Odometry stamps (N,), poses (N, 3) in time order, and the robot's base frame."""
    path = msgs.path
    base = _frame(opts.base_frame) if opts.base_frame else None
    odom, odom_where = msgs.odom, msgs.odom_where
    if msgs.odom_kind == "tf":
        pairs = dict(msgs.tf_pairs)
        if opts.odom_frame or opts.base_frame:
            pair = (_frame(opts.odom_frame or "odom"), base or "base_link")
        else:
            cands = [p for p in pairs if p[1] in ("base_link", "base_footprint")]
            pair = (("odom", "base_link") if ("odom", "base_link") in pairs
                    else max(cands, key=lambda p: len(pairs[p])) if cands else None)
        if pair is None or pair not in pairs:
            raise FormatError(f"{path.name}: no odometry topic and no {opts.tf_topic} transforms "
                              f"{pair[0] + ' -> ' + pair[1] if pair else 'odom -> base_link'}; transforms "
                              f"present: {sorted(f'{a} -> {b}' for a, b in pairs)}")
        odom = [row[:4] for row in pairs[pair]]
        odom_where = [row[4] for row in pairs[pair]]
        meta["odometry_from"] = f"tf {opts.tf_topic} {pair[0]} -> {pair[1]}"
        base = base or pair[1]
    elif msgs.odom_kind == "crazyflie":
        for seq in sorted(msgs.cf_state):
            t, x, y, k = msgs.cf_state[seq]
            if seq not in msgs.cf_ranger:
                msgs.rejected["state_without_ranger_seq"] += 1
                continue
            q = msgs.cf_ranger[seq][2]
            odom.append((t, x, y, math.atan2(2.0 * (q[3] * q[2] + q[0] * q[1]), 1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2))))
            odom_where.append(f"{path.name}: topic {opts.crazyflie_state_topic} message {k}")
        meta["odometry_from"] = (f"crazyflie {opts.crazyflie_state_topic} raw[0..1] + yaw of "
                                 f"{opts.crazyflie_ranger_topic} raw[5..8], paired by header.seq")
    base = base or "base_link"
    if not odom:
        raise FormatError(f"{path.name}: no odometry messages on {msgs.odom_topic}")
    oa = np.array(odom, dtype=float)
    odom_seq = msgs.odom_seq
    seq = odom_seq if odom_seq and len(odom_seq) == len(oa) and None not in odom_seq else None
    ot, op, _ = order_odometry(path, oa[:, 0], oa[:, 1:], msgs.rejected, odom_where, seq=seq)
    return ot, op, base
