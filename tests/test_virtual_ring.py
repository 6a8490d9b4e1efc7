"""Virtual sonar ring from laser scans: hand-built scans with hand-computed readings."""
import math

import numpy as np
import pytest

from sonarslam.pipeline.recording import Ring, Sensor
from sonarslam.pipeline.rings import ring_from_name
from sonarslam.pipeline.virtual_ring import cone_coverage, laser_to_readings, virtual_ranges

D = math.radians
# Two sonars: S0 at (0.1, 0) facing forward, 15 deg half angle, 5 m; S1 at (0, 0.1) facing left,
# 15 deg half angle, 2 m.
RING = Ring("test2", (Sensor(0.1, 0.0, 0.0, D(15), 0.05, 5.0), Sensor(0.0, 0.1, D(90), D(15), 0.05, 2.0)))
# The laser sits 0.2 m ahead of base_link, facing forward, 7 beams.
LASER = np.array([0.2, 0.0, 0.0])
ANGLES = np.radians([-90.0, -45.0, -10.0, 0.0, 10.0, 45.0, 90.0])
NO = 10.0   # >= laser_range_max: "no return" along that beam


def test_hand_built_scans():
    scans = np.array([
        [NO, NO, NO, 1.0, NO, NO, 1.0],      # scan 0
        [NO, NO, NO, 6.0, NO, NO, 3.0],      # scan 1
        [NO, 0.5, NO, 2.0, NO, NO, np.nan],  # scan 2
        [NO, NO, 1.0, 1.5, NO, NO, NO],      # scan 3
    ])
    r, invalid = virtual_ranges(scans, ANGLES, LASER, RING, laser_range_min_m=0.05, laser_range_max_m=10.0)
    # scan 0, S0: beam 0 deg r=1 -> robot point (1.2, 0), from S0 (1.1, 0): 1.1 m on axis.
    assert r[0, 0] == pytest.approx(1.1)
    # scan 0, S1: beam +90 deg r=1 -> robot point (0.2, 1.0) (laser offset!), from S1 (0.2, 0.9):
    # bearing atan2(0.9, 0.2) = 77.47 deg, 12.53 deg off the 90 deg axis (< 15): inside,
    # distance hypot(0.2, 0.9) = 0.92195 (it would be 0.9 if the offset were ignored).
    assert r[0, 1] == pytest.approx(math.hypot(0.2, 0.9))
    # scan 1: S0 return (6.2, 0) is 6.1 m away > 5 m cap -> no echo; S1 return (0.2, 3.0) is
    # hypot(0.2, 2.9) = 2.907 m > 2 m cap -> no echo. Neither is "invalid".
    assert np.isnan(r[1]).all() and not invalid[1].any()
    # scan 2, S0: beam -45 deg r=0.5 -> robot (0.5536, -0.3536), from S0 bearing -37.9 deg: outside;
    # beam 0 deg r=2 -> (2.2, 0): 2.1 m.
    assert r[2, 0] == pytest.approx(2.1)
    # scan 2, S1: the NaN beam at +90 deg runs from (0.2, 0) along +y; seen from S1 its points
    # (0.2, d - 0.1) lie inside the cone for d > 0.85 m, so the cone is hidden by an invalid beam.
    assert np.isnan(r[2, 1]) and invalid[2, 1] and not invalid[2, 0]
    # scan 3, S0: beam -10 deg r=1 -> robot (0.2 + cos10, -sin10) = (1.18481, -0.17365); from S0
    # (1.08481, -0.17365): bearing -9.09 deg inside, distance 1.09862; beam 0 deg r=1.5 -> 1.6 m.
    # The nearest return wins.
    assert r[3, 0] == pytest.approx(math.hypot(0.1 + math.cos(D(10)), math.sin(D(10))))
    assert np.isnan(r[3, 1]) and not invalid[3, 1]


def test_laser_yaw_and_per_scan_angles():
    # A laser turned to face left (yaw +90 deg) at the origin: its beam at 0 deg points along robot +y.
    ring = Ring("one", (Sensor(0.0, 0.0, D(90), D(10), 0.0, 5.0),))
    scans = np.array([[2.0, 3.0], [3.0, 2.0]])
    angles = np.array([[0.0, D(40)], [D(40), 0.0]])      # per-scan beam angles, swapped in scan 1
    r, _ = virtual_ranges(scans, angles, np.array([0.0, 0.0, D(90)]), ring)
    # The 0-deg beam is on the sensor axis (2 m); the 40-deg beam is 40 deg off (outside 10 deg).
    np.testing.assert_allclose(r[:, 0], [2.0, 2.0])


