"""The native Recording file: MCAP with ROS 2 messages, as a ROS 2 robot records them.

Written and read without a ROS install: the MCAP container by the ``mcap`` package, the messages
CDR-encoded with the ROS 2 Humble message definitions of the ``rosbags`` typestore (the same schema
text a rosbag2 recorder stores, encoding ``ros2msg``, message encoding ``cdr``).

Topics
- ``/sonar/<i>``  ``sensor_msgs/msg/Range``, frame_id ``sonar_<i>``; beam half-angle = field_of_view / 2,
  min_range, max_range, radiation_type; the reading time is the header stamp. REP 117: +inf = nothing
  detected (a NaN range in the Recording), -inf = too close, NaN = invalid (both counted and left out).
- ``/tf_static``  ``tf2_msgs/msg/TFMessage``: base_link -> sonar_<i> for every sensor.
- ``/odom``  ``nav_msgs/msg/Odometry``: odom -> base_link.
- ``/ground_truth``  ``nav_msgs/msg/Odometry``: map -> base_link (simulated runs).
- An MCAP metadata record ``sonarslam`` with the ring name and the Recording's metadata and reader
  rejections as JSON.
"""
from __future__ import annotations

import json
import math
import re
from collections import defaultdict
from pathlib import Path
from typing import Any, Iterable

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from rosbags.typesys import Stores, get_typestore

from .formats import FormatError
from .outputs import atomic_open
from .recording import Recording, RecordingError, Ring, Sensor
from sonarslam.factors.se2 import wrap_angle

TOPIC_ODOM = "/odom"
TOPIC_TRUTH = "/ground_truth"
TOPIC_TF_STATIC = "/tf_static"
SONAR_TOPIC_RE = re.compile(r"^/sonar/(\d+)$")
METADATA_NAME = "sonarslam"
FORMAT_VERSION = "1"

_TS = None


def typestore():
    """The ROS 2 Humble typestore (built once)."""
    global _TS
    if _TS is None:
        _TS = get_typestore(Stores.ROS2_HUMBLE)
    return _TS


# rosbag2's QoS profile strings: /tf_static is latched (transient local), the rest reliable/volatile.
_QOS = ("- history: 3\n  depth: 0\n  reliability: 1\n  durability: {durability}\n"
        "  deadline:\n    sec: 2147483647\n    nsec: 4294967295\n"
        "  lifespan:\n    sec: 2147483647\n    nsec: 4294967295\n"
        "  liveliness: 1\n  liveliness_lease_duration:\n    sec: 2147483647\n    nsec: 4294967295\n"
        "  avoid_ros_namespace_conventions: false\n")


