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

from ..recording import Ring, Sensor
from sonarslam.factors.se2 import compose, wrap_angle
from ..rings import ring_from_name
from ..virtual_ring import laser_to_readings
from . import FormatError, check_times, make_recording, order_odometry

ROS1_MAGIC = b"#ROSBAG V2.0"
RAWDATA_TYPE = "infrastructure/msg/RawData"
# The message definition of sparse-gslam's custom type (infrastructure/msg/RawData.msg).
RAWDATA_MSGDEF = "std_msgs/Header header\nfloat32[] raw\n"
CRAZYFLIE_STATE_TOPIC = "/crazyflie2/state_xyzv"
CRAZYFLIE_RANGER_TOPIC = "/crazyflie2/state_ranger_qxyzw"
DEFAULT_LASER_RING = "pioneer-front8"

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
    path = src.path
    rejected: dict[str, int] = defaultdict(int)
    meta: dict[str, Any] = {"format": "ros1-bag" if src.ros1 else "rosbag2",
                            "odometry_from": f"{plan['odometry'][0]} {plan['odometry'][1]}",
                            "range_source": plan["source"]}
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
    static = _StaticTf()
    odom: list[tuple[float, float, float, float]] = []
    odom_where: list[str] = []
    odom_seq: list = []                              # ROS 1 header.seq (None in ROS 2)
    tf_pairs: dict[tuple[str, str], list] = defaultdict(list)
    ranges: dict[str, list] = defaultdict(list)     # topic -> [(t, r, k)]
    range_info: dict[str, tuple] = {}
    scan_t, scan_r, scan_a, scan_meta = [], [], [], None
    cf_state: dict[int, tuple] = {}
    cf_ranger: dict[int, tuple] = {}
    for topic, k, t_ns, msg in src.messages(wanted):
        if topic == opts.tf_static_topic:
            for tf in msg.transforms:
                static.add(tf)
        elif topic == opts.tf_topic and topic != odom_topic:
            for tf in msg.transforms:
                if _frame(tf.child_frame_id) not in ("base_link", "base_footprint"):
                    static.add(tf)
        elif odom_kind == "topic" and topic == odom_topic:
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            odom.append((_stamp(msg), p.x, p.y, _yaw(q)))
            odom_seq.append(getattr(msg.header, "seq", None))
            odom_where.append(f"{path.name}: topic {topic} message {k}")
        elif odom_kind == "tf" and topic == odom_topic:
            for j, tf in enumerate(msg.transforms):
                pair = (_frame(tf.header.frame_id), _frame(tf.child_frame_id))
                tr, q = tf.transform.translation, tf.transform.rotation
                s = tf.header.stamp
                tf_pairs[pair].append((s.sec + s.nanosec * 1e-9, tr.x, tr.y, _yaw(q), f"{path.name}: topic {topic} message {k}"))
        elif topic in plan.get("range_topics", ()):
            r = float(msg.range)
            range_info.setdefault(topic, (_frame(msg.header.frame_id), float(msg.field_of_view),
                                          float(msg.min_range), float(msg.max_range), int(msg.radiation_type)))
            if math.isnan(r):
                rejected["range_nan_invalid"] += 1       # REP 117: NaN = invalid measurement
                continue
            if r == -math.inf:
                rejected["range_too_close"] += 1         # REP 117: -inf = too close to measure
                continue
            if r < 0:
                raise FormatError(f"{path.name}: topic {topic} message {k}: field range = {r} is negative "
                                  f"(REP 117 allows -inf only)")
            ranges[topic].append((_stamp(msg), math.nan if r == math.inf else r, k))
        elif topic == plan.get("scan_topic"):
            rr = np.asarray(msg.ranges, dtype=float)
            if scan_meta is None:
                scan_meta = (_frame(msg.header.frame_id), float(msg.range_min), float(msg.range_max), len(rr))
            scan_t.append(_stamp(msg))
            scan_r.append(rr)
            scan_a.append((float(msg.angle_min), float(msg.angle_increment)))
        elif topic == opts.crazyflie_state_topic and "crazyflie_topics" in plan:
            raw = np.asarray(msg.raw, dtype=float)
            if len(raw) < 2:
                raise FormatError(f"{path.name}: topic {topic} message {k}: field raw has {len(raw)} values, "
                                  f"needs >= 2 (x, y)")
            cf_state.setdefault(int(msg.header.seq), (_stamp(msg), raw[0], raw[1], k))
        elif topic == opts.crazyflie_ranger_topic and "crazyflie_topics" in plan:
            raw = np.asarray(msg.raw, dtype=float)
            if len(raw) < 9:
                raise FormatError(f"{path.name}: topic {topic} message {k}: field raw has {len(raw)} values, "
                                  f"needs >= 9 (4 ranges, up range, quaternion x y z w)")
            cf_ranger.setdefault(int(msg.header.seq), (_stamp(msg), raw[:4].copy(), raw[5:9].copy(), k))
    base = _frame(opts.base_frame) if opts.base_frame else None

    # --- odometry ---------------------------------------------------------------------------------
    if odom_kind == "tf":
        pairs = dict(tf_pairs)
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
    elif odom_kind == "crazyflie":
        for seq in sorted(cf_state):
            t, x, y, k = cf_state[seq]
            if seq not in cf_ranger:
                rejected["state_without_ranger_seq"] += 1
                continue
            q = cf_ranger[seq][2]
            odom.append((t, x, y, math.atan2(2.0 * (q[3] * q[2] + q[0] * q[1]), 1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2))))
            odom_where.append(f"{path.name}: topic {opts.crazyflie_state_topic} message {k}")
        meta["odometry_from"] = (f"crazyflie {opts.crazyflie_state_topic} raw[0..1] + yaw of "
                                 f"{opts.crazyflie_ranger_topic} raw[5..8], paired by header.seq")
    base = base or "base_link"
    if not odom:
        raise FormatError(f"{path.name}: no odometry messages on {odom_topic}")
    oa = np.array(odom, dtype=float)
    seq = odom_seq if odom_seq and len(odom_seq) == len(oa) and None not in odom_seq else None
    ot, op, _ = order_odometry(path, oa[:, 0], oa[:, 1:], rejected, odom_where, seq=seq)

    # --- ranges -----------------------------------------------------------------------------------
    if plan["source"] == "range":
        rtopics = plan["range_topics"]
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
    elif plan["source"] == "scan":
        if not scan_t:
            raise FormatError(f"{path.name}: no messages on {plan['scan_topic']}")
        if ring is None:
            ring = ring_from_name(DEFAULT_LASER_RING)
            meta["ring_note"] = (f"laser log mapped through the default virtual ring {DEFAULT_LASER_RING!r}; "
                                 f"give --ring to choose another")
        st = np.array(scan_t)
        check_times(path, "scan", st, [f"{path.name}: topic {plan['scan_topic']} message {k}" for k in range(len(st))])
        scans, angles, fovs = _scan_arrays(scan_r, scan_a)
        if scans.shape[1] == 0:
            raise FormatError(f"{path.name}: every message on {plan['scan_topic']} has 0 beams: nothing to map")
        lp = static.pose_in(scan_meta[0], base)
        if lp is None:
            lp = np.zeros(3)
            meta["laser_pose_note"] = (f"no transform {base} -> {scan_meta[0]}: laser assumed at {base}")
        rt, rs, rm, rej, notes = laser_to_readings(st, scans, angles, lp, ring,
                                                   laser_range_min_m=scan_meta[1], laser_range_max_m=scan_meta[2])
        for kk, v in rej.items():
            rejected[kk] += v
        if fovs is not None:
            # Scans of different fields of view: a cone that one scan does not cover has no reading at
            # that scan (not a no-echo one); it is refused and counted as for a cone no scan covers.
            keep = _covered_by_own_scan(st, rt, rs, fovs, lp, ring)
            if (~keep).any():
                rejected["outside_laser_fov"] += int((~keep).sum())
            rt, rs, rm = rt[keep], rs[keep], rm[keep]
            n_beams = [len(r) for r in scan_r]
            meta["laser_scan_note"] = (f"scans vary from message to message: {min(n_beams)}..{max(n_beams)} beams, "
                                       f"{len(set(map(tuple, fovs)))} distinct fields of view; each scan's own "
                                       f"angle_min and angle_increment are used")
        meta.update(notes)
        beams_meta = scan_meta[3] if fovs is None else [min(len(r) for r in scan_r), max(len(r) for r in scan_r)]
        meta.update({"scan_topic": plan["scan_topic"], "laser_scans": len(st), "laser_beams": beams_meta,
                     "laser_range_min_m": scan_meta[1], "laser_range_max_m": scan_meta[2],
                     "laser_angles": "from the LaserScan messages (angle_min + i * angle_increment)"})
    else:
        if ring is None:
            ring = ring_from_name("crazyflie4")
        seqs = sorted(cf_ranger)
        unpaired = [s for s in seqs if s not in cf_state]
        if unpaired:
            rejected["ranger_without_state_seq"] += 4 * len(unpaired)
        seqs = [s for s in seqs if s in cf_state]
        t = np.array([cf_ranger[s][0] for s in seqs])
        check_times(path, "ranger", t, [f"{path.name}: topic {opts.crazyflie_ranger_topic} message {cf_ranger[s][3]}"
                                        for s in seqs], strict=False)
        r = np.vstack([cf_ranger[s][1] for s in seqs]) if seqs else np.zeros((0, 4))
        bad = ~np.isfinite(r) | (r < 0)
        if bad.any():
            rejected["range_invalid_value"] += int(bad.sum())
        rt = np.repeat(t, 4)[~bad.reshape(-1)]
        rs = np.tile(np.arange(4), len(t))[~bad.reshape(-1)]
        rm = r.reshape(-1)[~bad.reshape(-1)]
        meta["ranges_from"] = f"{opts.crazyflie_ranger_topic} raw[0..3] = right, front, left, back [m]"
    meta["units_converted_from"] = "none (ROS messages are SI)"
    return make_recording(path, ot, op, rt, rs, rm, ring, meta, dict(rejected))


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


def _ring_from_tf(path: Path, rtopics, range_info, static: _StaticTf, base: str) -> Ring:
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
