"""Wall frames (pipeline/backends/graph/heading.py) and the builder's heading factors and loop check."""
import types

import numpy as np
import pytest

from sonarslam.evaluation.sim import simulate
from sonarslam.evaluation.metrics import ate_rmse
from sonarslam.evaluation.sim.robot import OdometryModel
from sonarslam.pipeline.backends import graph
from sonarslam.pipeline.backends.graph.builder import GraphBuilder
from sonarslam.pipeline.backends.graph.config import HeadingConfig
from sonarslam.pipeline.backends.graph import heading
from sonarslam.pipeline.backends.graph.heading import wall_frame, wall_frame_calibration, wall_runs, wrap_quarter
from sonarslam.pipeline.config import Config, apply_overrides
from sonarslam.factors.se2 import interpolate_poses


def _trail(angle: float, length: float, offset: np.ndarray, n: int, rng, noise: float = 0.005) -> np.ndarray:
    t = np.linspace(0.0, length, n)
    u = np.array([np.cos(angle), np.sin(angle)])
    return offset + t[:, None] * u + rng.normal(0.0, noise, (n, 2))


def _runs(*trails):
    pts = np.vstack(trails)
    sensor = np.concatenate([np.full(len(tr), s) for s, tr in enumerate(trails)])
    return pts, sensor, np.zeros(len(pts))


def test_wrap_quarter_folds_into_minus_to_plus_45_degrees():
    assert wrap_quarter(0.1) == pytest.approx(0.1)
    assert wrap_quarter(0.1 + np.pi / 2) == pytest.approx(0.1)
    assert wrap_quarter(-0.1 - 3 * np.pi / 2) == pytest.approx(-0.1)
    assert -np.pi / 4 <= wrap_quarter(np.pi / 4) < np.pi / 4


def test_perpendicular_walls_give_one_frame_and_an_oblique_run_is_left_out():
    rng = np.random.default_rng(0)
    hc = HeadingConfig(enabled=True)
    a = 0.2
    pts, sensor, heading = _runs(_trail(a, 2.0, np.array([0.0, 1.0]), 25, rng),
                                 _trail(a + np.pi / 2, 1.5, np.array([3.0, -1.0]), 20, rng),
                                 _trail(a + 0.6, 0.6, np.array([1.0, -2.0]), 8, rng))
    frame = wall_frame(pts, sensor, heading, hc)
    assert frame is not None
    psi, sigma = frame
    assert psi == pytest.approx(a, abs=0.01)
    assert sigma == pytest.approx(hc.run_sigma_rad / np.sqrt(2))


def test_walls_that_do_not_meet_at_right_angles_give_no_frame():
    rng = np.random.default_rng(1)
    pts, sensor, heading = _runs(*[_trail(a, 1.5, np.array([0.0, 2.0 * s]), 20, rng)
                                   for s, a in enumerate((0.0, 0.5, 1.0))])
    assert wall_frame(pts, sensor, heading, HeadingConfig(enabled=True)) is None


def test_a_trail_drawn_while_the_robot_turns_is_no_run():
    rng = np.random.default_rng(2)
    hc = HeadingConfig(enabled=True)
    tr = _trail(0.0, 2.0, np.zeros(2), 25, rng)
    angles, _ = wall_runs(tr, np.zeros(25, int), np.zeros(25), hc)
    assert len(angles) == 1
    angles, _ = wall_runs(tr, np.zeros(25, int), np.linspace(0.0, 3 * hc.max_run_turn_rad, 25), hc)
    assert len(angles) == 0


@pytest.mark.skipif(heading._candidate_runs_compiled is None, reason="numba is not installed")
@pytest.mark.parametrize("seed", range(6))
def test_the_compiled_run_finder_returns_the_ranges_of_the_numpy_one(seed):
    # random polylines with corners, gaps beyond max_gap_m, a zero-length chord and headings that cross
    # +-pi (numpy's unwrap at its boundary): the same ranges, in the same order
    rng = np.random.default_rng(seed)
    hc = HeadingConfig(enabled=True)
    pts = [np.zeros(2)]
    for _ in range(300):
        step = rng.normal(0.0, 0.05, 2) + (0.08 * np.array([np.cos(rng.uniform(0, 6.3)), 0.0])
                                          if rng.random() < 0.1 else 0.0)
        pts.append(pts[-1] + (step if rng.random() > 0.03 else rng.normal(0.0, 1.5, 2)))
    p = np.array(pts)
    p[40:45] = p[40]                                     # repeated points: a chord of length 0
    h = np.pi - 0.3 + np.cumsum(rng.normal(0.0, 0.05, len(p)))
    h = (h + np.pi) % (2 * np.pi) - np.pi                # wrapped, crossing the boundary
    h[100] = h[99] + np.pi                               # a jump of exactly pi
    args = (float(hc.max_gap_m), float(hc.inlier_m), int(hc.min_points), 0.2, 0.3)
    want = heading._candidate_runs_python(p, h, *args)
    got = heading._candidate_runs_compiled(np.ascontiguousarray(p), np.ascontiguousarray(h), *args)
    assert len(want) > 3
    np.testing.assert_array_equal(got, want)