def _stamp_ns(t: float) -> int:
    return int(round(t * 1e9))


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by yaw about z."""
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class _RosMcapWriter:
    """A thin writer of CDR-encoded ROS 2 messages into an MCAP file."""

    def __init__(self, stream):
        self.ts = typestore()
        self.w = Writer(stream, compression=CompressionType.ZSTD)
        self.w.start(profile="ros2", library="sonarslam")
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.sequence: dict[int, int] = defaultdict(int)

    def channel(self, topic: str, msgtype: str, latched: bool = False) -> int:
        if topic in self.channels:
            return self.channels[topic]
        if msgtype not in self.schemas:
            text = self.ts.generate_msgdef(msgtype, ros_version=2)[0]
            self.schemas[msgtype] = self.w.register_schema(msgtype, "ros2msg", text.encode())
        cid = self.w.register_channel(topic, "cdr", self.schemas[msgtype], {
            "offered_qos_profiles": _QOS.format(durability=1 if latched else 2)})
        self.channels[topic] = cid
        return cid

    def write(self, topic: str, msg: Any, t_ns: int) -> None:
        cid = self.channels[topic]
        data = self.ts.serialize_cdr(msg, msg.__msgtype__)
        self.w.add_message(cid, log_time=t_ns, data=bytes(data), publish_time=t_ns,
                           sequence=self.sequence[cid])
        self.sequence[cid] += 1

    def finish(self) -> None:
        self.w.finish()


def _msg_builders():
    T = typestore().types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]

    def header(t_ns: int, frame: str):
        return Header(stamp=Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000), frame_id=frame)

    def odometry(t_ns: int, frame: str, child: str, x: float, y: float, yaw: float):
        qx, qy, qz, qw = yaw_to_quaternion(yaw)
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))
        twist = T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                                             angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0))
        return T["nav_msgs/msg/Odometry"](
            header=header(t_ns, frame), child_frame_id=child,
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)))

    def transform(t_ns: int, parent: str, child: str, x: float, y: float, yaw: float):
        qx, qy, qz, qw = yaw_to_quaternion(yaw)
        return T["geometry_msgs/msg/TransformStamped"](
            header=header(t_ns, parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=0.0),
                rotation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw)))

    def range_msg(t_ns: int, frame: str, s: Sensor, r: float):
        return T["sensor_msgs/msg/Range"](
            header=header(t_ns, frame), radiation_type=int(s.radiation_type),
            field_of_view=float(2.0 * s.beam_half_angle_rad), min_range=float(s.min_range_m),
            max_range=float(s.max_range_m), range=float(r))

    return header, odometry, transform, range_msg


def write_recording(rec: Recording, path: str | Path) -> None:
    """Write a Recording as MCAP (temp file + rename: a failure leaves no half file)."""
    path = Path(path)
    header, odometry, transform, range_msg = _msg_builders()
    T = typestore().types
    with atomic_open(path, "wb") as f:
        w = _RosMcapWriter(f)
        t0_ns = _stamp_ns(min(rec.odom_t[0], rec.range_t[0] if rec.n_readings else rec.odom_t[0]))
        w.channel(TOPIC_TF_STATIC, "tf2_msgs/msg/TFMessage", latched=True)
        tfs = [transform(t0_ns, "base_link", f"sonar_{i}", s.x_m, s.y_m, s.yaw_rad)
               for i, s in enumerate(rec.ring.sensors)]
        w.write(TOPIC_TF_STATIC, T["tf2_msgs/msg/TFMessage"](transforms=tfs), t0_ns)
        w.channel(TOPIC_ODOM, "nav_msgs/msg/Odometry")
        for i in range(len(rec.ring)):
            w.channel(f"/sonar/{i}", "sensor_msgs/msg/Range")
        if rec.truth_t is not None:
            w.channel(TOPIC_TRUTH, "nav_msgs/msg/Odometry")
        # Messages in time order, as a recorder writes them.
        events: list[tuple[int, int, int]] = []  # (t_ns, kind, index); kind 0 odom, 1 range, 2 truth
        events += [(_stamp_ns(t), 0, k) for k, t in enumerate(rec.odom_t)]
        events += [(_stamp_ns(t), 1, k) for k, t in enumerate(rec.range_t)]
        if rec.truth_t is not None:
            events += [(_stamp_ns(t), 2, k) for k, t in enumerate(rec.truth_t)]
        events.sort()
        for t_ns, kind, k in events:
            if kind == 0:
                x, y, yaw = rec.odom_pose[k]
                w.write(TOPIC_ODOM, odometry(t_ns, "odom", "base_link", x, y, yaw), t_ns)
            elif kind == 1:
                i = int(rec.range_sensor[k])
                r = rec.range_m[k]
                w.write(f"/sonar/{i}", range_msg(t_ns, f"sonar_{i}", rec.ring.sensors[i],
                                                 math.inf if np.isnan(r) else r), t_ns)
            else:
                x, y, yaw = rec.truth_pose[k]
                w.write(TOPIC_TRUTH, odometry(t_ns, "map", "base_link", x, y, yaw), t_ns)
        w.w.add_metadata(METADATA_NAME, {
            "format_version": FORMAT_VERSION,
            "ring_name": rec.ring.name,
            "metadata_json": json.dumps(rec.metadata, sort_keys=True, default=_json_default),
            "rejected_json": json.dumps(rec.rejected, sort_keys=True),
        })
        w.finish()


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    raise TypeError(f"metadata value of type {type(o).__name__} is not JSON serialisable")


class _PastEndOfFile(FormatError):
    """A read the file cannot satisfy (raised by ``_SizeCheckedFile`` before anything is allocated)."""


class _SizeCheckedFile:
    """A binary file whose ``read(n)`` refuses, before allocating, an ``n`` beyond the bytes left: a length
    field read from the file (a record's, a chunk's records length) cannot claim more than the file holds."""

    def __init__(self, f, path: Path):
        self._f, self._path = f, path
        self._size = path.stat().st_size

    def read(self, n: int = -1) -> bytes:
        if n is not None and n > 0:
            left = self._size - self._f.tell()
            if n > left:
                raise _PastEndOfFile(f"{self._path.name}: a record at byte {self._f.tell()} needs {n} bytes but only "
                                  f"{max(left, 0)} are left in the file (a forged length, or the file is cut "
                                  f"short); the file is truncated or corrupt")
        return self._f.read(n)

    def __getattr__(self, name):
        return getattr(self._f, name)


def _iter_raw(path: Path, allow_truncated: bool, counts: dict[str, int]) -> Iterable:
    """(schema, channel, message) of every message; a truncated file is an error unless allowed."""
    with open(path, "rb") as raw:
        f = _SizeCheckedFile(raw, path)
        magic = f.read(8)
        if magic != b"\x89MCAP0\r\n":
            raise RecordingError(f"{path}: not an MCAP file (bad magic bytes)")
        f.seek(0)
        # No record can be longer than the file: a forged length is refused before it is allocated.
        size_limit = max(path.stat().st_size, 1)
        try:
            from mcap.reader import SeekingReader
            reader = SeekingReader(f, validate_crcs=True, record_size_limit=size_limit)
            yield from reader.iter_messages(log_time_order=True)
            return
        except _PastEndOfFile as e:
            first_error = e
        except RecordingError:
            raise
        except (McapError, EOFError, ValueError, KeyError, AssertionError, OSError) as e:
            first_error = e
        # No usable summary/footer: read the records in file order and stop at the first broken one.
        f.seek(0)
        try:
            from mcap.stream_reader import StreamReader
            from mcap.records import Channel, Message, Schema
            schemas, channels, out = {}, {}, []
            try:
                for rec in StreamReader(f, skip_magic=False, validate_crcs=True,
                                        record_size_limit=size_limit).records:
                    if isinstance(rec, Schema):
                        schemas[rec.id] = rec
                    elif isinstance(rec, Channel):
                        channels[rec.id] = rec
                    elif isinstance(rec, Message):
                        ch = channels.get(rec.channel_id)
                        if ch is None:
                            raise RecordingError(f"{path}: message on unknown channel {rec.channel_id}")
                        out.append((schemas.get(ch.schema_id), ch, rec))
            except RecordingError as e:
                if not isinstance(e, _PastEndOfFile):
                    raise
                if not allow_truncated:
                    raise
                counts["truncated_file"] = counts.get("truncated_file", 0) + 1
            except Exception as e:  # the stream ends in a partial record
                if not allow_truncated:
                    raise RecordingError(f"{path}: truncated or corrupt MCAP file ({type(e).__name__}: {e}); "
                                         f"read {len(out)} complete messages before the damage") from None
                counts["truncated_file"] = counts.get("truncated_file", 0) + 1
            if not allow_truncated:
                raise RecordingError(f"{path}: MCAP file has no valid summary/footer ({first_error}); "
                                     f"it was probably cut short")
            out.sort(key=lambda m: m[2].log_time)
            yield from out
        except RecordingError:
            raise


def open_checked(path: str | Path):
    """``(raw file, size-checked view)`` of an MCAP file for the mcap reader (see ``_SizeCheckedFile``)."""
    raw = open(path, "rb")
    return raw, _SizeCheckedFile(raw, Path(path))


def read_metadata(path: str | Path) -> dict[str, str]:
    raw, f = open_checked(path)
    with raw:
        try:
            for m in make_reader(f).iter_metadata():
                if m.name == METADATA_NAME:
                    return dict(m.metadata)
        except Exception:  # noqa: BLE001 - metadata is optional; a damaged summary is reported elsewhere
            return {}
    return {}


def read_recording(path: str | Path, ring: Ring | None = None, allow_truncated: bool = False) -> Recording:
    """Read a Recording written by ``write_recording`` (or by any ROS 2 recorder using the same topics).

    ``ring`` supplies or overrides the sensor geometry (``--ring``). Errors name the file, topic and field;
    a file the mcap reader or zstd cannot decode is a ``FormatError`` (``formats.decoding``).
    """
    from .formats import decoding
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"{path}: file does not exist")
    with decoding(path):
        return _read_recording(path, ring, allow_truncated)


def _read_recording(path: Path, ring: Ring | None, allow_truncated: bool) -> Recording:
    ts = typestore()
    rejected: dict[str, int] = defaultdict(int)
    got = _Messages(path, rejected)
    expected_types = {TOPIC_ODOM: "nav_msgs/msg/Odometry", TOPIC_TRUTH: "nav_msgs/msg/Odometry",
                      TOPIC_TF_STATIC: "tf2_msgs/msg/TFMessage"}
    for schema, channel, message in _iter_raw(path, allow_truncated, rejected):
        topic = channel.topic
        m = SONAR_TOPIC_RE.match(topic)
        want = "sensor_msgs/msg/Range" if m else expected_types.get(topic)
        if want is None:
            got.unknown_topics[topic] += 1
            continue
        if schema is None or schema.name != want:
            raise RecordingError(f"{path}: topic {topic} has type {schema.name if schema else None!r}, "
                                 f"expected {want}")
        if channel.message_encoding != "cdr":
            raise RecordingError(f"{path}: topic {topic} uses message encoding {channel.message_encoding!r}, "
                                 f"expected 'cdr'")
        try:
            msg = ts.deserialize_cdr(message.data, want)
        except Exception as e:  # noqa: BLE001 - any decoding failure is a corrupt message
            raise RecordingError(f"{path}: topic {topic} message {message.sequence} (log time "
                                 f"{message.log_time} ns) does not decode as {want}: {e}") from None
        if m:
            got.add_range(int(m.group(1)), topic, message.sequence, msg)
        elif topic == TOPIC_TF_STATIC:
            got.add_tf_static(msg)
        else:
            got.add_pose(topic, message.sequence, msg)
    if not got.odom:
        raise RecordingError(f"{path}: no nav_msgs/msg/Odometry messages on {TOPIC_ODOM}")
    from .formats import order_odometry
    odom_a = np.array(got.odom)
    ot, op, _ = order_odometry(path, odom_a[:, 0], odom_a[:, 1:], rejected,
                               [f"{path}: topic {TOPIC_ODOM} message {k}" for k in range(len(odom_a))])
    odom_a = np.c_[ot, op]
    if ring is None:
        ring = _ring_from_messages(path, got.range_geometry, got.tf_geometry)
    n_sensors = max(got.readings) + 1 if got.readings else 0
    if n_sensors > len(ring):
        raise RecordingError(f"{path}: topic /sonar/{n_sensors - 1} has no sensor in ring {ring.name!r} "
                             f"({len(ring)} sensors)")
    range_t, range_sensor, range_m = _range_arrays(path, got.readings)
    truth_t = truth_pose = None
    if got.truth:
        ta = np.array(got.truth)
        _check_stream(path, TOPIC_TRUTH, ta[:, 0])
        truth_t, truth_pose = ta[:, 0], ta[:, 1:]
    metadata = _file_metadata(path, rejected)
    if got.unknown_topics:
        metadata["ignored_topics"] = dict(got.unknown_topics)
    return Recording(odom_a[:, 0], odom_a[:, 1:], range_t, range_sensor, range_m, ring, truth_t, truth_pose,
                     metadata, dict(rejected))


class _Messages:
    """What a read keeps of the decoded messages: odometry and truth rows, readings per sensor, the
    geometry from the Range fields and from /tf_static, and the count of messages on other topics."""

    def __init__(self, path: Path, rejected: dict[str, int]) -> None:
        self.path, self.rejected = path, rejected
        self.odom: list[tuple] = []
        self.truth: list[tuple] = []
        self.readings: dict[int, list[tuple[float, float]]] = defaultdict(list)
        self.range_geometry: dict[int, tuple[float, float, float, int]] = {}
        self.tf_geometry: dict[int, tuple[float, float, float]] = {}
        self.unknown_topics: dict[str, int] = defaultdict(int)

    def add_range(self, i: int, topic: str, seq: int, msg) -> None:
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        r = float(msg.range)
        geom = (float(msg.field_of_view) / 2.0, float(msg.min_range), float(msg.max_range),
                int(msg.radiation_type))
        self.range_geometry.setdefault(i, geom)
        if math.isnan(r):
            self.rejected["range_nan_invalid"] += 1       # REP 117: NaN = invalid measurement
            return
        if r == -math.inf:
            self.rejected["range_too_close"] += 1         # REP 117: -inf = object too close to measure
            return
        if r < 0:
            raise RecordingError(f"{self.path}: topic {topic} message {seq}: field range = {r} "
                                 f"is negative (REP 117 allows -inf only)")
        self.readings[i].append((t, math.nan if r == math.inf else r))

    def add_tf_static(self, msg) -> None:
        for tf in msg.transforms:
            mm = re.match(r"^sonar_(\d+)$", tf.child_frame_id)
            if mm and tf.header.frame_id.lstrip("/") == "base_link":
                q = tf.transform.rotation
                self.tf_geometry[int(mm.group(1))] = (float(tf.transform.translation.x),
                                                      float(tf.transform.translation.y),
                                                      quaternion_to_yaw(q.x, q.y, q.z, q.w))

    def add_pose(self, topic: str, seq: int, msg) -> None:
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        row = (t, float(p.x), float(p.y), quaternion_to_yaw(q.x, q.y, q.z, q.w))
        if not all(math.isfinite(v) for v in row):
            raise RecordingError(f"{self.path}: topic {topic} message {seq}: pose {row[1:]} at "
                                 f"t={row[0]} is not finite")
        (self.odom if topic == TOPIC_ODOM else self.truth).append(row)


def _range_arrays(path: Path, readings: dict[int, list[tuple[float, float]]]
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stamps, sensor indices and ranges of every sensor's readings, in (time, sensor) order."""
    rt, rs, rm = [], [], []
    for i in sorted(readings):
        a = np.array(readings[i])
        _check_stream(path, f"/sonar/{i}", a[:, 0], strict=False)
        rt.append(a[:, 0])
        rm.append(a[:, 1])
        rs.append(np.full(len(a), i))
    if not rt:
        return np.zeros(0), np.zeros(0, dtype=int), np.zeros(0)
    range_t, range_sensor, range_m = np.concatenate(rt), np.concatenate(rs), np.concatenate(rm)
    order = np.lexsort((range_sensor, range_t))
    return range_t[order], range_sensor[order], range_m[order]


