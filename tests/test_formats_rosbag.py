"""ROS 1 bags, rosbag2 / generic ROS 2 MCAP: real datasets, hand-made files, and broken ones."""
import math
import numpy as np
import pytest

from conftest import dataset_path
from sonarslam.pipeline.formats import FormatError, rosbag
from sonarslam.pipeline.mcap_io import _msg_builders, _RosMcapWriter, typestore, write_recording
from sonarslam.pipeline.readers import detect_format, load_recording
from sonarslam.pipeline.rings import ring_from_name


def _generic_mcap(path, odom_rows, range_rows, static=True, odom_topic="/wheel_odom", tf_odom=False):
    """A ROS 2 MCAP as another robot would record it: Range topics /us/left and /us/right in frames
    us_left / us_right, mounted through a chain base_link -> mount -> us_*; odometry on /wheel_odom
    (or only as TF odom -> base_link)."""
    header, odometry, transform, range_msg = _msg_builders()
    T = typestore().types
    from sonarslam.pipeline.recording import Sensor
    with open(path, "wb") as f:
        w = _RosMcapWriter(f)
        w.channel("/tf_static", "tf2_msgs/msg/TFMessage", latched=True)
        if static:
            tfs = [transform(0, "base_link", "mount", 0.1, 0.0, 0.0),
                   transform(0, "mount", "us_left", 0.0, 0.05, math.pi / 2),
                   transform(0, "mount", "us_right", 0.0, -0.05, -math.pi / 2)]
            w.write("/tf_static", T["tf2_msgs/msg/TFMessage"](transforms=tfs), 0)
        if tf_odom:
            w.channel("/tf", "tf2_msgs/msg/TFMessage")
        else:
            w.channel(odom_topic, "nav_msgs/msg/Odometry")
        w.channel("/us/left", "sensor_msgs/msg/Range")
        w.channel("/us/right", "sensor_msgs/msg/Range")
        s = Sensor(0, 0, 0, 0.2, 0.02, 4.0)
        events = [(t, 0, row) for t, *row in odom_rows] + [(t, 1, row) for t, *row in range_rows]
        for t, kind, row in sorted(events, key=lambda e: (e[0], e[1])):
            tn = int(round(t * 1e9))
            if kind == 0 and tf_odom:
                w.write("/tf", T["tf2_msgs/msg/TFMessage"](transforms=[transform(tn, "odom", "base_link", *row)]), tn)
            elif kind == 0:
                w.write(odom_topic, odometry(tn, "odom", "base_link", *row), tn)
            else:
                side, r = row
                w.write(f"/us/{side}", range_msg(tn, f"us_{side}", s, r), tn)
        w.finish()


ODOM = [(1.0, 0.0, 0.0, 0.0), (1.1, 0.01, 0.0, 0.0), (1.2, 0.02, 0.0, 0.01)]
RANGES = [(1.0, "left", 1.5), (1.05, "right", math.inf), (1.1, "left", -math.inf), (1.15, "right", math.nan),
          (1.2, "left", 2.0)]


def test_generic_ros2_mcap_with_tf_chain(tmp_path):
    p = tmp_path / "robot.mcap"
    _generic_mcap(p, ODOM, RANGES)
    assert detect_format(p) == "mcap"
    rec = load_recording(p)          # no /sonar/<i> layout: the mcap entry falls back to the ROS reader
    assert rec.metadata["odometry_from"] == "topic /wheel_odom"
    np.testing.assert_allclose(rec.odom_t, [1.0, 1.1, 1.2])
    # Sensors sorted by topic name: 0 = /us/left, 1 = /us/right. Chain base_link -> mount (0.1, 0, 0)
    # -> us_left (0, 0.05, +90 deg) gives (0.1, 0.05, +90 deg); us_right (0.1, -0.05, -90 deg).
    left, right = rec.ring.sensors
    assert (left.x_m, left.y_m) == pytest.approx((0.1, 0.05))
    assert left.yaw_rad == pytest.approx(math.pi / 2)
    assert (right.x_m, right.y_m, right.yaw_rad) == pytest.approx((0.1, -0.05, -math.pi / 2))
    assert left.beam_half_angle_rad == pytest.approx(0.2, rel=1e-6)
    assert left.max_range_m == pytest.approx(4.0)
    # REP 117: +inf -> no echo kept as NaN; -inf and NaN refused and counted.
    np.testing.assert_allclose(rec.range_t, [1.0, 1.05, 1.2])
    np.testing.assert_array_equal(rec.range_sensor, [0, 1, 0])
    np.testing.assert_allclose(rec.range_m, [1.5, np.nan, 2.0], rtol=1e-6)
    assert rec.rejected == {"range_too_close": 1, "range_nan_invalid": 1}


