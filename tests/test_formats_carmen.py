"""CARMEN logs: hand-made lines with hand-computed readings, the Freiburg/Radish logs, broken lines."""
import gzip
import math

import numpy as np
import pytest

from conftest import dataset_path
from sonarslam.pipeline.formats import FormatError, carmen
from sonarslam.pipeline.readers import detect_format, load_recording
from sonarslam.pipeline.recording import Recording, Ring, Sensor

ONE = Ring("one", (Sensor(0.0, 0.0, 0.0, math.radians(15), 0.05, 5.0),))


def _flaser(t, ranges, pose=(0, 0, 0)):
    return (f"FLASER {len(ranges)} " + " ".join(f"{r:.3f}" for r in ranges)
            + " {0} {1} {2} {0} {1} {2} {3:.6f} host {3:.6f}".format(*pose, t))


def _log(tmp_path, lines, name="run.clf"):
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def test_flaser_virtual_reading_with_offset(tmp_path):
    # 180 beams, all "no return" (81.9 m) except beam 90 (angle -90 + 90 = 0 deg, CARMEN 1-deg convention)
    # at 2.0 m and beam 100 (+10 deg) at 1.0 m. Laser 0.1 m forward (PARAM robot_frontlaser_offset).
    r = np.full(180, 81.9)
    r[90], r[100] = 2.0, 1.0
    p = _log(tmp_path, ["# a comment", "PARAM robot_frontlaser_offset 0.1 host 0",
                        "ODOM 0 0 0 0 0 0 1.0 host 1.0", _flaser(1.05, r), "ODOM 0.1 0 0 0 0 0 1.1 host 1.1",
                        "NEFF 12 host 1.1"])
    assert detect_format(p) == "carmen"
    rec = load_recording(p, ring=ONE)
    # Beam 90: robot point (2.1, 0): 2.1 m on axis. Beam 100: robot point (0.1 + cos10, sin10) =
    # (1.0848, 0.1736): bearing 9.09 deg (inside 15), distance hypot = 1.0986: the nearest.
    np.testing.assert_allclose(rec.range_m, [math.hypot(0.1 + math.cos(math.radians(10)),
                                                        math.sin(math.radians(10)))])
    np.testing.assert_allclose(rec.range_t, [1.05])
    assert rec.metadata["laser_offset_from"] == "PARAM robot_frontlaser_offset = 0.1 m"
    assert rec.metadata["ignored_messages"] == {"NEFF": 1}
    assert "1 deg steps" in rec.metadata["laser_angles"]


def test_flaser_angle_conventions():
    a, _ = carmen._flaser_angles(180, "auto")
    assert math.degrees(a[0]) == pytest.approx(-90) and math.degrees(a[-1]) == pytest.approx(89)
    a, _ = carmen._flaser_angles(180, "span")       # what the Freiburg bag converter assumed
    assert math.degrees(a[-1]) == pytest.approx(90) and a[1] - a[0] == pytest.approx(math.pi / 179)
    a, _ = carmen._flaser_angles(360, "auto")       # fr079: -90..90 deg in pi/359 steps
    assert a[1] - a[0] == pytest.approx(math.pi / 359) and a[-1] == pytest.approx(math.pi / 2)


def test_robotlaser1_offset_from_poses(tmp_path):
    # ROBOTLASER1: start -90 deg, fov 180 deg, 90 deg steps -> 3 beams (-90, 0, +90); laser pose is the
    # robot pose (1, 2, 0) moved 0.2 m forward: laser (1.2, 2, 0). Beam 0 deg at 1.0 m -> robot frame
    # point (1.2, 0): reading 1.2 m for a sensor at the centre facing forward.
    pre = "ROBOTLASER1 0 -1.570796 3.141593 1.570796 50.0 0.01 0 3 4.0 1.0 4.0 0"
    post = "1.2 2.0 0.0 1.0 2.0 0.0 0 0 0 0 0 5.0 host 5.0"
    p = _log(tmp_path, ["ODOM 1 2 0 0 0 0 4.9 host 4.9", f"{pre} {post}", "ODOM 1 2 0 0 0 0 5.1 host 5.1"])
    rec = load_recording(p, ring=ONE)
    np.testing.assert_allclose(rec.range_m, [1.2])
    assert rec.metadata["laser_pose_in_base_link"] == pytest.approx([0.2, 0.0, 0.0])


def test_sonar_round_trip(tmp_path):
    ring = Ring("two", (Sensor(0.1, 0.05, 0.3, 0.2, 0.0, 3.0), Sensor(0.1, -0.05, -0.3, 0.2, 0.0, 3.0)))
    rec = Recording([1.0, 1.5, 2.0], [[0, 0, 0], [0.1, 0, 0.05], [0.2, 0.01, 0.1]],
                    [1.2, 1.2, 1.7, 1.7], [0, 1, 0, 1], [1.25, np.nan, 2.5, 0.75], ring)
    p = tmp_path / "out.clf"
    carmen.write(rec, p)
    back = load_recording(p, options={"sonar_max_range_m": 3.0})
    np.testing.assert_allclose(back.odom_t, rec.odom_t)
    np.testing.assert_allclose(back.odom_pose, rec.odom_pose, atol=1e-6)
    np.testing.assert_allclose(back.range_t, rec.range_t)
    np.testing.assert_array_equal(back.range_sensor, rec.range_sensor)
    np.testing.assert_allclose(back.range_m, rec.range_m, equal_nan=True)       # no echo -> max -> NaN
    np.testing.assert_allclose(back.ring.poses(), ring.poses(), atol=1e-6)
    assert back.ring.sensors[0].beam_half_angle_rad == pytest.approx(0.2)


