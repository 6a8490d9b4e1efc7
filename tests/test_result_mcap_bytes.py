"""result.mcap's Range messages are patched into a template (pipeline/result_mcap._RangeBytes) instead of being
serialised one by one: the bytes must be exactly what rosbags' serialize_cdr gives."""
from __future__ import annotations

import math

import numpy as np

from sonarslam.pipeline.mcap_io import _msg_builders, typestore
from sonarslam.pipeline.rings import ring_from_name
from sonarslam.pipeline.result_mcap import _RangeBytes


def test_range_bytes_equal_serialize_cdr():
    ts = typestore()
    _, _, _, range_msg = _msg_builders()
    ring = ring_from_name("pioneer-front8")
    rng = np.random.default_rng(0)
    for i, sensor in enumerate(ring.sensors[:3]):
        rb = _RangeBytes(ts, range_msg, f"sonar_{i}", sensor)
        assert rb.ok
        for t_ns in (0, 999_999_999, 1_000_000_000, 1_700_000_123_456_789, int(rng.integers(0, 2**40))):
            for r in (0.0, 0.1234567891, 4.999, math.inf, float(rng.uniform(0, 6))):
                ref = bytes(ts.serialize_cdr(range_msg(t_ns, f"sonar_{i}", sensor, r), "sensor_msgs/msg/Range"))
                assert rb.encode(t_ns, r) == ref


def _path_ref(ts, header, t0_ns, frame, items):
    from sonarslam.pipeline.result_mcap import _pose_msg
    T = ts.types
    return bytes(ts.serialize_cdr(T["nav_msgs/msg/Path"](header=header(t0_ns, frame), poses=[
        T["geometry_msgs/msg/PoseStamped"](header=header(t, frame), pose=_pose_msg(T, x, y, yaw))
        for t, x, y, yaw in items]), "nav_msgs/msg/Path"))


def test_path_bytes_equal_serialize_cdr():
    """The trajectory paths are joined element templates: byte for byte rosbags' Path, for frame names
    whose first element carries alignment padding ("map") and whose does not ("odom"), 1 to 50 poses."""
    from sonarslam.pipeline.result_mcap import _PathBytes
    ts = typestore()
    header = _msg_builders()[0]
    rng = np.random.default_rng(1)
    for frame in ("map", "odom", "a", "base_link"):
        for t0_ns in (0, 1_700_000_123_456_789):
            pb = _PathBytes(ts, header, t0_ns, frame)
            assert pb.ok, frame
            for n in (1, 2, 7, 50):
                items = [(int(rng.integers(0, 2 ** 40)), *(float(v) for v in rng.normal(0.0, 30.0, 2)),
                          float(rng.uniform(-np.pi, np.pi))) for _ in range(n)]
                assert pb.encode(items) == _path_ref(ts, header, t0_ns, frame, items)
            assert pb.encode([]) == _path_ref(ts, header, t0_ns, frame, [])