def test_odometry_from_tf_when_no_odometry_topic(tmp_path):
    p = tmp_path / "tf.mcap"
    _generic_mcap(p, ODOM, RANGES, tf_odom=True)
    rec = load_recording(p)
    assert rec.metadata["odometry_from"] == "tf /tf odom -> base_link"
    np.testing.assert_allclose(rec.odom_pose, [[0, 0, 0], [0.01, 0, 0], [0.02, 0, 0.01]], atol=1e-12)


def test_round_trip_native_writer_through_generic_reader(tmp_path, small_recording):
    p = tmp_path / "native.mcap"
    write_recording(small_recording, p)
    back = rosbag.read(p, range_topics=[f"/sonar/{i}" for i in range(5)], base_frame="base_link")
    np.testing.assert_allclose(back.odom_t, small_recording.odom_t, atol=1e-9)
    np.testing.assert_allclose(back.odom_pose, small_recording.odom_pose, atol=1e-12)
    np.testing.assert_array_equal(back.range_sensor, small_recording.range_sensor)
    np.testing.assert_allclose(back.range_m, small_recording.range_m, rtol=1e-6, equal_nan=True)
    np.testing.assert_allclose(back.ring.poses(), small_recording.ring.poses(), atol=1e-12)


def test_missing_tf_asks_for_a_ring(tmp_path):
    p = tmp_path / "notf.mcap"
    _generic_mcap(p, ODOM, RANGES, static=False)
    with pytest.raises(FormatError, match=r"no static transform base_link -> us_left .*give --ring"):
        load_recording(p)
    rec = load_recording(p, ring=ring_from_name("udacity8"))
    assert rec.ring.name == "udacity8"


def test_non_monotonic_odometry_names_the_message(tmp_path):
    p = tmp_path / "back.mcap"
    # Header stamps go 1.0, 1.2, 1.1: the third message (index 2 on the topic) is out of order.
    odom = [(1.0, 0, 0, 0), (1.2, 0.02, 0, 0), (1.1, 0.01, 0, 0)]
    header, odometry, transform, range_msg = _msg_builders()
    # Stamps out of order but log times in order (a clock jump in the driver).
    with open(p, "wb") as f:
        w = _RosMcapWriter(f)
        w.channel("/wheel_odom", "nav_msgs/msg/Odometry")
        w.channel("/us/left", "sensor_msgs/msg/Range")
        for k, (t, x, y, yaw) in enumerate(odom):
            w.write("/wheel_odom", odometry(int(t * 1e9), "odom", "base_link", x, y, yaw), 1_000_000_000 + k)
        w.finish()
    with pytest.raises(FormatError, match=r"topic /wheel_odom message 2: odometry time 1\.100000 goes backwards"):
        rosbag.read(p, ring=ring_from_name("udacity8"), range_topics=["/us/left"])


def test_wrong_message_type_for_a_role(tmp_path):
    p = tmp_path / "robot.mcap"
    _generic_mcap(p, ODOM, RANGES)
    with pytest.raises(FormatError, match=r"topic /us/left has message type sensor_msgs/msg/Range; odometry "
                                          r"needs nav_msgs/msg/Odometry"):
        rosbag.read(p, odom_topic="/us/left")
    with pytest.raises(FormatError, match=r"unknown ROS reader option\(s\) \['odom'\]"):
        rosbag.read(p, odom="/x")