def test_chunked_vectorised_matches_naive_loop():
    rng = np.random.default_rng(7)
    ring = ring_from_name("pioneer-front8")
    n, b = 2500, 90                                       # > one chunk of 1024 scans
    angles = np.linspace(-np.pi / 2, np.pi / 2, b)
    scans = rng.uniform(0.05, 8.0, (n, b))
    scans[rng.random((n, b)) < 0.05] = 81.9
    laser = np.array([0.04, 0.01, 0.02])
    r, _ = virtual_ranges(scans, angles, laser, ring, 0.1, 80.0)
    for k in rng.choice(n, 25, replace=False):           # naive per-point definition
        for si, sn in enumerate(ring.sensors):
            best = np.inf
            for z, a in zip(scans[k], angles):
                if not 0.1 <= z < 80.0:
                    continue
                lx, ly = z * math.cos(a), z * math.sin(a)
                x = laser[0] + math.cos(laser[2]) * lx - math.sin(laser[2]) * ly - sn.x_m
                y = laser[1] + math.sin(laser[2]) * lx + math.cos(laser[2]) * ly - sn.y_m
                off = abs((math.atan2(y, x) - sn.yaw_rad + math.pi) % (2 * math.pi) - math.pi)
                d = math.hypot(x, y)
                if off <= sn.beam_half_angle_rad and d <= sn.max_range_m:
                    best = min(best, d)
            want = best if np.isfinite(best) else np.nan
            np.testing.assert_allclose(r[k, si], want, rtol=1e-12, equal_nan=True)


def test_coverage_and_blind_sensor_rejected():
    # pioneer-front8 against a -90..+90 deg laser at base_link: the four middle sonars are fully covered;
    # the +-90 deg side sonars' cones span 75..105 deg: about half outside.
    cov = cone_coverage(ring_from_name("pioneer-front8"), np.zeros(3), -np.pi / 2, np.pi / 2)
    np.testing.assert_allclose(cov[1:7], 1.0)
    assert 0.4 < cov[0] < 0.65 and 0.4 < cov[7] < 0.65
    # A backward sensor sees nothing of a front laser: every reading is refused and counted,
    # not turned into a false "no echo".
    ring = Ring("fb", (Sensor(0, 0, 0.0, D(10), 0.0, 5.0), Sensor(0, 0, math.pi, D(10), 0.0, 5.0)))
    t = np.array([1.0, 2.0, 3.0])
    scans = np.full((3, 7), 4.0)
    rt, rs, rm, rejected, notes = laser_to_readings(t, scans, ANGLES, np.zeros(3), ring, 0.05, 10.0)
    assert rejected == {"outside_laser_fov": 3}
    np.testing.assert_array_equal(rs, [0, 0, 0])
    np.testing.assert_allclose(rt, t)
    np.testing.assert_allclose(rm, 4.0)
    assert notes["cone_coverage_by_sensor"] == [1.0, 0.0]


def test_invalid_cones_counted():
    scans = np.array([[NO, 0.5, NO, 2.0, NO, NO, np.nan]])   # scan 2 of the hand-built test
    rt, rs, rm, rejected, _ = laser_to_readings(np.array([5.0]), scans, ANGLES, LASER, RING, 0.05, 10.0)
    assert rejected == {"cone_invalid_laser": 1}
    np.testing.assert_array_equal(rs, [0])
    np.testing.assert_allclose(rm, [2.1])


def test_the_compiled_cone_search_gives_the_numpy_ranges_bit_for_bit():
    # returns all round the ring, some invalid, some beyond every sensor's range, some on a cone's edge
    from sonarslam.pipeline import virtual_ring as vr
    rng = np.random.default_rng(3)
    n, b = 400, 181
    rx, ry = rng.uniform(-6.0, 6.0, (n, b)), rng.uniform(-6.0, 6.0, (n, b))
    valid = rng.random((n, b)) > 0.1
    sens, half, rmax = RING.poses(), RING.beam_half_angles(), RING.max_ranges()
    edge = sens[0, :2] + 1.0 * np.array([np.cos(sens[0, 2] + half[0]), np.sin(sens[0, 2] + half[0])])
    rx[0, 0], ry[0, 0], valid[0, 0] = edge[0], edge[1], True
    want = vr._nearest_in_cones_numpy(rx, ry, valid, sens, half, rmax)
    got = vr._nearest_in_cones(rx, ry, valid, sens, half, rmax)
    assert np.isfinite(want).any() and np.isinf(want).any()
    np.testing.assert_array_equal(got, want)