def test_tf_and_pose_templates_equal_serialize_cdr():
    """/tf (two transforms) and /pose messages from ``_Patched`` templates, as result_mcap builds them."""
    from sonarslam.pipeline.result_mcap import _Patched, _pose_msg, _probes, _stamp, _xyq
    ts = typestore()
    T = ts.types
    header, _, transform, _ = _msg_builders()
    tf = lambda t_ns, *v: T["tf2_msgs/msg/TFMessage"](transforms=[transform(t_ns, "map", "odom", *v[:3]),
                                                                  transform(t_ns, "odom", "base_link", *v[3:])])
    pose = lambda t_ns, *v: T["geometry_msgs/msg/PoseStamped"](header=header(t_ns, "map"), pose=_pose_msg(T, *v))
    pt = _Patched(ts, "tf2_msgs/msg/TFMessage", tf, lambda t_ns, *v: [_stamp(t_ns)] + _xyq(*v[:3]) + _xyq(*v[3:]),
                  (1_234_567_891_987_654_321, 101.125, -202.0625, 0.3125, 303.1875, -404.25, -1.3125), _probes(6))
    pp = _Patched(ts, "geometry_msgs/msg/PoseStamped", pose, lambda t_ns, *v: [_stamp(t_ns)] + _xyq(*v),
                  (1_234_567_891_987_654_321, 101.125, -202.0625, 0.3125), _probes(3))
    assert pt.ok and pp.ok
    rng = np.random.default_rng(2)
    for _ in range(200):
        t_ns = int(rng.integers(0, 2 * 10 ** 18))
        v = [float(x) for x in rng.normal(0.0, 20.0, 6)] + [0.0, -0.0]
        assert pt.encode(t_ns, *v[:6]) == bytes(ts.serialize_cdr(tf(t_ns, *v[:6]), "tf2_msgs/msg/TFMessage"))
        assert pp.encode(t_ns, *v[6:8], v[2]) == bytes(ts.serialize_cdr(pose(t_ns, *v[6:8], v[2]),
                                                                        "geometry_msgs/msg/PoseStamped"))
    # a layout the template cannot hold (a frame id that changes) falls back to serialising
    bad = _Patched(ts, "geometry_msgs/msg/PoseStamped",
                   lambda t_ns, *v: T["geometry_msgs/msg/PoseStamped"](header=header(t_ns, "f" * (t_ns % 5)),
                                                                       pose=_pose_msg(T, *v)),
                   lambda t_ns, *v: [_stamp(t_ns)] + _xyq(*v), (1_234_567_891_987_654_321, 1.5, 2.5, 0.5),
                   _probes(3))
    assert not bad.ok
    assert bad.encode(7, 1.0, 2.0, 3.0) == bytes(ts.serialize_cdr(
        T["geometry_msgs/msg/PoseStamped"](header=header(7, "ff"), pose=_pose_msg(T, 1.0, 2.0, 3.0)),
        "geometry_msgs/msg/PoseStamped"))


def test_fast_message_path_writes_what_add_message_writes():
    """``_fast_add`` (records packed straight into the chunk) against mcap's ``Writer.add_message``: the
    same file, byte for byte, over many chunks, channels, out-of-order stamps and empty payloads; and it
    is in use with the installed mcap."""
    import io

    from mcap.writer import CompressionType, Writer

    from sonarslam.pipeline.result_mcap import _fast_add, _fast_add_checked

    def write(fast: bool) -> bytes:
        out = io.BytesIO()
        w = Writer(out, compression=CompressionType.ZSTD, chunk_size=4096)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("s", "ros2msg", b"int32 a")
        cids = [w.register_channel(f"/c{k}", "cdr", sid) for k in range(5)]
        add = _fast_add(w) if fast else None
        rng = np.random.default_rng(3)
        for n in range(3000):
            t, cid = int(rng.integers(0, 10 ** 12)), cids[int(rng.integers(0, 5))]
            data = bytes(rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8))
            if fast:
                add(cid, t, data, n)
            else:
                w.add_message(cid, log_time=t, data=data, publish_time=t, sequence=n)
        w.finish()
        return out.getvalue()

    assert write(True) == write(False)
    started = Writer(io.BytesIO(), compression=CompressionType.ZSTD)
    started.start(profile="ros2", library="test")
    assert _fast_add_checked(started) is not None          # result.mcap takes the fast path
    unchunked = Writer(io.BytesIO(), use_chunking=False)   # records straight to the stream: not handled
    assert _fast_add(unchunked) is None and _fast_add_checked(unchunked) is None


def test_cloud_bytes_equal_serialize_cdr():
    """The echo clouds from their template: byte for byte rosbags' PointCloud2, 1 to 500 points, both frames."""
    from sonarslam.pipeline.result_mcap import _cloud, _CloudBytes
    ts = typestore()
    header = _msg_builders()[0]
    rng = np.random.default_rng(4)
    for frame in ("odom", "map"):
        cb = _CloudBytes(ts, header, frame)
        assert cb.ok
        for n in (1, 2, 5, 64, 500):
            t_ns = int(rng.integers(0, 2 * 10 ** 18))
            xy = rng.normal(0.0, 30.0, (n, 2))
            ref = bytes(ts.serialize_cdr(_cloud(ts.types, header(t_ns, frame), xy), "sensor_msgs/msg/PointCloud2"))
            assert cb.encode(t_ns, xy) == ref
