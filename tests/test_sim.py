"""Simulator: world files and ray casting, truth raster, robot motion and odometry, sonar physics, scenarios."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sonarslam.evaluation.sim import (SCENARIOS, OdometryModel, ScenarioError, SonarModel, World, WorldError,
                                      plan_waypoints, reading_schedule, scenario_world, simulate,
                                      simulate_odometry, simulate_ranges)
from sonarslam.pipeline.recording import RADIATION_ULTRASOUND, Ring, Sensor
from sonarslam.factors.se2 import wrap_angle
from sonarslam.pipeline.rings import ring_from_name

INCH = 0.0254


def one_sensor_ring(half_angle_deg: float = 10.0, max_range_m: float = 6.0, min_range_m: float = 0.1) -> Ring:
    return Ring("test-1", (Sensor(0.0, 0.0, 0.0, math.radians(half_angle_deg), min_range_m, max_range_m,
                                  RADIATION_ULTRASOUND),))


QUIET = dict(range_noise_std_m=0.0, range_noise_rel=0.0, dropout_prob=0.0)


# --- world: ray casting -------------------------------------------------------------------------------
def test_cast_matches_hand_computed_ranges_and_incidence():
    # One wall on x = 2 (y from -5 to 5) and a short wall on x = 1 for y in [0.5, 1.5].
    w = World(np.array([[2.0, -5.0, 2.0, 5.0], [1.0, 0.5, 1.0, 1.5]]))
    origins = np.array([[0, 0], [0, 0], [0, 0], [3, 0], [0, 0], [0, 0]], dtype=float)
    angles = np.array([0.0, math.radians(30), math.radians(90), math.pi, math.radians(45), math.radians(-30)])
    r, inc, k = w.cast(origins, angles)
    # ray 0: straight at the wall, 2 m, normal incidence
    # ray 1: 30 deg: meets x = 1 at y = tan 30 = 0.577 (on the short wall) after 1 / cos 30 = 1.154701 m
    # ray 2: parallel to both walls: no hit
    # ray 3: from (3, 0) facing -x: 1 m back to the wall on x = 2
    # ray 4: 45 deg: meets x = 1 at y = 1 (inside [0.5, 1.5]) after sqrt(2) m, before x = 2
    # ray 5: -30 deg: passes below the short wall (y < 0), hits x = 2 at 2.309401 m
    np.testing.assert_allclose(r[[0, 1, 3, 4, 5]], [2.0, 1 / math.cos(math.radians(30)), 1.0, math.sqrt(2),
                                                    2 / math.cos(math.radians(30))], rtol=1e-12)
    assert r[2] == np.inf and np.isnan(inc[2]) and k[2] == -1
    np.testing.assert_allclose(inc[[0, 1, 3, 4, 5]], np.radians([0, 30, 0, 45, 30]), atol=1e-9)
    assert k.tolist() == [0, 1, -1, 0, 1, 0]


def test_cast_respects_max_range_and_chunks():
    w = World(np.array([[2.0, -5.0, 2.0, 5.0]]))
    r, _, k = w.cast(np.zeros((2, 2)), np.zeros(2), np.array([1.5, 2.5]))
    assert r[0] == np.inf and k[0] == -1 and r[1] == pytest.approx(2.0)
    # the same wall cut into 1000 pieces: 4e6 pairs per chunk / 1000 segments = 4000 rays per chunk, so
    # 5000 rays take two chunks; every ray still meets x = 2 at 2 / cos(angle)
    y = np.linspace(-10, 10, 1001)
    pieces = World(np.stack([np.full(1000, 2.0), y[:-1], np.full(1000, 2.0), y[1:]], axis=1))
    n = 5000
    ang = np.linspace(-1.2, 1.2, n)
    r_all, _, _ = pieces.cast(np.zeros((n, 2)), ang)
    np.testing.assert_allclose(r_all, 2.0 / np.cos(ang), rtol=1e-12)


# --- world: files ---------------------------------------------------------------------------------------
def test_world_file_round_trip(tmp_path):
    w = scenario_world("thesis-room")
    p = tmp_path / "room.yaml"
    p.write_text(w.to_yaml())
    back = World.load(p)
    assert back.name == "thesis-room"
    np.testing.assert_array_equal(back.segments, w.segments)
    meta = World.from_metadata(w.to_metadata())
    np.testing.assert_array_equal(meta.segments, w.segments)


@pytest.mark.parametrize("text, message", [
    ("segments: [[0, 0, 1]]", "segments[0]"),
    ("segments: [[0, 0, 1, 1], [0, 0, 1, x]]", "segments[1]"),
    ("segments: [[0, 0, 1, 1], [2, 2, 2, 2]]", "zero length"),
    ("segments: [[0, 0, 1, .nan]]", "finite"),
    ("segments: []", "non-empty"),
    ("name: a\n", "missing 'segments'"),
    ("segments: [[0, 0, 1, 1]]\nwalls: []", "unknown top-level keys ['walls']"),
    ("- [0, 0, 1, 1]", "top level must be a mapping"),
    ("segments: [[0, 0, 1, 1]\n", "not valid YAML"),
])
def test_bad_world_files_name_the_file_and_entry(tmp_path, text, message):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(WorldError) as e:
        World.load(p)
    assert message in str(e.value)
    assert str(p) in str(e.value)


def test_missing_world_file(tmp_path):
    with pytest.raises(WorldError, match="does not exist"):
        World.load(tmp_path / "nope.yaml")


# --- world: truth raster -----------------------------------------------------------------------------------
def test_raster_exact_traversal_hand_computed():
    # Cell 0.25 m. Segment (0.1, 0.3) -> (0.3, 0.55): x = 0.1 + 0.2 t, y = 0.3 + 0.25 t.
    # Starts in cell (0, 1); crosses x = 0.25 at t = 0.75 (y = 0.4875 < 0.5) into (1, 1); crosses y = 0.5
    # at t = 0.8 into (1, 2) where it ends. The piece in (1, 1) is only 1.6 cm long (a corner sliver
    # that sampling at c/4 would miss). offset = (floor(0.1/0.25), floor(0.3/0.25)) = (0, 1);
    # rows j = 1, 2 and columns i = 0, 1: row j=1 [T, T], row j=2 [F, T].
    occ, off = World(np.array([[0.1, 0.3, 0.3, 0.55]])).raster(0.25)
    assert off == (0, 1)
    np.testing.assert_array_equal(occ, [[True, True], [False, True]])


def test_raster_margin_and_negative_coordinates():
    # Horizontal wall y = -0.3 from x = -0.6 to 0.4 with 0.5 m cells: j = floor(-0.6) = -1,
    # i from floor(-1.2) = -2 to floor(0.8) = 0. Margin 0.5 m adds one cell all round.
    occ, off = World(np.array([[-0.6, -0.3, 0.4, -0.3]])).raster(0.5, margin_m=0.5)
    assert off == (-3, -2)
    assert occ.shape == (3, 5)
    np.testing.assert_array_equal(np.argwhere(occ), [[1, 1], [1, 2], [1, 3]])


def test_raster_is_on_the_grid_lattice():
    # Points sampled along every wall of the hallway fall, by the grid's own world_to_index, into cells the
    # truth raster marks occupied (the raster and OccupancyGrid share one global lattice).
    from sonarslam.gridmap import OccupancyGrid
    w = scenario_world("thesis-hallway")
    c = 0.035
    occ, (i0, j0) = w.raster(c, margin_m=0.2)
    t = np.linspace(0.0, 1.0, 101)[None, :, None]
    pts = (w.segments[:, None, :2] + t * (w.segments[:, None, 2:] - w.segments[:, None, :2])).reshape(-1, 2)
    ij = OccupancyGrid(cell_size_m=c).world_to_index(pts)
    assert occ[ij[:, 1] - j0, ij[:, 0] - i0].all()


def test_world_name_with_yaml_specials_round_trips(tmp_path):
    w = World(np.array([[0.0, 0.0, 1.0, 0.0]]), "lab: floor #2")
    p = tmp_path / "w.yaml"
    p.write_text(w.to_yaml())
    assert World.load(p).name == "lab: floor #2"


# --- robot and odometry -----------------------------------------------------------------------------------
def test_turn_in_place_then_drive_timing():
    # (0,0) -> (2,0) -> (2,1): 2 m at 0.5 m/s = 4 s, a 90 deg left turn at 0.5 rad/s = pi s, 1 m = 2 s.
    traj = plan_waypoints(np.array([[0, 0], [2, 0], [2, 1]]), 0.5, 0.5)
    assert traj.duration_s == pytest.approx(6 + math.pi)
    p = traj.poses(np.array([2.0, 4.0 + math.pi / 2, 4 + math.pi + 1.0, 100.0]))
    np.testing.assert_allclose(p, [[1, 0, 0], [2, 0, math.pi / 4], [2, 0.5, math.pi / 2], [2, 1, math.pi / 2]],
                               atol=1e-12)


def test_odometry_equals_truth_without_errors():
    traj = plan_waypoints(np.array([[0, 0], [3, 0], [3, 2], [0, 2], [0, 0]]), 0.2, 0.3)
    t = np.arange(0, traj.t_end, 0.05)
    model = OdometryModel(radius_error_left=0, radius_error_right=0, wheelbase_error=0, slip_std=0,
                          ticks_per_rev=0)
    _, odo = simulate_odometry(traj, t, model, np.random.default_rng(0))
    truth = traj.poses(t)
    # Without encoder quantisation the only error is the midpoint rule on the few periods that straddle a
    # switch between driving and turning: at most (0.2 m/s * 0.05 s) * (0.3 rad/s * 0.05 s) / 2 ~ 1e-4 m.
    assert np.abs(odo[:, :2] - truth[:, :2]).max() < 1e-4
    assert np.abs(wrap_angle(odo[:, 2] - truth[:, 2])).max() < 1e-9
    # with 13000 ticks per revolution the error stays within a few ticks (1 tick = 2 pi 0.08 / 13000 = 39 um)
    _, odo_q = simulate_odometry(traj, t, OdometryModel(radius_error_left=0, radius_error_right=0,
                                                        wheelbase_error=0, slip_std=0), np.random.default_rng(0))
    assert np.abs(odo_q[:, :2] - truth[:, :2]).max() < 2e-4
    assert np.abs(wrap_angle(odo_q[:, 2] - truth[:, 2])).max() < 4e-4


def test_unequal_wheel_radii_bend_a_straight_line():
    # 10 m straight. True radii r (1 + e_L), r (1 + e_R) with e_L = +0.001, e_R = -0.001: odometry sees
    # s_L = 10 / 1.001, s_R = 10 / 0.999, so heading = (s_R - s_L) / B = 10 (1/0.999 - 1/1.001) / 0.4
    # = 0.0500000500 rad (a left turn), travelled L = (s_L + s_R) / 2, on an arc of curvature k = heading / L:
    # y = (1 - cos(heading)) / k.
    traj = plan_waypoints(np.array([[0, 0], [10, 0]]), 0.1, 0.3)
    t = np.linspace(0, traj.t_end, 2001)
    model = OdometryModel(radius_error_left=0.001, radius_error_right=-0.001, wheelbase_error=0, slip_std=0,
                          ticks_per_rev=0)
    _, odo = simulate_odometry(traj, t, model, np.random.default_rng(0))
    s_l, s_r = 10 / 1.001, 10 / 0.999
    heading = (s_r - s_l) / 0.4
    arc = (s_l + s_r) / 2
    assert odo[-1, 2] == pytest.approx(heading, rel=1e-9)
    assert odo[-1, 1] == pytest.approx((1 - math.cos(heading)) / (heading / arc), rel=1e-6)
    assert odo[-1, 0] == pytest.approx(math.sin(heading) / (heading / arc), rel=1e-6)


def test_wrong_wheelbase_scales_turns():
    # A 90 deg turn in place with a true wheelbase 2 % longer than the nominal: the wheels roll
    # (pi/2) (1.02 B) / 2 each, odometry divides by B, so it reports 90 * 1.02 = 91.8 deg.
    traj = plan_waypoints(np.array([[0, 0], [1, 0], [1, 1]]), 0.5, 0.5)
    t = np.linspace(0, traj.t_end, 501)
    model = OdometryModel(radius_error_left=0, radius_error_right=0, wheelbase_error=0.02, slip_std=0,
                          ticks_per_rev=0)
    _, odo = simulate_odometry(traj, t, model, np.random.default_rng(0))
    assert odo[-1, 2] == pytest.approx(math.radians(91.8), rel=1e-9)


def test_scenario_odometry_drifts_and_heading_dominates():
    from sonarslam.factors.se2 import between, interpolate_poses
    # 170 s at 80 mm/s = 13.6 m straight along branch A. Default radii errors +-0.05 %: odometry turns at
    # (1/0.9995 - 1/1.0005) / B = 0.001 / 0.4 = 0.0025 rad/m, so after 13.6 m the heading is off by
    # 0.034 rad and the position error is cross-track (0.0025 * 13.6^2 / 2 = 0.231 m), hardly along-track
    # (13.6 (1 - sinc) ~ 13.6 * 0.034^2 / 6 = 2.6 mm). Slip off to see the systematic part alone.
    rec = simulate("thesis-hallway", seed=0, duration_s=170.0, slip_std=0.0)
    truth = interpolate_poses(rec.odom_t, rec.truth_t, rec.truth_pose)
    err = between(truth[-1], rec.odom_pose[-1])      # odometry's end pose in the true end pose's frame
    assert err[2] == pytest.approx(0.034, rel=0.01)
    assert err[1] == pytest.approx(0.0025 * 13.6 ** 2 / 2, rel=0.01)
    assert abs(err[1]) > 30 * abs(err[0])
    # with slip the drift is still there and of the same size (random walk of ~0.01 rad on top)
    noisy = simulate("thesis-hallway", seed=0, duration_s=170.0)
    err_n = between(interpolate_poses(noisy.odom_t[-1:], noisy.truth_t, noisy.truth_pose)[0], noisy.odom_pose[-1])
    assert 0.1 < abs(err_n[1]) < 0.4
    clean = simulate("thesis-hallway", seed=0, duration_scale=0.5, radius_error_left=0.0,
                     radius_error_right=0.0, wheelbase_error=0.0, slip_std=0.0)
    # (truth interpolated at odometry stamps: a turn's start between two 50 Hz truth samples costs up to
    # 0.25 rad/s * 0.01 s = 2.5 mrad and 0.08 m/s * 0.01 s = 0.8 mm)
    truth_c = interpolate_poses(clean.odom_t, clean.truth_t, clean.truth_pose)
    assert np.abs(clean.odom_pose[:, :2] - truth_c[:, :2]).max() < 2e-3
    assert np.abs(wrap_angle(clean.odom_pose[:, 2] - truth_c[:, 2])).max() < 3e-3


# --- sonar ----------------------------------------------------------------------------------------------------
def _fire(world, yaw_deg, ring=None, **kw):
    ring = ring or one_sensor_ring()
    model = SonarModel(**{**dict(rays_per_cone=1, **QUIET), **kw})
    pose = np.array([[0.0, 0.0, math.radians(yaw_deg)]])
    r, counts = simulate_ranges(world, ring, pose, np.array([0]), model, np.random.default_rng(0))
    return r[0], counts


def test_critical_angle_loses_the_echo():
    wall = World(np.array([[2.0, -10.0, 2.0, 10.0]]))
    r20, _ = _fire(wall, 20.0, multipath=False)       # incidence 20 deg < 25 deg: echo at 2 / cos 20
    r30, c30 = _fire(wall, 30.0, multipath=False)     # incidence 30 deg > 25 deg: specular, lost
    assert r20 == pytest.approx(2 / math.cos(math.radians(20)))
    assert np.isnan(r30) and c30["no_echo"] == 1


def test_one_bounce_multipath_gives_the_longer_range():
    # Wall A on x = 2. The axis at 30 deg hits it at (2, 2 tan 30) after d1 = 2 / cos 30 = 2.309401 m,
    # incidence 30 deg (> 25: specular), and is mirrored to 150 deg. Wall B is a 1 m segment centred
    # 1 m further along 150 deg and perpendicular to it, so the bounce meets B at normal incidence after
    # d2 = 1 m and returns along the same path: range d1 + d2 = 3.309401 m. The direct ray passes below B.
    d1 = 2 / math.cos(math.radians(30))
    hit = np.array([2.0, 2 * math.tan(math.radians(30))])
    c = hit + np.array([math.cos(math.radians(150)), math.sin(math.radians(150))])
    along = 0.5 * np.array([math.cos(math.radians(60)), math.sin(math.radians(60))])
    world = World(np.array([[2.0, -10.0, 2.0, 10.0], [*(c - along), *(c + along)]]))
    r, counts = _fire(world, 30.0, multipath=True)
    assert r == pytest.approx(d1 + 1.0, rel=1e-9)
    assert counts["multipath"] == 1
    r_off, _ = _fire(world, 30.0, multipath=False)
    assert np.isnan(r_off)


def test_first_echo_inside_the_cone():
    # A post (short wall x = 1, y in [0.2, 0.3]) off-axis inside a 15 deg cone (atan(0.25) = 14 deg) and a
    # wall at x = 3 on the axis: the reading is the nearer post, by a ray near the cone's edge.
    world = World(np.array([[3.0, -10.0, 3.0, 10.0], [1.0, 0.2, 1.0, 0.3]]))
    r, _ = _fire(world, 0.0, ring=one_sensor_ring(15.0), rays_per_cone=31)
    # rays every 1 deg; x = 1 is hit at y = tan(a): rays at 12..15 deg (tan 12 = 0.213 ... tan 15 = 0.268)
    # hit the post, and the nearest echo is the one closest to its normal: 1 / cos 12 deg = 1.022340 m
    assert r == pytest.approx(1 / math.cos(math.radians(12.0)), rel=1e-9)
    r_axis, _ = _fire(world, 0.0, ring=one_sensor_ring(15.0), rays_per_cone=1)
    assert r_axis == pytest.approx(3.0)


def test_max_range_gives_nan_and_noise_has_the_set_spread():
    wall_far = World(np.array([[7.0, -10.0, 7.0, 10.0]]))
    assert np.isnan(_fire(wall_far, 0.0, ring=ring_from_name("thesis-ez0-5"))[0])   # 7 m > 6.45 m
    wall = World(np.array([[2.0, -10.0, 2.0, 10.0]]))
    n = 4000
    model = SonarModel(rays_per_cone=1, range_noise_std_m=0.01, range_noise_rel=0.005, dropout_prob=0.0)
    r, _ = simulate_ranges(wall, one_sensor_ring(), np.zeros((n, 3)), np.zeros(n, dtype=int), model,
                           np.random.default_rng(1))
    # std = 0.01 + 0.005 * 2 = 0.02 m; the sample std of 4000 draws is within ~2.2 % (1 sigma) of it
    assert np.std(r) == pytest.approx(0.02, rel=0.08)
    assert np.mean(r) == pytest.approx(2.0, abs=0.002)


def test_ez0_quantises_to_one_inch_and_clamps_at_six_inches():
    rec = simulate("thesis-room", seed=2, duration_s=20.0)
    r = rec.range_m[np.isfinite(rec.range_m)]
    assert len(r) > 100
    np.testing.assert_allclose(r / INCH, np.round(r / INCH), atol=1e-9)
    assert r.min() >= 6 * INCH - 1e-12 and r.max() <= 254 * INCH + 1e-12
    wall = World(np.array([[0.05, -1.0, 0.05, 1.0]]))       # 5 cm ahead: the EZ0 reads 6 inches
    r_close, _ = _fire(wall, 0.0, ring=Ring(
        "one-ez0", (Sensor(0, 0, 0, math.radians(15), 6 * INCH, 254 * INCH),)), quantisation_m=INCH,
        clamp_below_min=True)
    assert r_close == pytest.approx(6 * INCH)


def test_dropouts_at_the_set_rate():
    wall = World(np.array([[2.0, -10.0, 2.0, 10.0]]))
    n = 4000
    model = SonarModel(rays_per_cone=1, range_noise_std_m=0.0, range_noise_rel=0.0, dropout_prob=0.3)
    r, counts = simulate_ranges(wall, one_sensor_ring(), np.zeros((n, 3)), np.zeros(n, dtype=int), model,
                                np.random.default_rng(2))
    # binomial: 0.3 +- sqrt(0.3 * 0.7 / 4000) = 0.3 +- 0.0072; allow 4 sigma
    assert abs(np.isnan(r).mean() - 0.3) < 0.03
    assert counts["dropout"] == int(np.isnan(r).sum())


def test_reading_schedule_fires_in_sequence():
    # 20 Hz cycles of 5 sensors: sensor i at k/20 + i/100. Up to 0.1 s: cycles 0 and 1 complete (10 readings)
    # and cycle 2 only reaches sensor 0 at t = 0.1.
    t, s = reading_schedule(0.0, 0.1, 5, 20.0)
    np.testing.assert_allclose(t, np.arange(11) * 0.01, atol=1e-12)
    assert s.tolist() == [0, 1, 2, 3, 4, 0, 1, 2, 3, 4, 0]


# --- scenarios ----------------------------------------------------------------------------------------------
def test_same_seed_same_recording_different_seed_differs():
    a = simulate("loop", seed=5, duration_s=15.0)
    b = simulate("loop", seed=5, duration_s=15.0)
    c = simulate("loop", seed=6, duration_s=15.0)
    for name in ("odom_t", "odom_pose", "range_t", "range_sensor", "range_m", "truth_t", "truth_pose"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.metadata == b.metadata
    assert not np.array_equal(a.odom_pose, c.odom_pose)
    assert not np.array_equal(a.range_m, c.range_m, equal_nan=True)
    np.testing.assert_array_equal(a.truth_pose, c.truth_pose)   # the truth does not depend on the seed


@pytest.mark.parametrize("name", SCENARIOS)
def test_every_scenario_runs_small(name):
    rec = simulate(name, seed=1, duration_s=8.0)
    n_sensors = len(rec.ring)
    # 8 s at 20 Hz: cycles 0..159 complete and cycle 160 fires sensor 0 at t = 8.0
    assert rec.n_readings == 160 * n_sensors + 1
    assert rec.truth_t is not None and rec.truth_t[-1] == pytest.approx(8.0)
    assert rec.metadata["scenario"] == name and rec.metadata["seed"] == 1
    world = World.from_metadata(rec.metadata["world"])
    assert len(world.segments) > 4
    np.testing.assert_allclose(rec.odom_pose[0], rec.truth_pose[0])   # odometry frame = world frame at t0
    np.testing.assert_allclose(rec.truth_pose[0], [0.0, 0.0, 0.0])


def test_full_hallway_is_the_thesis_half_drive():
    rec = simulate("thesis-hallway", seed=0, duration_s=1.0)
    # up branch A to the crossing corridor (14.2 m) and down all of it (26.6 m); 80 mm/s, 20 Hz
    assert rec.ring.name == "thesis-ez0-5"
    assert rec.metadata["sim"]["speed_mps"] == 0.08 and rec.metadata["sim"]["reading_rate_hz"] == 20.0
    from sonarslam.evaluation.sim import get_scenario
    wp = np.array(get_scenario("thesis-hallway").waypoints)
    assert np.hypot(*np.diff(wp, axis=0).T).sum() == pytest.approx(40.8)


def test_ring_override_and_speed_override():
    rec = simulate("thesis-room", ring=ring_from_name("udacity8"), duration_s=5.0, speed_mps=0.5)
    assert rec.ring.name == "udacity8" and rec.metadata["ring"] == "udacity8"
    r = rec.range_m[np.isfinite(rec.range_m)]
    assert not np.allclose(r / INCH, np.round(r / INCH))          # no EZ0 quantisation on another ring
    assert rec.truth_pose[-1, 0] == pytest.approx(2.5)             # 5 s at 0.5 m/s along +x


def test_unknown_scenario_and_parameter_errors():
    with pytest.raises(ScenarioError) as e:
        simulate("hallway")
    for name in SCENARIOS:
        assert name in str(e.value)
    with pytest.raises(ScenarioError, match="speed_mps"):
        simulate("loop", sped_mps=1.0)
    with pytest.raises(ScenarioError, match="duration_scale"):
        simulate("loop", duration_scale=0.0)
    with pytest.raises(ScenarioError, match="dropout_prob"):
        simulate("loop", duration_s=1.0, dropout_prob=1.5)


@pytest.mark.parametrize("name", SCENARIOS)
def test_shipped_world_files_match_the_scenarios(name):
    # evaluation/sim/worlds/*.yaml are what the C++ robot server's plant reads; they must not go stale
    # (regenerate with `python -m sonarslam.evaluation.sim`).
    from pathlib import Path

    import sonarslam.evaluation.sim as sim
    shipped = World.load(Path(sim.__file__).with_name("worlds") / f"{name}.yaml")
    assert shipped.name == name
    np.testing.assert_array_equal(shipped.segments, scenario_world(name).segments)
