"""Unusual but legal input is read, not refused (issue 17), and odometry is put in order by one rule
(formats.order_odometry): small files made by the project's writers and rosbags' ROS 1 writer."""
import math

import numpy as np
import pytest

from builders import multirate_recording, ros1_scan_bag, rosbag2_scan_folder
from sonarslam.pipeline.formats import FormatError, order_odometry
from sonarslam.pipeline.readers import load_recording


def test_laserscan_beam_count_and_start_angle_vary(tmp_path):
    # 180- and 181-beam scans interleaved (as some benchmark bags do), one scan starting at -45 deg.
    n = 20
    beams = [180 if k % 2 else 181 for k in range(n)]
    amin = [-math.pi / 2] * n
    amin[7] = -math.pi / 4
    beams[7] = 91                                   # -45..+45 deg
    p = ros1_scan_bag(tmp_path / "vary.bag", scan_t=10.0 + 0.1 * np.arange(n), odom_t=10.0 + 0.05 * np.arange(2 * n),
                      beams=beams, angle_min=amin)
    rec = load_recording(p)
    assert rec.metadata["laser_beams"] == [91, 181]
    assert "vary from message to message" in rec.metadata["laser_scan_note"]
    # pioneer-front8: the side sensors (+-90 deg) are outside the -45..+45 deg scan: refused there, counted.
    assert rec.rejected["outside_laser_fov"] >= 2
    t7 = 10.0 + 0.1 * 7
    at7 = rec.range_sensor[np.isclose(rec.range_t, t7)]
    assert 0 not in at7 and 7 not in at7 and 3 in at7
    # The front sensors see the wall x = 3 m ahead (sensor 3 faces +10 deg from (0.166, 0.027)).
    front = np.isclose(rec.range_t, 10.0) & (rec.range_sensor == 3)
    assert rec.range_m[front][0] == pytest.approx(3.0 - 0.166, abs=0.1)


def test_odometry_slower_than_the_scans(tmp_path):
    # 2 Hz odometry, 10 Hz scans: every scan is read, its pose interpolated between odometry samples.
    p = ros1_scan_bag(tmp_path / "slow_odom.bag", scan_t=10.0 + 0.1 * np.arange(30), odom_t=10.0 + 0.5 * np.arange(7))
    rec = load_recording(p)
    assert len(rec.odom_t) == 7
    assert len(np.unique(rec.range_t)) == 30
    poses = rec.reading_poses()
    k = np.isclose(rec.range_t, 10.25)
    assert poses[k, 0] == pytest.approx(np.full(k.sum(), 0.025))


def test_rosbag2_folder(tmp_path):
    rec = load_recording(rosbag2_scan_folder(tmp_path / "bag2"))
    assert rec.metadata["format"] == "rosbag2" and len(rec.odom_t) == 12


def test_ring_sensors_at_different_rates(tmp_path):
    from sonarslam.pipeline.mcap_io import write_recording
    rec = multirate_recording()
    p = tmp_path / "multirate.mcap"
    write_recording(rec, p)
    back = load_recording(p)
    counts = np.bincount(back.range_sensor, minlength=5)
    np.testing.assert_array_equal(counts, np.bincount(rec.range_sensor, minlength=5))
    assert counts[0] > 4 * counts[4] > 0
    np.testing.assert_allclose(back.range_t, rec.range_t, atol=1e-9)


def test_odometry_reordered_by_header_seq(tmp_path):
    # Stamps in order but the publisher's counter is not (intel.orig.bag): the poses follow the counter.
    t = 10.0 + 0.1 * np.arange(20)
    seq = list(range(20))
    seq[5], seq[6] = seq[6], seq[5]                  # message 5 carries seq 6: it was measured after 6
    p = ros1_scan_bag(tmp_path / "seq.bag", scan_t=t[::2], odom_t=t, odom_seq=seq)
    rec = load_recording(p)
    assert rec.rejected["odometry_out_of_order"] == 1
    np.testing.assert_array_equal(rec.odom_t, t)
    # Message 5 (pose of t=10.5, seq 6) now sits at position 6: x increases with the counter.
    x = rec.odom_pose[:, 0]
    assert x[5] == pytest.approx(0.06) and x[6] == pytest.approx(0.05)


def test_order_odometry_rule():
    pose = np.c_[np.arange(30.0), np.zeros(30), np.zeros(30)]
    # A late delivery (one of 30, 0.15 s behind): sorted by stamp, counted.
    t = 0.1 * np.arange(30)
    t[10], t[11] = t[11], t[10]
    rej = {}
    ot, op, where = order_odometry("x.log", t, pose, rej)
    assert np.all(np.diff(ot) > 0) and rej == {"odometry_out_of_order": 1}
    assert op[10, 0] == 11.0 and where[10] == "x.log: odometry record 11"
    # A clock jumping back by 5 s is not a late delivery: refused, naming the record.
    t2 = 0.1 * np.arange(30)
    t2[20:] -= 5.0
    with pytest.raises(FormatError, match=r"record 20: odometry time .* goes backwards .*too many or too far"):
        order_odometry("x.log", t2, pose, {})
    # Repeated stamps keep the first sample.
    t3 = np.r_[0.0, 0.1, 0.1, 0.2]
    rej = {}
    ot, op, _ = order_odometry("x.log", t3, pose[:4], rej)
    assert list(ot) == [0.0, 0.1, 0.2] and rej == {"odom_repeated_stamp": 1}