@pytest.fixture(scope="module")
def hallway_run():
    rec = simulate("thesis-hallway", seed=1, duration_s=120.0)
    cfg = apply_overrides(Config(backend="graph"), {"graph": {"heading": {"enabled": True}}})
    submaps = graph.build_submaps(rec, cfg)
    return rec, cfg, submaps


def test_wall_frames_of_the_simulated_hallway_agree_with_its_axis_aligned_walls(hallway_run):
    rec, _, submaps = hallway_run
    framed = [s for s in submaps if s.wall_frame is not None]
    assert len(framed) >= len(submaps) // 3
    truth = interpolate_poses(np.array([s.t_anchor for s in framed]), rec.truth_t, rec.truth_pose)
    odo_err = np.array([s.anchor_odom[2] for s in framed]) - truth[:, 2]
    # the walls are at 0 and 90 deg: the true heading plus the frame measured in the (odometry) anchor frame,
    # less the odometry's own heading error, folds to zero
    err = np.array([wrap_quarter(t + s.wall_frame[0] + e) for t, s, e in zip(truth[:, 2], framed, odo_err)])
    assert np.median(np.abs(err)) < np.radians(1.5)
    assert np.mean(np.abs(err) < np.radians(5.0)) > 0.9


def test_the_heading_filter_learns_a_drift_and_gates_a_frame_off_by_more_than_its_sigmas():
    from sonarslam.pipeline.backends.graph.heading import HeadingTracker
    hc = HeadingConfig(enabled=True)
    h = HeadingTracker(hc, 0.1)
    step = types.SimpleNamespace(distance_m=2.0, rotation_rad=0.0, wall_frame=(0.0, 0.01))
    h.first(np.zeros(3), step)
    est, drift = np.zeros(3), 0.05                   # the odometry turns 0.05 rad/m that the walls do not
    for _ in range(15):
        est = est + np.array([0.0, 0.0, drift * 2.0])
        est, factor, reason = h.step(est, step, np.diag([1e-6, 1e-6, 1e-6]), None)
        assert factor is not None and reason == ""
    assert h.drift == pytest.approx(-drift, abs=0.005)
    assert abs(est[2]) < 0.01
    far = types.SimpleNamespace(distance_m=2.0, rotation_rad=0.0, wall_frame=(0.5, 0.01))
    _, factor, reason = h.step(est + np.array([0.0, 0.0, drift * 2.0]), far, np.diag([1e-6, 1e-6, 1e-6]), None)
    assert factor is None and reason == "heading_beyond_residual"


def test_heading_factors_enter_the_graph_and_keep_the_hallway_on_track(hallway_run):
    rec, cfg, submaps = hallway_run
    b = graph.build_graph(submaps, cfg, recording=rec)
    assert b.graph.counts()["heading"] >= len([s for s in submaps if s.wall_frame is not None]) // 2
    sol = b.solve()
    truth = interpolate_poses(np.array([s.t_anchor for s in submaps]), rec.truth_t, rec.truth_pose)
    yaw_err = np.abs(np.angle(np.exp(1j * (sol.poses[:, 2] - truth[:, 2]))))
    assert np.max(yaw_err) < np.radians(3.0)


def test_a_loop_whose_yaw_contradicts_the_wall_frames_is_refused():
    cfg = apply_overrides(Config(backend="graph"), {"graph": {"heading": {"enabled": True, "transfer_submaps": 0}}})
    h = GraphBuilder(cfg).heading
    sms = [types.SimpleNamespace(wall_frame=(0.1, 0.03), path_m=0.0),
           types.SimpleNamespace(wall_frame=(0.3, 0.03), path_m=20.0)]
    est = [np.zeros(3), np.zeros(3)]
    # theta_1 - theta_0 = psi_0 - psi_1 = -0.2 rad, modulo a quarter turn
    assert h.walls_agree(sms, est, 0, 1, -0.2)
    assert h.walls_agree(sms, est, 0, 1, -0.2 + np.pi / 2)
    assert not h.walls_agree(sms, est, 0, 1, 0.2)
    sms[1].wall_frame = None                # an unknown frame decides nothing
    assert h.walls_agree(sms, est, 0, 1, 0.2)