@pytest.mark.parametrize("line, message", [
    ("ODOM 1 2 3 4 5.0 host 5.0", r"line 2 of bad\.clf: ODOM needs 6 numbers \(x y theta tv rv accel\), got 4"),
    ("ODOM 1 2 3 4", r"line 2 of bad\.clf: ODOM needs 6 numbers \(x y theta tv rv accel\), got 4"),
    ("FLASER 3 1.0 2.0 0 0 0 0 0 0 5.0 host 5.0", r"line 2 of bad\.clf: FLASER ipc_timestamp 'host' is not a number"),
    ("FLASER x 1.0", r"line 2 of bad\.clf: FLASER beam count n = 'x' is not a number"),
    ("3.14 2.0", r"line 2 of bad\.clf: unknown message type '3\.14'"),
    ("SONAR 0.5 2 1.0 2.0 0 0 0 0 0", r"line 2 of bad\.clf: SONAR needs n ranges \+ 3n geometry numbers = 8"),
])
def test_malformed_lines(tmp_path, line, message):
    p = _log(tmp_path, ["ODOM 0 0 0 0 0 0 1.0 host 1.0", line], "bad.clf")
    with pytest.raises(FormatError, match=message):
        carmen.read(p, ring=ONE)


def test_time_going_backwards_names_the_line(tmp_path):
    p = _log(tmp_path, ["ODOM 0 0 0 0 0 0 1.0 host 1.0", "ODOM 0.1 0 0 0 0 0 2.0 host 2.0",
                        "ODOM 0.2 0 0 0 0 0 1.5 host 1.5", _flaser(2.1, [1.0] * 180)])
    with pytest.raises(FormatError, match=r"line 3 of run\.clf: ODOM time 1\.500000 goes backwards"):
        carmen.read(p, ring=ONE)
    # The same log read in file order (for logs with broken stamps) loads, and says so.
    rec = carmen.read(p, ring=ONE, time_source="line_order")
    np.testing.assert_allclose(rec.odom_t, [0.1, 0.2, 0.3])
    assert "line_order" in rec.metadata["time_note"]


def test_truncated_gzip(tmp_path):
    data = gzip.compress(("\n".join(["ODOM 0 0 0 0 0 0 1.0 host 1.0"] * 2000) + "\n").encode())
    p = tmp_path / "cut.clf.gz"
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match=r"cut\.clf\.gz: compressed stream is truncated or corrupt"):
        carmen.read(p, ring=ONE)


def test_no_range_data(tmp_path):
    p = _log(tmp_path, ["ODOM 0 0 0 0 0 0 1.0 host 1.0"])
    with pytest.raises(FormatError, match=r"no range data"):
        carmen.read(p)


def test_freiburg_clf_matches_the_bag():
    # fr079's 360-beam FLASER lines and its bag use the same angles (pi/359 steps); with the laser's
    # 0.04 m offset given, the two readers must produce the same virtual readings (the CLF prints ranges
    # with 2-3 decimals, the bag stores float32: 1e-4 m tolerance).
    clf = carmen.read(dataset_path("freiburg", "fr079", "fr079.recon.clf.gz"), laser_offset_m=0.04)
    bag = load_recording(dataset_path("freiburg", "fr079", "fr079.orig.bag"))
    assert len(clf.odom_t) == len(bag.odom_t) == 8951
    assert clf.n_readings == bag.n_readings == 4934 * 8
    np.testing.assert_allclose(clf.range_t, bag.range_t, atol=1e-5)
    np.testing.assert_array_equal(clf.range_sensor, bag.range_sensor)
    np.testing.assert_array_equal(np.isnan(clf.range_m), np.isnan(bag.range_m))
    ok = ~np.isnan(clf.range_m)
    assert np.max(np.abs(clf.range_m[ok] - bag.range_m[ok])) < 1e-4
    np.testing.assert_allclose(clf.odom_pose[:, :2], bag.odom_pose[:, :2], atol=1e-5)


def test_radish_gmapping_logs():
    # intel-corrected prints times with %g: 2427 of 13631 kept ODOM lines repeat a stamp with another pose.
    p = dataset_path("radish_gmapping_corrected", "intel-corrected.log.gz")
    with pytest.raises(FormatError, match=r"repeat the previous stamp .* read with time_source=line_order"):
        load_recording(p, options={"time_source": "ipc"})
    rec = load_recording(p, options={"time_source": "line_order"})
    assert rec.n_readings == 910 * 8 and len(rec.odom_t) == 14541
    # the default (auto) falls back to line order by itself and says so
    auto = load_recording(p)
    assert auto.n_readings == rec.n_readings and "fell back to line order (2427 of" in auto.metadata["time_note"]
    # aces-corrected has usable stamps; GMapping's unset-stamp ODOM lines (one per scan) are counted.
    rec = load_recording(dataset_path("radish_gmapping_corrected", "aces-corrected.log.gz"))
    assert rec.rejected == {"gmapping_odom_unset_stamp": 440}
