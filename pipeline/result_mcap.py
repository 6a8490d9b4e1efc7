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
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer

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


class _FastIndex(MessageIndex):
    """A MessageIndex record written with one pack of all its entries (the same bytes)."""

    def write(self, stream) -> None:
        flat = [v for rec in self.records for v in rec]
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write(struct.pack(f"<HI{len(flat)}Q", self.channel_id, 16 * len(self.records), *flat))
        stream.finish_record()


_MESSAGE_HEAD = struct.Struct("<BQHIQQ")     # opcode, record length, channel, sequence, log and publish time


def _fast_add(writer):
    """``add(channel_id, t_ns, data, sequence)``: what ``mcap.writer.Writer.add_message(channel_id,
    log_time=t_ns, data=data, publish_time=t_ns, sequence=sequence)`` does to a chunked writer (statistics,
    chunk times, message index, the record, the chunk finished past its size), with the record packed in
    one call instead of a Message object and six writes: a third of its cost, for the 140 k messages of a
    run. It reaches into the writer's private state, so it is used only if it writes the same file as
    ``add_message`` byte for byte on a probe (``_fast_add_checked``); else None."""
    try:
        st = writer._Writer__statistics
        cb = writer._Writer__chunk_builder
        size = writer._Writer__chunk_size
        finalize = writer._Writer__finalize_chunk
    except AttributeError:
        return None
    if cb is None:
        return None
    opcode = int(Opcode.MESSAGE)
    pack = _MESSAGE_HEAD.pack
    counts = st.channel_message_counts
    indices = cb.message_indices

    def add(cid: int, t_ns: int, data: bytes, sequence: int) -> None:
        if st.message_count == 0:
            st.message_start_time = t_ns
        elif t_ns < st.message_start_time:
            st.message_start_time = t_ns
        if t_ns > st.message_end_time:
            st.message_end_time = t_ns
        counts[cid] += 1
        st.message_count += 1
        if cb.num_messages == 0:
            cb.message_start_time = t_ns
        elif t_ns < cb.message_start_time:
            cb.message_start_time = t_ns
        if t_ns > cb.message_end_time:
            cb.message_end_time = t_ns
        idx = indices.get(cid)
        if idx is None:
            idx = indices[cid] = _FastIndex(channel_id=cid, records=[])
        buf = cb.record_writer._buffer
        idx.records.append((t_ns, buf.tell()))
        cb.num_messages += 1
        buf.write(pack(opcode, 22 + len(data), cid, sequence, t_ns, t_ns))
        buf.write(data)
        if buf.tell() > size:
            finalize()
    return add