def test_a_neighbours_wall_frame_serves_through_the_estimate_with_a_wider_sigma():
    cfg = apply_overrides(Config(backend="graph"), {"graph": {"heading": {"enabled": True, "transfer_submaps": 1}}})
    h = GraphBuilder(cfg).heading
    sms = [types.SimpleNamespace(wall_frame=(0.1, 0.03), path_m=0.0),
           types.SimpleNamespace(wall_frame=None, path_m=2.0),
           types.SimpleNamespace(wall_frame=None, path_m=4.0)]
    est = [np.zeros(3), np.array([2.0, 0.0, 0.25]), np.array([4.0, 0.0, 0.5])]
    psi, sigma = h.frame_near(sms, est, 1)
    assert psi == pytest.approx(0.1 - 0.25)
    assert sigma > 0.03
    assert h.frame_near(sms, est, 2) is None     # two submaps away: beyond transfer_submaps


def test_a_side_looking_sensor_may_turn_more_along_its_run():
    from sonarslam.pipeline.backends.graph.heading import side_looking
    assert list(side_looking(np.array([0.0, np.pi / 2, -np.pi / 2, 0.5, -2.9]))) == [False, True, True, False, False]
    rng = np.random.default_rng(3)
    hc = HeadingConfig(enabled=True)
    tr = _trail(0.0, 2.0, np.zeros(2), 25, rng)
    turning = np.linspace(0.0, 0.5 * (hc.max_run_turn_rad + hc.side_run_turn_rad), 25)
    side = np.array([True])
    assert len(wall_runs(tr, np.zeros(25, int), turning, hc, side)[0]) == 1
    assert len(wall_runs(tr, np.zeros(25, int), turning, hc, ~side)[0]) == 0


def test_auto_keeps_the_wall_frames_unless_the_run_without_predicts_held_out_readings_significantly_better():
    from sonarslam.pipeline.heldout import heldout_log_likelihood, paired_difference
    rec = simulate("thesis-room", seed=0, duration_s=150.0)
    base = Config(backend="graph")
    assert base.graph.heading.enabled == "auto"
    res = graph.run(rec, base)
    sel = res.extra["heading_selection"]
    runs = {name: graph.run_once(rec, graph.with_heading(base, name == "on")) for name in ("off", "on")}
    scores = {name: heldout_log_likelihood(rec, r.t, r.poses, base) for name, r in runs.items()}
    for name, r in runs.items():
        assert sel[name]["heldout_mean_ll"] == scores[name].mean_ll
        assert sel[name]["scored"] > 500
    paired = paired_difference(scores["off"], scores["on"])
    assert sel["on_minus_off"] == paired.as_dict()
    assert paired.blocks >= 7 and paired.readings > 500 and paired.se > 0
    best = "off" if paired.z <= -base.graph.heading.auto_off_min_z else "on"
    assert sel["chosen"] == best
    assert np.array_equal(res.poses, runs[best].poses)
    assert "heading_select" in res.timings_s
    # online (and live) mapping runs without wall frames, and says nothing of a choice
    online = graph.run(rec, apply_overrides(base, {"graph": {"solver": {"online": True}}}))
    assert "heading_selection" not in online.extra and online.extra["factors"].get("heading", 0) == 0


