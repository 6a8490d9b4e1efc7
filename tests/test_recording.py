import math

import numpy as np
import pytest

from sonarslam.pipeline.recording import Recording, RecordingError, Sensor
from sonarslam.factors.se2 import between, compose, interpolate_poses, inverse, wrap_angle
from sonarslam.pipeline.rings import PRESETS, RingError, load_ring, ring_from_name, ring_to_dict


def test_compose_inverse_between():
    a = np.array([1.0, 2.0, math.pi / 2])
    b = np.array([1.0, 0.0, 0.0])
    # b is 1 m ahead of a, and a faces +y: the result is at (1, 3)
    np.testing.assert_allclose(compose(a, b), [1.0, 3.0, math.pi / 2], atol=1e-12)
    np.testing.assert_allclose(compose(a, inverse(a)), [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(between(a, compose(a, b)), b, atol=1e-12)


def test_interpolation_unwraps_yaw():
    t = np.array([0.0, 1.0])
    p = np.array([[0.0, 0.0, math.pi - 0.1], [1.0, 2.0, -math.pi + 0.1]])
    q = interpolate_poses(np.array([0.5, -1.0, 2.0]), t, p)
    # halfway across the +-pi seam is pi, not 0
    assert abs(abs(q[0, 2]) - math.pi) < 1e-9
    np.testing.assert_allclose(q[0, :2], [0.5, 1.0])
    np.testing.assert_allclose(q[1], p[0])   # held at the ends
    np.testing.assert_allclose(q[2], p[1])


def test_reading_poses(small_recording):
    rec = small_recording
    rp = rec.reading_poses()
    assert rp.shape == (rec.n_readings, 3)
    # reading k=1 is at t0 + 0.01 s: x = 0.1 m/s * 0.01 s
    assert rp[1, 0] == pytest.approx(0.001)
    sp = rec.sensor_poses(rp)
    s = rec.ring.sensors[1]
    assert sp[1, 0] == pytest.approx(rp[1, 0] + s.x_m * math.cos(0.02) - s.y_m * math.sin(0.02))


def _rec(**kw):
    ring = ring_from_name("udacity8")
    d = dict(odom_t=[0.0, 1.0], odom_pose=[[0, 0, 0], [1, 0, 0]], range_t=[0.5], range_sensor=[0],
             range_m=[1.0], ring=ring)
    d.update(kw)
    return Recording(**d)


@pytest.mark.parametrize("kw, words", [
    (dict(odom_t=[1.0, 1.0]), "strictly increasing"),
    (dict(odom_t=[1.0, 0.5]), "strictly increasing"),
    (dict(odom_pose=[[0, 0, 0]]), "odom_pose has shape"),
    (dict(range_t=[0.5, 0.4], range_sensor=[0, 0], range_m=[1, 1]), "non-decreasing"),
    (dict(range_sensor=[0, 1]), "range_sensor has 2 entries"),
    (dict(range_m=[1.0, 2.0]), "range_m has 2 entries"),
    (dict(range_m=[-0.5]), "negative"),
    (dict(range_m=[math.inf]), "infinite"),
    (dict(range_sensor=[8]), "not a sensor of ring"),
    (dict(odom_pose=[[0, 0, 0], [math.nan, 0, 0]]), "must be finite"),
    (dict(range_t=[math.nan]), "must be finite"),
    (dict(odom_t=[], odom_pose=np.zeros((0, 3))), "odom_t is empty"),
])
def test_recording_rules(kw, words):
    with pytest.raises(RecordingError, match=words):
        _rec(**kw)


def test_sensor_rules():
    with pytest.raises(RecordingError, match="beam_half_angle_rad"):
        Sensor(0, 0, 0, 0.0, 0.1, 5.0)
    with pytest.raises(RecordingError, match="min_range_m < max_range_m"):
        Sensor(0, 0, 0, 0.2, 5.0, 1.0)
    with pytest.raises(RecordingError, match="radiation_type"):
        Sensor(0, 0, 0, 0.2, 0.1, 1.0, 7)


def test_presets():
    p = ring_from_name("pioneer-front8")
    # ARIA p3dx.p first sonar: (69 mm, 136 mm, 90 deg)
    assert (p.sensors[0].x_m, p.sensors[0].y_m) == (0.069, 0.136)
    assert p.sensors[0].yaw_rad == pytest.approx(math.pi / 2)
    ez = ring_from_name("thesis-ez0-5")
    assert len(ez) == 5 and ez.sensors[0].max_range_m == pytest.approx(6.4516)
    assert ez.sensors[0].min_range_m == pytest.approx(0.1524)
    assert len(ring_from_name("udacity8")) == 8
    cf = ring_from_name("crazyflie4")
    assert [round(math.degrees(s.yaw_rad)) for s in cf.sensors] == [-90, 0, 90, 180]
    assert set(PRESETS) == {"pioneer-front8", "thesis-ez0-5", "udacity8", "crazyflie4"}


def test_ring_yaml_round_trip(tmp_path):
    import yaml
    p = tmp_path / "r.yaml"
    p.write_text(yaml.safe_dump(ring_to_dict(ring_from_name("pioneer-front8"))))
    r = load_ring(str(p))
    assert r == ring_from_name("pioneer-front8")


@pytest.mark.parametrize("text, words", [
    ("sensors: []", "at least 1 item"),
    ("name: x", "needs a 'sensors' list"),
    ("sensors: [{x_m: 0}]", r"sensors\[0\]\.y_m: is required"),
    ("sensors: [{x_m: 0, y_m: 0, yaw_rad: 0, beam_half_angle_rad: 0.2, min_range_m: 0.1, max_range_m: 2, colour: 1}]",
     r"sensors\[0\]\.colour: unknown key"),
    ("sensors: [{x_m: 0, y_m: 0, yaw_rad: 0, beam_half_angle_rad: 2.0, min_range_m: 0.1, max_range_m: 2}]",
     "beam_half_angle_rad"),
    ("sensors: [", "not valid YAML: line 1, column 11"),
    ("sensors: [{x_m: 0, y_m: 0, yaw_rad: 0, beam_half_angle_rad: 0.2, min_range_m: 0.1, max_range_m: 2, "
     "radiation_type: .inf}]", r"radiation_type: Input should be a valid integer \(got inf\)"),
    ("sensors: [{x_m: 0, y_m: 0, yaw_rad: 0, beam_half_angle_rad: 0.2, min_range_m: 0.1, max_range_m: 2, "
     "radiation_type: 1e999}]", r"radiation_type: Input should be a valid integer \(got '1e999'\)"),
    ("sensors: [{x_m: true, y_m: 0, yaw_rad: 0, beam_half_angle_rad: 0.2, min_range_m: 0.1, max_range_m: 2}]",
     r"x_m: Input should be a valid number \(got True\)"),
    ("sensors: [{x_m: 0, y_m: 0, yaw_rad: 0, beam_half_angle_rad: 0.2, min_range_m: 3, max_range_m: 2}]",
     r"min_range_m = 3.0 must be < max_range_m = 2.0"),
])
def test_bad_ring_files(tmp_path, text, words):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(RingError, match=words):
        load_ring(str(p))


def test_unknown_ring():
    with pytest.raises(RingError, match="unknown ring 'nope'"):
        load_ring("nope")
    with pytest.raises(RingError, match="does not exist"):
        load_ring("missing.yaml")


def test_wrap():
    assert wrap_angle(3 * math.pi) == pytest.approx(-math.pi)
