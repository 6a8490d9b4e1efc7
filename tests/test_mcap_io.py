"""The native Recording file: round trip field by field, REP 117, and every kind of bad file."""
import math

import numpy as np
import pytest
from mcap.reader import make_reader

from sonarslam.pipeline.mcap_io import (_msg_builders, _RosMcapWriter, read_recording, typestore,
                                        write_recording)
from sonarslam.pipeline.recording import RecordingError
from sonarslam.pipeline.rings import ring_from_name


def test_round_trip_field_by_field(tmp_path, small_recording):
    rec = small_recording
    p = tmp_path / "run.mcap"
    write_recording(rec, p)
    back = read_recording(p)
    np.testing.assert_allclose(back.odom_t, rec.odom_t, rtol=0, atol=1e-9)      # ns stamps
    np.testing.assert_allclose(back.odom_pose, rec.odom_pose, atol=1e-12)
    np.testing.assert_allclose(back.range_t, rec.range_t, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(back.range_sensor, rec.range_sensor)
    np.testing.assert_array_equal(np.isnan(back.range_m), np.isnan(rec.range_m))  # no echo survives
    ok = ~np.isnan(rec.range_m)
    np.testing.assert_allclose(back.range_m[ok], rec.range_m[ok], rtol=1e-6)    # float32 on the wire
    np.testing.assert_allclose(back.truth_t, rec.truth_t, atol=1e-9)
    np.testing.assert_allclose(back.truth_pose, rec.truth_pose, atol=1e-12)
    assert back.ring.name == rec.ring.name
    for a, b in zip(back.ring.sensors, rec.ring.sensors):
        assert (a.x_m, a.y_m, a.radiation_type) == (b.x_m, b.y_m, b.radiation_type)
        assert a.yaw_rad == pytest.approx(b.yaw_rad, abs=1e-12)
        assert a.beam_half_angle_rad == pytest.approx(b.beam_half_angle_rad, rel=1e-6)
        assert a.min_range_m == pytest.approx(b.min_range_m, rel=1e-6)
        assert a.max_range_m == pytest.approx(b.max_range_m, rel=1e-6)
    assert back.metadata["world"] == rec.metadata["world"]
    assert back.rejected == rec.rejected


def test_file_is_what_a_ros2_recorder_writes(tmp_path, small_recording):
    p = tmp_path / "run.mcap"
    write_recording(small_recording, p)
    with open(p, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        encodings = {c.message_encoding for c in summary.channels.values()}
        assert r.get_header().profile == "ros2"
    assert topics["/odom"] == "nav_msgs/msg/Odometry"
    assert topics["/ground_truth"] == "nav_msgs/msg/Odometry"
    assert topics["/tf_static"] == "tf2_msgs/msg/TFMessage"
    assert all(topics[f"/sonar/{i}"] == "sensor_msgs/msg/Range" for i in range(5))
    assert encodings == {"cdr"}
    # Decodes with the independent mcap-ros2-support decoder too, frame ids as a robot names them.
    from mcap_ros2.decoder import DecoderFactory
    with open(p, "rb") as f:
        frames = {}
        for _s, ch, _m, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            if ch.topic.startswith("/sonar/"):
                frames[ch.topic] = msg.header.frame_id
            if ch.topic == "/tf_static":
                assert [t.child_frame_id for t in msg.transforms] == [f"sonar_{i}" for i in range(5)]
                assert {t.header.frame_id for t in msg.transforms} == {"base_link"}
    assert frames == {f"/sonar/{i}": f"sonar_{i}" for i in range(5)}


def _write_raw(path, odom_stamps=(0.0, 0.1, 0.2), ranges=((0.05, 0, 1.0),), with_tf=True,
               odom_type="nav_msgs/msg/Odometry"):
    """A hand-built file: odometry at the given stamps, (t, sensor, range) readings."""
    header, odometry, transform, range_msg = _msg_builders()
    T = typestore().types
    ring = ring_from_name("udacity8")
    with open(path, "wb") as f:
        w = _RosMcapWriter(f)
        if with_tf:
            w.channel("/tf_static", "tf2_msgs/msg/TFMessage", latched=True)
            w.write("/tf_static", T["tf2_msgs/msg/TFMessage"](transforms=[
                transform(0, "base_link", f"sonar_{i}", s.x_m, s.y_m, s.yaw_rad)
                for i, s in enumerate(ring.sensors)]), 0)
        w.channel("/odom", odom_type)
        for k, t in enumerate(odom_stamps):
            ns = int(t * 1e9)
            if odom_type == "nav_msgs/msg/Odometry":
                msg = odometry(ns, "odom", "base_link", 0.1 * k, 0.0, 0.0)
            else:
                msg = T[odom_type](data="hello")
            w.w.add_message(w.channels["/odom"], log_time=int(k * 1e8), data=bytes(
                typestore().serialize_cdr(msg, odom_type)), publish_time=int(k * 1e8))
        for t, i, r in ranges:
            w.channel(f"/sonar/{i}", "sensor_msgs/msg/Range")
            w.write(f"/sonar/{i}", range_msg(int(t * 1e9), f"sonar_{i}", ring.sensors[i], r), int(t * 1e9))
        w.finish()
    return ring


def test_rep117_values_are_read_and_counted(tmp_path):
    p = tmp_path / "r.mcap"
    _write_raw(p, ranges=[(0.01, 0, 1.0), (0.02, 0, math.inf), (0.03, 0, -math.inf), (0.04, 0, math.nan),
                          (0.05, 1, 2.0)])
    rec = read_recording(p)
    assert rec.n_readings == 3                      # 1.0, +inf (kept as no echo), 2.0
    assert np.isnan(rec.range_m[1])
    assert rec.rejected["range_too_close"] == 1    # -inf
    assert rec.rejected["range_nan_invalid"] == 1  # NaN


def test_missing_file(tmp_path):
    with pytest.raises(RecordingError, match="does not exist"):
        read_recording(tmp_path / "nope.mcap")


def test_not_mcap(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"hello world, not an mcap")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        read_recording(p)


def test_truncated_file(tmp_path, small_recording):
    p = tmp_path / "run.mcap"
    write_recording(small_recording, p)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError, match="truncated|cut short"):
        read_recording(p)
    # allowed: what is complete is read
    part = read_recording(p, allow_truncated=True)
    assert 0 < len(part.odom_t) <= len(small_recording.odom_t)


def test_corrupt_file(tmp_path, small_recording):
    p = tmp_path / "run.mcap"
    write_recording(small_recording, p)
    with open(p, "rb") as f:   # damage the middle of the first chunk (the compressed messages)
        ci = make_reader(f).get_summary().chunk_indexes[0]
    data = bytearray(p.read_bytes())
    mid = ci.chunk_start_offset + ci.chunk_length // 2
    data[mid:mid + 64] = b"\xff" * 64
    p.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match=str(p)):
        read_recording(p)