def _fast_add_checked(writer):
    """``_fast_add(writer)`` if it writes what ``add_message`` writes (a probe of messages on two channels
    over several small chunks, both ways, compared byte for byte), else None."""
    import io

    def probe(fast: bool) -> bytes:
        out = io.BytesIO()
        w = Writer(out, compression=CompressionType.ZSTD, chunk_size=300)
        w.start(profile="ros2", library="probe")
        sid = w.register_schema("s", "ros2msg", b"int32 a")
        cids = [w.register_channel(f"/c{k}", "cdr", sid) for k in range(2)]
        add = _fast_add(w) if fast else None
        if fast and add is None:
            return b""
        for n in range(40):
            t, data, cid = 1_000 + 7 * n - (n % 3) * 5, bytes(range(n % 17 + 1)), cids[n % 2]
            if fast:
                add(cid, t, data, n // 2)
            else:
                w.add_message(cid, log_time=t, data=data, publish_time=t, sequence=n // 2)
        w.finish()
        return out.getvalue()

    try:
        same = probe(True) == probe(False)
    except Exception:           # noqa: BLE001 - any surprise in the private state: the public path
        same = False
    return _fast_add(writer) if same else None


class _Patched:
    """CDR bytes of one kind of message whose layout does not change from one message to the next (fixed
    frame ids, fixed-width fields): one message serialised by rosbags, then only the fields that change
    packed in at their offsets. ``make(*args)`` builds the message, ``fields(*args)`` lists the changing
    fields as (struct format, values); each field's offsets are found by serialising ``sentinel`` args
    (distinctive values) and searching for them. Used only if it gives what ``serialize_cdr`` gives on
    every one of ``checks`` (args); else ``encode`` serialises every message."""

    def __init__(self, ts, msgtype: str, make, fields, sentinel: tuple, checks: list[tuple]) -> None:
        self.ts, self.msgtype, self.make, self.fields = ts, msgtype, make, fields
        tpl = bytes(ts.serialize_cdr(make(*sentinel), msgtype))
        self.template = tpl
        self.slots = _slots(tpl, fields(*sentinel))
        self.ok = False
        if tpl[:2] == b"\x00\x01" and all(offs for _, offs in self.slots):       # little-endian CDR
            self.ok = True
            self.ok = all(self.encode(*a) == bytes(ts.serialize_cdr(make(*a), msgtype)) for a in checks)

    def encode(self, *args) -> bytes:
        if not self.ok:
            return bytes(self.ts.serialize_cdr(self.make(*args), self.msgtype))
        return bytes(_patched(self.template, self.slots, self.fields(*args)))


class _PathBytes:
    """CDR bytes of a nav_msgs/msg/Path of PoseStamped in one frame: the path's head (header) and its
    elements serialised once by rosbags (the first element and a later one: the first may carry
    alignment padding that the later ones, a multiple of 8 bytes long, do not), then per pose a copy of
    the element with its stamp and pose packed in (``_Patched``'s slots), all joined. Used only if paths of
    one to four seeded poses come out as ``serialize_cdr`` gives them; else ``encode`` serialises."""

    def __init__(self, ts, header, t0_ns: int, frame: str) -> None:
        T = ts.types
        self.ts = ts
        self.head_msg = lambda poses: T["nav_msgs/msg/Path"](header=header(t0_ns, frame), poses=poses)
        self.pose = lambda t_ns, x, y, yaw: T["geometry_msgs/msg/PoseStamped"](header=header(t_ns, frame),
                                                                               pose=_pose_msg(T, x, y, yaw))
        sent = (1_234_567_891_987_654_321, 101.125, -202.0625, 0.3125)
        one, two = self._rosbags([sent]), self._rosbags([sent, sent])
        diff = [k for k in range(len(one)) if one[k] != two[k]]
        p = diff[0] if diff else -1
        self.ok = (p >= 4 and p % 4 == 0 and one[p:p + 4] == struct.pack("<I", 1)
                   and two[:len(one)] == one[:p] + struct.pack("<I", 2) + one[p + 4:]
                   and (len(two) - len(one)) % 8 == 0)
        if self.ok:
            self.head, self.first, self.rest = one[:p], one[p + 4:], two[len(one):]
            fields = [_stamp(sent[0])] + _xyq(*sent[1:])
            self.slots_first, self.slots_rest = _slots(self.first, fields), _slots(self.rest, fields)
            self.ok = all(offs for _, offs in self.slots_first + self.slots_rest)
        if self.ok:
            probe = _probes(3, 4)
            self.ok = all(self._encode(probe[:n]) == self._rosbags(probe[:n]) for n in range(1, 5))

    def _rosbags(self, items) -> bytes:
        return bytes(self.ts.serialize_cdr(self.head_msg([self.pose(*a) for a in items]), "nav_msgs/msg/Path"))

    def _encode(self, items) -> bytes:
        parts = [self.head, struct.pack("<I", len(items))]
        for n, (t_ns, x, y, yaw) in enumerate(items):
            parts.append(_patched(self.rest if n else self.first, self.slots_rest if n else self.slots_first,
                                  [_stamp(t_ns)] + _xyq(x, y, yaw)))
        return b"".join(parts)

    def encode(self, items) -> bytes:
        """``items``: (t_ns, x, y, yaw) of each pose."""
        return self._encode(items) if (self.ok and len(items)) else self._rosbags(items)


class _CloudBytes:
    """CDR bytes of the echo clouds (``_cloud``) of one frame: the message's bytes before the point data
    and after it serialised once by rosbags, the stamp, width, row step and data length packed in, the
    float32 points appended as they are. Used only if clouds of 1 to 100 seeded points come out as
    ``serialize_cdr`` gives them; else ``encode`` serialises."""

    def __init__(self, ts, header, frame: str) -> None:
        self.ts, self.header, self.frame = ts, header, frame
        sent = 1_234_567_891_987_654_321
        one = self._rosbags(sent, np.array([[1.5, 2.5]]))
        two = self._rosbags(sent, np.array([[1.5, 2.5], [3.5, 4.5]]))
        n_pre = len(one) - 1 - 12                    # the 12 data bytes of one point, then is_dense
        self.ok = len(two) == len(one) + 12 and n_pre > 8 and one[n_pre + 12:] == two[n_pre + 24:]
        if self.ok:
            self.prefix, self.suffix = one[:n_pre], one[n_pre + 12:]
            pre2 = two[:n_pre]
            changed = sorted({k - k % 4 for k in range(n_pre) if self.prefix[k] != pre2[k]})
            width = [k for k in changed if self.prefix[k:k + 4] == struct.pack("<I", 1)
                     and pre2[k:k + 4] == struct.pack("<I", 2)]
            twelve = [k for k in changed if self.prefix[k:k + 4] == struct.pack("<I", 12)
                      and pre2[k:k + 4] == struct.pack("<I", 24)]
            self.stamp = _slots(self.prefix, [_stamp(sent)])[0][1]
            self.ok = (len(width) == 1 and len(twelve) == 2 and twelve[-1] == n_pre - 4 and bool(self.stamp)
                       and len(changed) == 3)
            if self.ok:
                self.width_at, self.sizes_at = width[0], twelve
        if self.ok:
            rng = np.random.default_rng(2)
            self.ok = all(self._check(rng, n) for n in (1, 2, 3, 7, 100))

    def _check(self, rng, n: int) -> bool:
        t_ns, xy = int(rng.integers(0, 2 * 10 ** 18)), rng.normal(0.0, 20.0, (n, 2))
        return self.encode(t_ns, xy) == self._rosbags(t_ns, xy)

    def _rosbags(self, t_ns: int, xy: np.ndarray) -> bytes:
        T = self.ts.types
        return bytes(self.ts.serialize_cdr(_cloud(T, self.header(t_ns, self.frame), xy), "sensor_msgs/msg/PointCloud2"))

    def encode(self, t_ns: int, xy: np.ndarray) -> bytes:
        if not self.ok:
            return self._rosbags(t_ns, xy)
        pts = np.zeros((len(xy), 3), dtype="<f4")
        pts[:, :2] = xy
        buf = bytearray(self.prefix)
        sec, nsec = _stamp(t_ns)[1]
        for off in self.stamp:
            struct.pack_into("<iI", buf, off, sec, nsec)
        struct.pack_into("<I", buf, self.width_at, len(xy))
        for off in self.sizes_at:
            struct.pack_into("<I", buf, off, 12 * len(xy))
        return bytes(buf) + pts.tobytes() + self.suffix


def _patched(template: bytes, slots: list, fields) -> bytearray:
    """A copy of ``template`` with each field's values (``fields``: (format, values), in ``slots``' order) packed
    at its offsets (``slots``, from ``_slots``)."""
    buf = bytearray(template)
    for (st, offs), (_, vals) in zip(slots, fields):
        for off in offs:
            st.pack_into(buf, off, *vals)
    return buf


def _slots(template: bytes, fields) -> list:
    """[(struct, offsets in ``template`` where the field's packed value occurs)] for (format, values) fields."""
    out = []
    for fmt, vals in fields:
        pat = struct.pack(fmt, *vals)
        out.append((struct.Struct(fmt), [k for k in range(len(template) - len(pat) + 1)
                                         if template[k:k + len(pat)] == pat]))
    return out


def _probes(n_values: int, n: int = 3) -> list[tuple]:
    """``n`` seeded (t_ns, n_values floats) argument tuples to check a ``_Patched`` layout on."""
    rng = np.random.default_rng(1)
    return [(int(rng.integers(0, 2 * 10 ** 18)), *(float(v) for v in rng.normal(0.0, 50.0, n_values)))
            for _ in range(n)]


def _stamp(t_ns: int) -> tuple[str, tuple[int, int]]:
    return "<iI", (t_ns // 1_000_000_000, t_ns % 1_000_000_000)


def _xyq(x: float, y: float, yaw: float) -> list[tuple[str, tuple]]:
    """The changing fields of a planar pose or transform: x, y and the quaternion's z, w (as
    ``yaw_to_quaternion``)."""
    _, _, qz, qw = yaw_to_quaternion(yaw)
    return [("<d", (float(x),)), ("<d", (float(y),)), ("<d", (qz,)), ("<d", (qw,))]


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
        put = _putter(w)
        _write_latched(w, put, rec, t, poses, grid, occupied_prob, free_prob, t0_ns)
        _write_timeline(w, put, rec, t, poses, pose_rate_hz)
        w.finish()


def _putter(w: "_RosMcapWriter"):
    """``put(topic, data, t_ns)``: ``_write_bytes`` through ``_fast_add`` where that writes the same file."""
    add = _fast_add_checked(w.w)
    if add is None:
        return lambda topic, data, t_ns: _write_bytes(w, topic, data, t_ns)
    channels, sequence = w.channels, w.sequence

    def put(topic: str, data: bytes, t_ns: int) -> None:
        cid = channels[topic]
        add(cid, t_ns, data, sequence[cid])
        sequence[cid] += 1
    return put


def _serialized(w: "_RosMcapWriter", msg) -> bytes:
    return bytes(w.ts.serialize_cdr(msg, msg.__msgtype__))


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


def _write_latched(w: "_RosMcapWriter", put, rec: Recording, t: np.ndarray, poses: np.ndarray, grid: Any,
                   occupied_prob: float, free_prob: float, t0_ns: int) -> None:
    """The messages written once, at the first pose stamp: map, grid, paths, sensor transforms. ``put``:
    as ``_putter``."""
    T = typestore().types
    header, _, transform, _ = _msg_builders()
    occ = grid.thresholded(occupied_prob, free_prob)
    ny, nx = occ.shape
    ox, oy = (float(v) for v in grid.origin_xy)
    c = float(grid.cell_size_m)
    put("/map", _serialized(w, occupancy_grid_msg(occ, grid.origin_xy, c, t0_ns)), t0_ns)
    prob = grid.probability().astype("<f4")
    field = T["foxglove_msgs/msg/PackedElementField"](name="occupancy_probability", offset=0, type=7)
    put("/map_grid", _serialized(w, T["foxglove_msgs/msg/Grid"](
        timestamp=header(t0_ns, "").stamp, frame_id="map", pose=_pose_msg(T, ox, oy, 0.0),
        column_count=nx, cell_size=T["foxglove_msgs/msg/Vector2"](x=c, y=c), row_stride=4 * nx,
        cell_stride=4, fields=[field], data=np.frombuffer(prob.tobytes(), dtype=np.uint8))), t0_ns)
    stamps = [_stamp_ns(ti) for ti in t]
    for topic, frame, traj in (("/trajectory", "map", poses), ("/odometry_path", "odom", rec.odom_pose)):
        path = _PathBytes(w.ts, header, t0_ns, frame)
        put(topic, path.encode([(tn, *p) for tn, p in zip(stamps, traj.tolist())]), t0_ns)
    put("/tf_static", _serialized(w, T["tf2_msgs/msg/TFMessage"](transforms=[
        transform(t0_ns, "base_link", f"sonar_{i}", s.x_m, s.y_m, s.yaw_rad)
        for i, s in enumerate(rec.ring.sensors)])), t0_ns)


def _write_timeline(w: "_RosMcapWriter", put, rec: Recording, t: np.ndarray, poses: np.ndarray,
                    pose_rate_hz: float) -> None:
    """The messages over time, in time order: TF and pose (decimated to ``pose_rate_hz``), the echo
    points since the previous pose (raw and corrected), each reading. ``put``: as ``_putter``."""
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
    tf_bytes = _Patched(
        w.ts, "tf2_msgs/msg/TFMessage",
        lambda t_ns, *v: T["tf2_msgs/msg/TFMessage"](transforms=[transform(t_ns, "map", "odom", *v[:3]),
                                                                 transform(t_ns, "odom", "base_link", *v[3:])]),
        lambda t_ns, *v: [_stamp(t_ns)] + _xyq(*v[:3]) + _xyq(*v[3:]),
        (1_234_567_891_987_654_321, 101.125, -202.0625, 0.3125, 303.1875, -404.25, -1.3125), _probes(6))
    pose_bytes = _Patched(
        w.ts, "geometry_msgs/msg/PoseStamped",
        lambda t_ns, *v: T["geometry_msgs/msg/PoseStamped"](header=header(t_ns, "map"), pose=_pose_msg(T, *v)),
        lambda t_ns, *v: [_stamp(t_ns)] + _xyq(*v),
        (1_234_567_891_987_654_321, 101.125, -202.0625, 0.3125), _probes(3))
    correction_l, odom_l, poses_l = correction.tolist(), odom_at_t.tolist(), poses.tolist()
    cloud_raw, cloud_cor = _CloudBytes(w.ts, header, "odom"), _CloudBytes(w.ts, header, "map")
    for t_ns, kind, k in events:
        if kind == 0:
            put("/tf", tf_bytes.encode(t_ns, *correction_l[k], *odom_l[k]), t_ns)
            put("/pose", pose_bytes.encode(t_ns, *poses_l[k]), t_ns)
            # echo points since the previous pose message, one cloud each
            # the last cloud also takes the readings after the last pose stamp
            hi = (len(range_ns) if k == keep[-1] else
                  int(np.searchsorted(range_ns, t_ns, side="right")))
            idx = np.flatnonzero(ok[last_cloud_k:hi]) + last_cloud_k
            if len(idx):
                put("/sonar/points_raw", cloud_raw.encode(t_ns, end_raw[idx]), t_ns)
                put("/sonar/points_corrected", cloud_cor.encode(t_ns, end_cor[idx]), t_ns)
            last_cloud_k = max(last_cloud_k, hi)
        else:
            i = sensor_of[k]
            put(topics[i], range_bytes[i].encode(t_ns, range_of[k]), t_ns)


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
