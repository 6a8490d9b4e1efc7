"""`sonarslam inspect`: what a log holds and what map would use."""
import numpy as np

from conftest import dataset_path
from sonarslam.pipeline.inspect_log import format_inspection, inspect_log
from sonarslam.pipeline.mcap_io import write_recording


def test_inspect_native_recording(tmp_path, small_recording):
    p = tmp_path / "run.mcap"
    write_recording(small_recording, p)
    d = inspect_log(p)
    assert d["format"] == "mcap"
    topics = {t["topic"]: t for t in d["contents"]["topics"]}
    assert topics["/odom"]["count"] == 200 and topics["/sonar/0"]["type"] == "sensor_msgs/msg/Range"
    r = d["recording"]
    assert r["odometry_poses"] == 200 and r["readings"] == 1000
    assert r["readings_per_sensor"] == [200] * 5
    # 1000 readings, every 11th is NaN -> 91 no echo.
    assert r["no_echo_fraction"] == round(91 / 1000, 4)
    assert r["ring"]["name"] == "thesis-ez0-5"
    assert r["ground_truth_poses"] == 200
    text = format_inspection(d)
    assert "/sonar/4" in text and "thesis-ez0-5" in text and "readings: 1000" in text


def test_inspect_reports_a_log_that_does_not_load(tmp_path):
    p = tmp_path / "run.clf"
    p.write_text("ODOM 0 0 0 0 0 0 1.0 h 1.0\nODOM 0 0 0 0 0 0 0.5 h 0.5\nSONAR 0.3 1 1.0 0 0 0 0.7 h 0.7\n")
    d = inspect_log(p)
    assert d["contents"]["records"] == {"ODOM": 2, "SONAR": 1}
    assert "line 2 of run.clf" in d["recording"]["error"]
    assert "does not load as it is: line 2 of run.clf" in format_inspection(d)


def test_inspect_freiburg_bag_lists_defaults():
    d = inspect_log(dataset_path("freiburg", "aces", "aces.orig.bag"))
    assert d["contents"]["default_topics"] == {"odometry": ["topic", "/odom"], "source": "scan",
                                               "scan_topic": "/scan"}
    assert d["recording"]["readings"] == 7374 * 8
    assert d["recording"]["rejected"] == {"odom_repeated_record": 1}
    assert np.isclose(d["recording"]["duration_s"], 1365.7, atol=0.1)


def test_inspect_measures_the_environment_features_when_asked(tmp_path, small_recording):
    from sonarslam.pipeline.inspect_log import FEATURES, log_features
    p = tmp_path / "run.mcap"
    write_recording(small_recording, p)
    assert "features" not in inspect_log(p)
    d = inspect_log(p, features=True)
    assert set(d["features"]) == set(FEATURES)
    # 1000 readings, every 11th without an echo; path 0.995 m
    assert d["features"]["echo_fraction"] == 1 - 91 / 1000
    direct = log_features(small_recording)             # the file stores ranges as float32
    assert all(abs(d["features"][k] - direct[k]) < 1e-6 for k in FEATURES)
    assert 0 < d["features"]["free_fraction"] < 1 and 0 < d["features"]["range_fraction"] < 1
    import pytest

    from sonarslam.pipeline.recording import Recording, RecordingError
    none = Recording(small_recording.odom_t, small_recording.odom_pose, np.zeros(0), np.zeros(0, dtype=np.int64),
                     np.zeros(0), small_recording.ring)
    with pytest.raises(RecordingError, match="no usable reading"):
        log_features(none)
