"""Column-mapped text: descriptions with units, the presets on their datasets, broken files, round trip."""
import math

import numpy as np
import pytest
import yaml

from conftest import dataset_path
from sonarslam.pipeline.formats import FormatError, columns
from sonarslam.pipeline.readers import detect_format, load_recording

DESC = {"name": "test", "ring": "udacity8", "delimiter": "whitespace",
        "odometry": {"time": {"column": 0, "unit": "ms"},
                     "pose": {"x": {"column": 1, "unit": "mm"}, "y": {"column": 2, "unit": "mm"},
                              "yaw": {"column": 3, "unit": "deci_deg"}}},
        "ranges": {"columns": [4, 5], "unit": "mm", "no_echo": [5110], "invalid": [0]}}


def test_units_no_echo_and_invalid(tmp_path):
    p = tmp_path / "log.txt"
    p.write_text("# t x y theta r0 r1\n1000 0 0 0 860 5110\n1250 100 -20 900 0 2120\n")
    rec = columns.read(p, description=DESC)
    # ms -> s, mm -> m, 900 x 0.1 deg = 90 deg = pi/2.
    np.testing.assert_allclose(rec.odom_t, [1.0, 1.25])
    np.testing.assert_allclose(rec.odom_pose, [[0, 0, 0], [0.1, -0.02, math.pi / 2]])
    # 5110 = no echo -> NaN; 0 = invalid -> refused and counted.
    np.testing.assert_allclose(rec.range_t, [1.0, 1.0, 1.25])
    np.testing.assert_array_equal(rec.range_sensor, [0, 1, 1])
    np.testing.assert_allclose(rec.range_m, [0.86, np.nan, 2.12], equal_nan=True)
    assert rec.rejected == {"range_invalid_value": 1}
    assert rec.metadata["units_converted_from"]["odometry.yaw"] == "deci_deg"


def test_description_yaml_file_and_round_trip(tmp_path, small_recording):
    p = tmp_path / "run.txt"
    columns.write(small_recording, p)
    desc_path = tmp_path / "run.txt.columns.yaml"
    assert detect_format(desc_path) == "columns"
    back = load_recording(desc_path)
    np.testing.assert_allclose(back.odom_t, small_recording.odom_t)
    np.testing.assert_allclose(back.odom_pose, small_recording.odom_pose, atol=1e-9)
    np.testing.assert_allclose(back.range_t, small_recording.range_t)
    np.testing.assert_array_equal(back.range_sensor, small_recording.range_sensor)
    np.testing.assert_allclose(back.range_m, small_recording.range_m, atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(back.ring.poses(), small_recording.ring.poses())
    assert yaml.safe_load(desc_path.read_text())["ranges"]["long"] is True


@pytest.mark.parametrize("text, message", [
    ("1000 0 0 0 860 5110\n1250 100 -20\n", r"line 2 of log\.txt: 3 fields, expected 6"),
    ("1000 0 0 0 860 5110\n1250 100 -20 9x 0 1\n", r"line 2 of log\.txt: field 3 = '9x' is not a number"),
    ("1000 0 0 0 860 5110\n900 100 -20 0 0 1\n", r"line 2 of log\.txt: odometry time 0\.900000 goes backwards"),
    ("", r"log\.txt: no data rows"),
])
def test_malformed(tmp_path, text, message):
    p = tmp_path / "log.txt"
    p.write_text(text)
    with pytest.raises(FormatError, match=message):
        columns.read(p, description=DESC)


def test_bad_descriptions(tmp_path):
    p = tmp_path / "log.txt"
    p.write_text("1000 0 0 0 860 5110\n")
    bad = dict(DESC, ranges=dict(DESC["ranges"], unit="furlong"))
    with pytest.raises(FormatError, match=r"unit 'furlong' is not one of"):
        columns.read(p, description=bad)
    bad = dict(DESC, ranges=dict(DESC["ranges"], columns=[4, 9]))
    with pytest.raises(FormatError, match=r"column 9 is not one of the 6 columns"):
        columns.read(p, description=bad)
    with pytest.raises(FormatError, match=r"needs a description"):
        columns.read(p)


def test_wheel_increments_with_absolute_heading(tmp_path):
    # hobby-bigwheelbot rows: Lenc, Renc, Yaw(deg, clockwise), 4 ranges (cm), 2 servos. 1/3 s per row.
    p = tmp_path / "Data.txt"
    p.write_text("0,0,0,54,105,60,60,1,1\n10,10,0,50,0,30,60,1,1\n10,10,-90,40,100,60,20,1,1\n")
    rec = load_recording(p)
    assert rec.metadata["format"] == "columns:hobby-bigwheelbot"
    # Row 1: d = (10+10)/2 * 5 mm = 0.05 m at heading 0 -> (0.05, 0). Row 2: heading -(-90) = +90 deg,
    # step heading = mean(0, 90) = 45 deg -> (0.05 + 0.05 cos45, 0.05 sin45).
    c = 0.05 * math.cos(math.pi / 4)
    np.testing.assert_allclose(rec.odom_pose, [[0, 0, 0], [0.05, 0, 0], [0.05 + c, c, math.pi / 2]], atol=1e-12)
    np.testing.assert_allclose(rec.odom_t, [0, 1 / 3, 2 / 3])
    # Sonar 0 cm = no echo; IR 60 cm = no echo (the sketch's clamp).
    r = rec.range_m.reshape(3, 4)
    np.testing.assert_allclose(r, [[0.54, 1.05, np.nan, np.nan], [0.5, np.nan, 0.3, np.nan],
                                   [0.4, 1.0, np.nan, 0.2]], equal_nan=True)
    assert "NO timestamps" in rec.metadata["assumptions"]


def test_udacity_dataset():
    p = dataset_path("sonar_udacity_pioneer8", "measurement.txt")
    assert detect_format(p) == "udacity-pioneer8"
    rec = load_recording(p)
    assert len(rec.odom_t) == 413 and rec.n_readings == 413 * 8
    assert rec.ring.name == "udacity8"
    # First rows: "1686487 5110 5110 2320 2360 5110 5110 2160 1190" and "1686487 0 0 0".
    assert rec.odom_t[0] == pytest.approx(1686.487)
    np.testing.assert_allclose(rec.range_m[:8], [np.nan, np.nan, 2.32, 2.36, np.nan, np.nan, 2.16, 1.19],
                               equal_nan=True)
    assert rec.duration_s == pytest.approx(92.837, abs=1e-6)
    # The same through poses.txt (either file of the pair works).
    assert load_recording(dataset_path("sonar_udacity_pioneer8", "poses.txt")).n_readings == rec.n_readings


def test_hobby_and_crazyflie_datasets():
    rec = load_recording(dataset_path("ultrasonic_hobby_bigwheelbot", "Mapping_Garden_10_04_20", "Data.txt"))
    assert len(rec.odom_t) == 1666 and rec.n_readings == 4 * 1666
    old = load_recording(dataset_path("ultrasonic_hobby_bigwheelbot", "Mapping_Garage_Square", "Data.txt"))
    assert old.metadata["format"] == "columns:hobby-bigwheelbot-old" and "UNVERIFIED" in old.metadata["assumptions"]
    cf = load_recording(dataset_path("sparse_tof_crazyflie", "olsson-demo.csv"))
    assert cf.ring.name == "crazyflie4" and len(cf.odom_t) == 3431