def _file_metadata(path: Path, rejected: dict[str, int]) -> dict[str, Any]:
    """The recording's metadata record (its counts of rejected readings added to ``rejected``), with
    ``source`` set to the file read."""
    meta_raw = read_metadata(path) if not rejected.get("truncated_file") else {}
    metadata: dict[str, Any] = {}
    if "metadata_json" in meta_raw:
        try:
            metadata = json.loads(meta_raw["metadata_json"])
        except json.JSONDecodeError as e:
            raise RecordingError(f"{path}: metadata record {METADATA_NAME!r} field metadata_json is not "
                                 f"valid JSON: {e}") from None
        for k, v in json.loads(meta_raw.get("rejected_json", "{}")).items():
            rejected[k] += int(v)
    # The file read is the source (errors and summary.json name it); the writer's own is kept beside it.
    if metadata.get("source") not in (None, str(path)):
        metadata["written_from"] = metadata["source"]
    metadata["source"] = str(path)
    return metadata


def _check_stream(path: Path, topic: str, t: np.ndarray, strict: bool = True) -> None:
    d = np.diff(t)
    bad = np.flatnonzero(d <= 0 if strict else d < 0)
    if len(bad):
        k = int(bad[0]) + 1
        what = "duplicate" if d[k - 1] == 0 else "non-monotonic"
        raise RecordingError(f"{path}: topic {topic} message {k}: {what} timestamp {t[k]:.9f} after "
                             f"{t[k - 1]:.9f} (header stamps must increase)")


def _ring_from_messages(path: Path, range_geometry, tf_geometry) -> Ring:
    if not range_geometry:
        raise RecordingError(f"{path}: no sensor_msgs/msg/Range messages on /sonar/<i> topics, so the ring "
                             f"cannot be known; give --ring NAME|FILE")
    n = max(range_geometry) + 1
    missing = [i for i in range(n) if i not in tf_geometry]
    if missing:
        raise RecordingError(f"{path}: {TOPIC_TF_STATIC} has no base_link -> sonar_{missing[0]} transform "
                             f"(sensor poses unknown); give --ring NAME|FILE")
    sensors = []
    for i in range(n):
        if i not in range_geometry:
            raise RecordingError(f"{path}: sensor {i} has a transform but no Range messages; give --ring")
        half, rmin, rmax, rad = range_geometry[i]
        x, y, yaw = tf_geometry[i]
        try:
            sensors.append(Sensor(x, y, float(wrap_angle(yaw)), half, rmin, rmax, rad))
        except RecordingError as e:
            raise RecordingError(f"{path}: topic /sonar/{i}: {e}") from None
    name = read_metadata(path).get("ring_name", "from-file")
    return Ring(name, tuple(sensors))