def test_non_monotonic_odometry(tmp_path):
    p = tmp_path / "r.mcap"
    _write_raw(p, odom_stamps=(0.0, 0.2, 0.1))
    # One of three samples behind an earlier stamp is too many to reorder (formats.order_odometry).
    with pytest.raises(RecordingError, match=r"/odom message 2: odometry time 0\.100000 goes backwards"):
        read_recording(p)


def test_duplicate_odometry_stamp(tmp_path):
    # The rule shared by every reader (formats.order_odometry): the first sample of a stamp is kept, the
    # repeat is counted.
    p = tmp_path / "r.mcap"
    _write_raw(p, odom_stamps=(0.0, 0.1, 0.1))
    rec = read_recording(p)
    assert list(rec.odom_t) == [0.0, 0.1]
    assert rec.rejected.get("odom_repeated_record", 0) + rec.rejected.get("odom_repeated_stamp", 0) == 1


def test_negative_range(tmp_path):
    p = tmp_path / "r.mcap"
    _write_raw(p, ranges=[(0.01, 0, -0.5)])
    with pytest.raises(RecordingError, match=r"/sonar/0 .*range = -0.5 is negative"):
        read_recording(p)


def test_wrong_message_type(tmp_path):
    p = tmp_path / "r.mcap"
    _write_raw(p, odom_type="std_msgs/msg/String")
    with pytest.raises(RecordingError, match=r"topic /odom has type 'std_msgs/msg/String'"):
        read_recording(p)


def test_missing_geometry_needs_ring(tmp_path):
    p = tmp_path / "r.mcap"
    ring = _write_raw(p, with_tf=False)
    with pytest.raises(RecordingError, match="give --ring"):
        read_recording(p)
    rec = read_recording(p, ring=ring)
    assert rec.ring.name == "udacity8"


def test_write_is_atomic(tmp_path, small_recording, monkeypatch):
    p = tmp_path / "run.mcap"
    import sonarslam.pipeline.mcap_io as m

    def boom(*a, **k):
        raise RuntimeError("disk full")
    monkeypatch.setattr(m._RosMcapWriter, "finish", boom)
    with pytest.raises(RuntimeError):
        write_recording(small_recording, p)
    assert list(tmp_path.iterdir()) == []   # no half file, no temp left behind