@pytest.mark.slow
def test_auto_keeps_the_wall_frames_out_of_a_building_whose_walls_do_not_meet_at_right_angles():
    # benchmarks/bench_heading.py's five-sided corridor ring: with the frames forced on the map bends
    # (measured 2.0 m ATE against 0.013 m); auto must choose the run without them.
    import importlib.util
    from pathlib import Path
    from sonarslam.evaluation.metrics import ate_rmse
    from sonarslam.evaluation.sim import scenarios as S
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_heading.py"
    spec = importlib.util.spec_from_file_location("bench_heading", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    sc, _ = bench.pentagon()
    S._SCENARIOS.setdefault("pentagon", sc)
    rec = S.simulate("pentagon", seed=0)
    res = graph.run(rec, Config(backend="graph"))
    sel = res.extra["heading_selection"]
    assert sel["chosen"] == "off", sel
    assert sel["off"]["heldout_mean_ll"] > sel["on"]["heldout_mean_ll"] + 0.5
    assert sel["on_minus_off"]["z"] <= -2 * Config().graph.heading.auto_off_min_z     # far beyond the noise
    assert ate_rmse(res.t, res.poses, rec.truth_t, rec.truth_pose) < 0.05


def _frames_under(drift: float, rotation_scale: float, n: int, rng, frame_noise: float = 0.02, building=0.3):
    """Submaps 2 m apart along a winding drive, each with the wall frame a rectilinear building (frame
    ``building``) gives in its anchor's raw-odometry frame, the raw odometry's heading being wrong by a
    drift ``drift`` [rad/m] and a rotation scale ``rotation_scale`` (the calibration that corrects it);
    uniform random frames where ``building`` is None. Returns (submaps, odom_t, odom_pose)."""
    y = np.cumsum(rng.uniform(-1.0, 1.2, n))               # raw odometry heading, unwrapped
    s_mid = 2.0 * np.arange(n) + 1.0
    heading = y + rotation_scale * (y - y[0]) + drift * s_mid     # the truth (correct_odometry's model)
    subs = []
    for k in range(n):
        psi = (rng.uniform(-np.pi, np.pi) if building is None
               else building - heading[k] + rng.normal(0.0, frame_noise))
        subs.append(types.SimpleNamespace(wall_frame=(wrap_quarter(psi), 0.03), t_anchor=float(k),
                                          path_m=s_mid[k] - 1.0, end_path_m=s_mid[k] + 1.0))
    return subs, np.arange(n, dtype=float), np.c_[np.zeros((n, 2)), np.angle(np.exp(1j * y))]


@pytest.mark.parametrize("drift, rotation_scale", [(0.057, -0.01), (-0.02, 0.03), (0.0, 0.0)])
def test_the_wall_frame_search_finds_the_calibration_that_aligns_the_frames(drift, rotation_scale):
    subs, t, pose = _frames_under(drift, rotation_scale, 120, np.random.default_rng(1))
    c, info = wall_frame_calibration(subs, t, pose, 0.1, 0.05, 0.03, 10)
    assert c is not None, info
    assert c[0] == pytest.approx(drift, abs=2 * info["drift_step_rad_per_m"])
    assert c[1] == 0.0
    assert c[2] == pytest.approx(rotation_scale, abs=0.01)
    assert info["rayleigh"] > info["threshold"]


def test_the_wall_frame_search_believes_nothing_of_random_frames_or_too_few():
    subs, t, pose = _frames_under(0.05, 0.0, 120, np.random.default_rng(2), building=None)
    c, info = wall_frame_calibration(subs, t, pose, 0.1, 0.05, 0.03, 10)
    assert c is None and info["reason"] == "frames_do_not_agree"
    subs, t, pose = _frames_under(0.05, 0.0, 8, np.random.default_rng(3))
    c, info = wall_frame_calibration(subs, t, pose, 0.1, 0.05, 0.03, 10)
    assert c is None and info == {"wall_frames": 8, "reason": "too_few_wall_frames"}


def _square_ring(laps: int, radius_error: float):
    """A rectilinear corridor ring (6 m sides, 2.4 m wide, a niche and a pillar per side) driven ``laps``
    times, wheels whose radii differ by 2 ``radius_error`` (odometry heading drift 2 e / wheelbase rad/m)."""
    from sonarslam.evaluation.sim import scenarios as S
    side, half = 6.0, 1.2
    corners = [(0.0, 0.0), (side, 0.0), (side, side), (0.0, side)]

    def world():
        segs: list = []
        for k in range(4):
            a, b = np.array(corners[k]), np.array(corners[(k + 1) % 4])
            u = (b - a) / side
            n = np.array([u[1], -u[0]])                       # the right normal: outside the ring
            segs += S._wall(tuple(a - half * u + half * n), tuple(b + half * u + half * n), -1,
                            [("recess", 2.0 + 0.5 * k, 0.9, 0.3), ("pillar", 4.5, 0.3, 0.2)])
            segs += S._wall(tuple(a + half * u - half * n), tuple(b - half * u - half * n), +1)
        return S._world(segs, "square-ring")

    lap = corners[1:] + corners[:1]
    return S.Scenario("square-ring", world, corners[:1] + lap * laps, "pioneer-front8",
                      {"speed_mps": 0.3, "radius_error_left": radius_error, "radius_error_right": -radius_error})


def test_the_wall_frame_search_finds_the_simulated_wheel_drift_and_the_graph_starts_there():
    """A square corridor ring driven six times with wheels that make the odometry heading drift at
    (e_L - e_R) / wheelbase rad/m on a straight leg (evaluation/sim/robot.py): the search over the wall
    frames finds the drift that removes it, and the builder starts from it; the hallway, with its two
    stretches, is too little to believe and starts at zero."""
    from sonarslam.evaluation.sim import scenarios as S
    sc = _square_ring(6, 0.004)
    S._SCENARIOS.setdefault(sc.name, sc)
    rec = S.simulate(sc.name, seed=0)
    cfg = apply_overrides(Config(backend="graph"), {"graph": {"heading": {"enabled": True}}})
    builder = graph.build_graph(graph.build_submaps(rec, cfg), cfg, recording=rec)
    search = builder.calibration_search
    truth = -(2 * 0.004) / OdometryModel.wheelbase_m
    assert search["rayleigh"] > search["threshold"], search
    assert search["drift_rad_per_m"] == pytest.approx(truth, abs=2e-3)
    assert builder.c_init[0] == search["drift_rad_per_m"]
    # the whole run fuses its submaps again under the search's calibration and maps the ring (on a ring
    # driven one way drift and rotation scale trade off, so the run's drift is not the test: its ATE is)
    res = graph.run_once(rec, cfg)
    assert res.extra["calibration_wall_search"]["drift_rad_per_m"] == search["drift_rad_per_m"]
    ate = ate_rmse(res.t, res.poses, rec.truth_t, rec.truth_pose)
    assert ate < 0.05 and ate < 0.1 * ate_rmse(rec.odom_t, rec.odom_pose, rec.truth_t, rec.truth_pose)
    hall = simulate("thesis-hallway", seed=0)
    b = graph.build_graph(graph.build_submaps(hall, cfg), cfg, recording=hall)
    assert b.calibration_search["reason"] == "frames_do_not_agree" and not np.any(b.c_init)
    off = apply_overrides(cfg, {"graph": {"odometry": {"calibration_from_walls": False}}})
    assert graph.build_graph(graph.build_submaps(hall, off), off, recording=hall).calibration_search is None


def test_submaps_cut_without_fusing_give_the_same_cuts_and_wall_frames(hallway_run):
    rec, cfg, submaps = hallway_run
    bare = graph.build_submaps(rec, cfg, fuse=False)
    assert [(s.start, s.stop, s.path_m, s.end_path_m, s.t_anchor) for s in bare] == \
        [(s.start, s.stop, s.path_m, s.end_path_m, s.t_anchor) for s in submaps]
    assert [s.wall_frame for s in bare] == [s.wall_frame for s in submaps]
    assert all(len(s.points) == 0 and not s.lines and s.logodds.shape == (1, 1) for s in bare)


def test_with_heading_factors_the_map_yaw_is_theirs_and_the_result_starts_at_the_odometry_start():
    # The heading factors all measure against the building frame of the first wall frame; with the first
    # anchor's yaw held (the prior's 0.001 rad) that frame's error bends the map, with it free the frame is
    # their consensus and the solution is turned back rigidly onto the start.
    from sonarslam.pipeline.backends.graph.builder import FREE_YAW_SIGMA_RAD
    from sonarslam.factors.se2 import between
    rec = simulate("thesis-room", seed=1, duration_s=200.0)
    cfg = Config(backend="graph")
    assert cfg.graph.heading.free_building_frame
    cap = {}
    orig = graph.finish

    def finish(original, recording, submaps, builder, solution, *a, **k):
        cap["builder"], cap["solution"] = builder, solution
        return orig(original, recording, submaps, builder, solution, *a, **k)

    graph.finish = finish
    try:
        on = graph.run_once(rec, graph.with_heading(cfg, True))
        b_on, s_on = cap["builder"], cap["solution"]
        off = graph.run_once(rec, graph.with_heading(cfg, False))
        b_off = cap["builder"]
    finally:
        graph.finish = orig
    prior = lambda b: next(r for r in b.graph.records if r.kind == "prior")
    assert on.extra["factors"]["heading"] > 0
    assert np.sqrt(prior(b_on).covariance[2, 2]) == FREE_YAW_SIGMA_RAD
    assert np.sqrt(prior(b_off).covariance[2, 2]) == cfg.graph.solver.prior_sigma_yaw_rad
    anchors = np.array(on.extra["anchor_poses"])
    assert np.allclose(anchors[0], on.extra["anchor_odom"][0], atol=1e-12)      # on the start exactly
    solved = np.asarray(s_on.poses)
    assert abs(solved[0, 2] - anchors[0, 2]) > 1e-4            # the solve did turn the map (its frame's error)
    assert np.allclose(between(anchors[:-1], anchors[1:]), between(solved[:-1], solved[1:]), atol=1e-9)
    assert np.allclose(on.poses[0], rec.odom_pose[0], atol=1e-9)
    # off: the prior holds anchor 0 and nothing is turned
    assert np.array_equal(np.array(off.extra["anchor_poses"]), b_off.on_start(np.array(off.extra["anchor_poses"])))