def _crazyflie_bag(path, state_raw, ranger_raw, stamps):
    """A ROS 1 bag with sparse-gslam's custom infrastructure/msg/RawData, registered from its definition."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    ts = get_typestore(Stores.ROS1_NOETIC)
    ts.register(get_types_from_msg(rosbag.RAWDATA_MSGDEF, rosbag.RAWDATA_TYPE))
    RawData, Header, Time = (ts.types[rosbag.RAWDATA_TYPE], ts.types["std_msgs/msg/Header"],
                             ts.types["builtin_interfaces/msg/Time"])
    with Writer(path) as w:
        cs = w.add_connection(rosbag.CRAZYFLIE_STATE_TOPIC, rosbag.RAWDATA_TYPE, typestore=ts)
        cr = w.add_connection(rosbag.CRAZYFLIE_RANGER_TOPIC, rosbag.RAWDATA_TYPE, typestore=ts)
        for seq, t in enumerate(stamps):
            tn = int(t * 1e9)
            for c, raw in ((cs, state_raw[seq]), (cr, ranger_raw[seq])):
                h = Header(seq=seq, stamp=Time(sec=tn // 10**9, nanosec=tn % 10**9), frame_id="")
                w.write(c, tn, ts.serialize_ros1(RawData(header=h, raw=np.asarray(raw, np.float32)),
                                                 rosbag.RAWDATA_TYPE))


def test_crazyflie_custom_type_bag(tmp_path):
    p = tmp_path / "flight.log"       # the datasets' name: a ROS 1 bag despite the suffix
    yaw = 0.5
    q = [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]
    state = [[1.0, 2.0, 0.3], [1.5, 2.0, 0.3]]
    ranger = [[0.5, 1.0, 1.5, 2.5, 9.0] + q, [0.6, 1.1, 1.6, 0.0, 9.0] + q]
    _crazyflie_bag(p, state, ranger, [10.0, 10.1])
    assert detect_format(p) == "rosbag"
    rec = load_recording(p)
    assert rec.ring.name == "crazyflie4"
    np.testing.assert_allclose(rec.odom_pose, [[1.0, 2.0, yaw], [1.5, 2.0, yaw]], atol=1e-6)
    np.testing.assert_array_equal(rec.range_sensor, [0, 1, 2, 3] * 2)
    np.testing.assert_allclose(rec.range_m, [0.5, 1.0, 1.5, 2.5, 0.6, 1.1, 1.6, 0.0], rtol=1e-6)


def test_crazyflie_wrong_field_count(tmp_path):
    p = tmp_path / "short.bag"
    _crazyflie_bag(p, [[1.0, 2.0]], [[0.5, 1.0, 1.5]], [10.0])
    with pytest.raises(FormatError, match=r"topic /crazyflie2/state_ranger_qxyzw message 0: field raw has 3 "
                                          r"values, needs >= 9"):
        load_recording(p)


def test_truncated_ros1_bag(tmp_path):
    src = dataset_path("sparse_tof_crazyflie", "rice.log")
    p = tmp_path / "cut.bag"
    data = src.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match=r"cut\.bag: cannot open as a ROS 1 bag .*truncated or corrupt"):
        load_recording(p)


def test_freiburg_fr079_bag_through_virtual_ring():
    p = dataset_path("freiburg", "fr079", "fr079.orig.bag")
    rec = load_recording(p)
    # 8951 /odom messages, 4934 scans x 8 virtual sonars (pioneer-front8, the default noted in metadata).
    assert len(rec.odom_t) == 8951 and rec.n_readings == 4934 * 8
    assert rec.metadata["laser_pose_in_base_link"] == pytest.approx([0.04, 0.0, 0.0])
    assert "default virtual ring" in rec.metadata["ring_note"]
    assert np.nanmax(rec.range_m) <= 5.0
    # Spot check one scan against the definition, straight from the bag's LaserScan.
    from rosbags.highlevel import AnyReader
    with AnyReader([p]) as r:
        conn = [c for c in r.connections if c.topic == "/scan"]
        for k, (c, t, raw) in enumerate(r.messages(connections=conn)):
            if k == 100:
                m = r.deserialize(raw, c.msgtype)
                break
    t100 = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
    a = m.angle_min + np.arange(len(m.ranges)) * m.angle_increment
    z = np.asarray(m.ranges, float)
    ok = (z >= m.range_min) & (z < m.range_max)
    px, py = 0.04 + z[ok] * np.cos(a[ok]), z[ok] * np.sin(a[ok])
    sel = rec.range_t == t100
    for s, got in zip(rec.range_sensor[sel], rec.range_m[sel]):
        sn = rec.ring.sensors[s]
        d = np.hypot(px - sn.x_m, py - sn.y_m)
        off = np.abs((np.arctan2(py - sn.y_m, px - sn.x_m) - sn.yaw_rad + np.pi) % (2 * np.pi) - np.pi)
        inside = (off <= sn.beam_half_angle_rad) & (d <= sn.max_range_m)
        want = d[inside].min() if inside.any() else np.nan
        np.testing.assert_allclose(got, want, rtol=1e-9, equal_nan=True)


def test_crazyflie_dataset_bag_matches_its_csv_dump():
    bag = load_recording(dataset_path("sparse_tof_crazyflie", "rice.log"))
    csv = load_recording(dataset_path("sparse_tof_crazyflie", "rice.csv"))
    assert len(bag.odom_t) == len(csv.odom_t) == 3150
    assert bag.n_readings == csv.n_readings == 4 * 3150
    np.testing.assert_allclose(bag.odom_t, csv.odom_t, atol=1e-5)
    np.testing.assert_allclose(bag.odom_pose[:, :2], csv.odom_pose[:, :2], atol=1e-5)
    np.testing.assert_allclose(bag.range_m, csv.range_m, atol=1e-5)
    # The README's first CSV row: r0..r3 = 0.541 0.224 1.899 0.246 at t_ranger 1629657165.277833.
    np.testing.assert_allclose(bag.range_m[:4], [0.541, 0.224, 1.899, 0.246], atol=1e-6)
