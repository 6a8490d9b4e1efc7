"""The graph back-end end to end on short simulated runs (real GTSAM, real sonar model)."""
import numpy as np
import pytest

from sonarslam.evaluation.sim import SCENARIOS, simulate
from sonarslam.pipeline.backends import graph
from sonarslam.pipeline.backends.graph.config import InjectedLoop
from sonarslam.pipeline.backends.graph.local_map import local_map
from sonarslam.pipeline.backends.graph.matching import inflated, loop_search_params, match_params, reframe
from sonarslam.pipeline.backends.graph.odometry_prep import correct_yaw_bias, despike_odometry
from sonarslam.pipeline.backends.graph.submaps import spaced_readings
from sonarslam.pipeline.config import Config
from sonarslam.factors.se2 import compose


def small_config(**graph_overrides):
    """Config() with graph keys set as section__key=value (e.g. submaps__max_distance_m=0.5)."""
    cfg = Config()
    for k, v in graph_overrides.items():
        section, key = k.split("__")
        setattr(getattr(cfg.graph, section), key, v)
    return cfg


@pytest.fixture(scope="module")
def hallway():
    return simulate("thesis-hallway", seed=3, duration_s=40.0)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_runs_on_every_scenario(scenario):
    rec = simulate(scenario, seed=1, duration_s=25.0)
    res = graph.run(rec, small_config())
    assert res.backend == "graph"
    assert res.poses.shape == rec.odom_pose.shape and np.all(np.isfinite(res.poses))
    assert np.array_equal(res.t, rec.odom_t)
    ex = res.extra
    assert ex["nodes"] == ex["submaps"] >= 1
    assert ex["factors"]["prior"] == 1 and ex["factors"]["odometry"] == ex["nodes"] - 1
    for key in ("loop_closures_accepted", "loop_closures_rejected", "optimizer_iterations", "final_error",
                "registration_rejected"):
        assert key in ex
    # the final map fuses one reading per sensor per render_reading_spacing of motion; the rest are counted
    assert res.counts["rendered"] + res.counts["masked_out"] == res.counts["used"]
    assert not res.grid.empty


def test_fixed_seed_gives_identical_trajectories(hallway):
    a = graph.run(hallway, small_config())
    b = graph.run(simulate("thesis-hallway", seed=3, duration_s=40.0), small_config())
    assert np.array_equal(a.poses, b.poses)
    assert np.array_equal(a.grid.logodds, b.grid.logodds)


@pytest.mark.slow
def test_online_isam2_mode_runs():
    """ISAM2 (one update per submap, in time order) ends at the batch optimum of the same graph: the thesis
    room, 22 submaps with 4 loops; the batch LM is run on the factors the online run built, from the
    ISAM2 estimate (same calibration variable, joint solver). Measured: 2.3 cm, 0.25 deg, error 0.7 %
    above the batch minimum (ISAM2 relinearises only past its threshold, so it stops a little short)."""
    rec = simulate("thesis-room", seed=0)
    cfg = small_config(solver__online=True)
    builder = graph.build_graph(graph.build_submaps(rec, cfg), cfg, recording=rec)
    online = builder.solve()
    assert builder.isam is not None and len(builder.submaps) == 22 and builder.loops_added >= 3
    s = cfg.graph.solver
    batch = builder.graph.optimize(s.max_iterations, s.relative_error_tol, initial=online.poses,
                                   initial_calibration=online.calibration, calibration_solver="joint")
    d = batch.poses - online.poses
    assert np.max(np.hypot(d[:, 0], d[:, 1])) < 0.05
    assert np.max(np.abs((d[:, 2] + np.pi) % (2 * np.pi) - np.pi)) < np.radians(0.5)
    assert batch.final_error <= online.final_error * (1 + 1e-9)
    assert online.final_error < 1.05 * batch.final_error
    # and graph.run's online mode is that estimate (the anchors of its one pass)
    res = graph.run(rec, cfg)
    assert res.extra["online"] is True
    np.testing.assert_allclose(res.extra["anchor_poses"], online.poses, atol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("front_end, ate_bound_m, min_loops", [
    ("icp", 0.06, 5),     # measured: ATE 0.032 m, 16 loops (correlative: 0.026 m, 10 loops)
    # KISS-ICP's voxel map suits dense scans: on sparse sonar points it closes few loops here (measured
    # 1, ATE 0.60 m), so its bound is "better than the odometry" (ATE 0.87 m) through a loop it closed.
    ("kiss", 0.75, 1),
])
def test_other_front_ends_run(front_end, ate_bound_m, min_loops):
    """The ICP front-ends close loops on the simulated loop (548 s, odometry ATE 0.87 m) and bring the
    trajectory within a stated bound of the truth."""
    from sonarslam.evaluation.metrics import ate_rmse
    rec = simulate("loop", seed=0)
    assert ate_rmse(rec.odom_t, rec.odom_pose, rec.truth_t, rec.truth_pose) > 0.8
    res = graph.run(rec, small_config(matching__front_end=front_end))
    assert res.extra["registration"] == front_end
    assert res.extra["loop_closures_accepted"] >= min_loops
    assert ate_rmse(res.t, res.poses, rec.truth_t, rec.truth_pose) < ate_bound_m


def test_submaps_respect_the_limits(hallway):
    cfg = small_config(submaps__maturity_readings=100, submaps__max_distance_m=0.5)
    sms = graph.build_submaps(hallway, cfg)
    assert sms[0].start == 0 and sms[-1].stop == hallway.n_readings
    assert all(a.stop == b.start for a, b in zip(sms, sms[1:]))
    assert all(s.n_used <= 100 for s in sms)
    assert all(s.distance_m <= 0.5 + 0.01 for s in sms[1:])   # one odometry step of slack


def test_correct_poses_exact_at_anchors_and_identity_without_correction():
    # Anchors at t = 0, 1, 2 on a straight line; odometry at 5 stamps.
    t_anchor = np.array([0.0, 1.0, 2.0])
    anchor_odom = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], float)
    t = np.array([0.0, 0.5, 1.0, 1.5, 2.0])
    odom = np.c_[t, np.zeros(5), np.zeros(5)]
    # no correction: poses unchanged
    assert np.allclose(graph.correct_poses(t, odom, t_anchor, anchor_odom, anchor_odom), odom)
    # anchor 1 moved by +0.1 in y: halfway between anchors 0 and 1 the pose moves by 0.05 (linear blend)
    opt = anchor_odom + [[0, 0, 0], [0, 0.1, 0], [0, 0, 0]]
    out = graph.correct_poses(t, odom, t_anchor, anchor_odom, opt)
    assert np.allclose(out[:, 1], [0.0, 0.05, 0.1, 0.05, 0.0])
    # a rotated anchor carries the odometry since it: pose = opt (+) (odom_k^-1 (+) odom)
    opt2 = anchor_odom.copy()
    opt2[2] = [2.0, 0.0, 0.3]
    out2 = graph.correct_poses(np.array([3.0]), np.array([[3.0, 0, 0]]), t_anchor, anchor_odom, opt2)
    assert np.allclose(out2[0], compose(opt2[2], np.array([1.0, 0, 0])))


def ate(rec, res):
    from sonarslam.evaluation.metrics import ate_rmse
    return ate_rmse(res.t, res.poses, rec.truth_t, rec.truth_pose)


def test_injected_false_loop_is_rejected_on_a_simulated_run():
    # 120 s of the hallway (9.6 m of corridor); the false loop claims that the submaps at 10 % and 90 %
    # of the run are at the same place (they are ~7 m apart) with a confident 3 cm / 0.01 rad factor.
    rec = simulate("thesis-hallway", seed=0, duration_s=120.0)
    clean = graph.run(rec, small_config())
    cfg = small_config(loops__debug_injected=[InjectedLoop(from_fraction=0.1, to_fraction=0.9)])
    bad = graph.run(rec, cfg)
    assert bad.extra["loop_closures_injected"] == 1 and bad.extra["factors"]["loop"] >= 1
    assert bad.extra["injected_loop_weights"][0] < 0.01   # the Cauchy kernel switched it off
    assert bad.extra["loop_closures_downweighted"] >= 1
    assert ate(rec, bad) <= 2.0 * ate(rec, clean)


def test_spaced_readings_keeps_one_per_sensor_per_spacing():
    # 2 sensors, readings alternate; path 0, 0.01, ..., 0.09 m at readings 0..9 (no rotation).
    # Spacing 0.04 m: bins floor(d / 0.04): sensor 0 (d = 0, .02, .04, .06, .08) -> bins 0,0,1,1,2 ->
    # keeps readings 0, 4, 8; sensor 1 (d = .01, .03, .05, .07, .09) -> bins 0,0,1,1,2 -> keeps 1, 5, 9.
    class R:
        range_sensor = np.array([0, 1] * 5)
    d = np.arange(10) * 0.01
    keep = spaced_readings(R, np.ones(10, bool), d, np.zeros(10), 0.04, 0.0)
    assert np.flatnonzero(keep).tolist() == [0, 1, 4, 5, 8, 9]
    # Reading 4 unused: sensor 0's used readings 0, 2, 6, 8 have bins 0, 0, 1, 2 -> keeps 0, 6, 8.
    used = np.ones(10, bool)
    used[4] = False
    assert np.flatnonzero(spaced_readings(R, used, d, np.zeros(10), 0.04, 0.0)).tolist() == [0, 1, 5, 6, 8, 9]


def test_local_map_sums_log_odds_in_the_reference_frame():
    # Two one-cell submaps (c = 0.1 m) with +2 at their anchor cell's centre (0.05, 0.05): anchors at
    # (0, 0) and (0.1, 0) in the reference frame -> cells (0, 0) and (1, 0) hold 2 each; a third submap
    # at (0, 0) adds -3 to cell (0, 0) -> -1 there.
    def sm(val):
        return graph.Submap(0, 0, 1, 0.0, np.zeros(3), 0.0, 0.0, np.array([[val]], np.float32), (0, 0),
                            np.zeros((0, 2)), 1, 0.0, 0.0)
    lm = local_map([sm(2.0), sm(2.0), sm(-3.0)], np.array([[0, 0, 0], [0.1, 0, 0], [0, 0, 0.0]]), 0.1)
    pts = np.array([[0.05, 0.05], [0.15, 0.05]])
    i, j = np.floor(pts / 0.1).astype(int).T - np.array(lm.offset)[:, None]
    assert np.allclose(lm.logodds[j, i], [-1.0, 2.0])
    assert np.allclose(lm.points(1.5), [[0.15, 0.05]])
    assert lm.known_at(np.array([[0.05, 0.05], [5.0, 5.0]])).tolist() == [True, False]


def test_loop_window_grows_with_the_path_since_the_last_tie():
    # loop_drift_xy_per_m 0.04, loop_drift_yaw_per_m 0.006, clipped to [0.3, 2.0] m and [0.06, 0.25] rad
    cfg = small_config()
    base = match_params(cfg.graph, 0.035, sequential=False)
    p = loop_search_params(cfg.graph, base, 20.0)     # 0.8 m, 0.12 rad
    assert np.isclose(p.window_xy_m, 0.8) and np.isclose(p.window_yaw_rad, 0.12)
    assert np.isclose(p.prior_sigma_xy_m, 0.4)
    assert np.isclose(loop_search_params(cfg.graph, base, 1.0).window_xy_m, 0.3)
    assert np.isclose(loop_search_params(cfg.graph, base, 1000.0).window_yaw_rad, 0.25)


def test_loop_closes_on_the_second_lap():
    # The loop scenario up to 60 % (one lap and a fifth): the second lap's first submaps match the first
    # lap's, the Cauchy-weighted loops hold, and the trajectory error is a fraction of the odometry's.
    from sonarslam.pipeline.backends import BACKENDS
    rec = simulate("loop", seed=0, duration_scale=0.6)
    res = graph.run(rec, small_config())
    odo = BACKENDS["odometry"](rec, small_config())
    assert res.extra["loop_closures_accepted"] >= 1
    assert ate(rec, res) < 0.3 * ate(rec, odo)
    # every query lists what it searched (evaluation/loops.py scores the reach): each loop's old submap
    # among its query's targets, the running estimate of the query in each target's frame, the window
    reach = {e["k"]: e for e in res.extra["loop_reach"]}
    assert [e["k"] for e in res.extra["loop_reach"]] == sorted(reach)
    for e in reach.values():
        assert all(0 <= i < e["k"] for i in e["targets"]) and len(e["relative"]) == len(e["targets"])
        assert e["window_xy_m"] > 0 and e["window_yaw_rad"] > 0
    for lp in res.extra["loops"]:
        assert lp["i"] in reach[lp["j"]]["targets"]


def test_pose_graph_for_the_g2o_export(hallway):
    res = graph.run(hallway, small_config())
    poses, edges = res.pose_graph
    assert np.allclose(poses, np.array(res.extra["anchor_poses"]))
    f = res.extra["factors"]
    assert len(edges) == sum(v for k, v in f.items() if k != "prior")
    for i, j, d, info in edges:
        assert 0 <= i < j < len(poses) and info.shape == (3, 3)
        assert np.all(np.linalg.eigvalsh(info) > 0)


def test_inflated_adds_independent_noise_in_quadrature():
    # cov = diag(1e-4, 4e-4, 1e-6) (+ an off-diagonal 1e-5); extra 0.03 m, 0.02 rad adds
    # diag(9e-4, 9e-4, 4e-4): the diagonal becomes (1e-3, 1.3e-3, 4.01e-4), the off-diagonal stays.
    cov = np.array([[1e-4, 1e-5, 0.0], [1e-5, 4e-4, 0.0], [0.0, 0.0, 1e-6]])
    out = inflated(cov, 0.03, 0.02)
    assert np.allclose(out, [[1e-3, 1e-5, 0.0], [1e-5, 1.3e-3, 0.0], [0.0, 0.0, 4.01e-4]], rtol=0, atol=1e-12)
    assert inflated(cov, 0.0, 0.0) is cov           # the default: the measured covariance as is
    assert np.allclose(cov[0, 0], 1e-4)                   # input not modified


def test_open_area_submaps_give_a_sparse_factor_weak_where_the_objects_say_nothing():
    # The first 75 s of open-hall (seed 0): the first leg and corner of the 8 m square. Measured: submaps
    # 2, 3 and 6 see nothing within submap_occupied_max_range_m and are rebuilt with their far arcs
    # (sparse); submap 3 (the approach to the corner) sees the pillar at (10, 4) from ~4.5 m, submap 5
    # passes it 2 m abeam. The sparse match of 5 against the local map of 2-4 is tied to 3 (the submap
    # holding the matched pillar), with translation sigmas 0.089 m (across the pillar's face) and 1 m
    # (the unconstrained floor: one pillar face does not fix the other direction) and yaw 0.5 rad (the
    # unconstrained floor: one isolated object says nothing about yaw); its error along the strong
    # direction is -0.28 sigma.
    rec = simulate("open-hall", seed=0, duration_s=75.0)
    cfg = small_config()
    sms = graph.build_submaps(rec, cfg)
    assert any(s.sparse for s in sms) and not all(s.sparse for s in sms)
    gb = graph.build_graph(sms, cfg)
    sparse = [r for r in gb.graph.records if r.kind == "sparse"]
    assert sparse, gb.reasons
    from sonarslam.factors.se2 import between, interpolate_poses
    truth = interpolate_poses(np.array([s.t_anchor for s in sms]), rec.truth_t, rec.truth_pose)
    for r in sparse:
        assert r.i < r.j - 1 or sms[r.i].sparse or sms[r.j].sparse
        assert r.robust                                 # a false object match is weighed down, not obeyed
        ev, evec = np.linalg.eigh(r.covariance[:2, :2])
        assert np.sqrt(ev[0]) < 0.15                    # the object fixes one direction to centimetres
        assert np.sqrt(ev[1]) > 3 * np.sqrt(ev[0])      # ... and is weak in another (anisotropic)
        assert np.sqrt(r.covariance[2, 2]) >= 0.3       # yaw from one pillar: weak
        err = r.measured[:2] - between(truth[r.i], truth[r.j])[:2]
        assert abs(evec[:, 0] @ err) < 3 * np.sqrt(ev[0])
    # A corridor never needs the rule: the hallway's submaps all have near walls.
    assert not any(s.sparse for s in graph.build_submaps(simulate("thesis-hallway", seed=3, duration_s=40.0), cfg))


def test_empty_sparse_submaps_give_no_factor():
    # Two submaps marked sparse (open area) that hold no occupied cell at all: the sparse branch is
    # tried and gives no factor (too few source points), only the prior and the odometry.
    def empty(k):
        return graph.Submap(k, k, k + 1, float(k), np.array([k * 2.0, 0.0, 0.0]), 2.0 * k, 2.0 * k + 1.9,
                            np.zeros((1, 1), np.float32), (0, 0), np.zeros((0, 2)), 10, 2.0 * (k > 0), 0.0,
                            [], True)
    gb = graph.build_graph([empty(0), empty(1), empty(2)], small_config())
    assert gb.graph.counts()["sparse"] == 0
    assert gb.graph.counts()["odometry"] == 2 and gb.graph.counts()["prior"] == 1
    assert sum(v for k, v in gb.reasons.items() if k.startswith("sparse_")) == 2


def test_reframe_moves_a_match_into_the_frame_of_the_submap_that_holds_the_objects():
    # ref_T_j = (1, 0, 90 deg), ref_T_k = (1, 2, 90 deg): k is 2 m along ref's y = j's x, same heading,
    # so j_T_k = (2, 0, 0). Translation perturbations rotate by R(-90 deg): ref x -> j -y, ref y -> j x,
    # so diag(0.01, 0.04, 0.09) in ref is diag(0.04, 0.01, 0.09) in j (yaw unchanged).
    z, cov = reframe(np.array([1.0, 0.0, np.pi / 2]), np.array([1.0, 2.0, np.pi / 2]),
                           np.diag([0.01, 0.04, 0.09]))
    assert np.allclose(z, [2.0, 0.0, 0.0], atol=1e-12)
    assert np.allclose(cov, np.diag([0.04, 0.01, 0.09]), atol=1e-12)


def test_despike_drops_an_out_of_order_odometry_sample_and_keeps_a_clean_path():
    # Straight drive along x in 2 cm steps; sample 5 carries the pose of sample 9 (x = 0.18 instead of
    # 0.10: a message out of order). Via sample 5 the path 4 -> 5 -> 6 is 0.10 + 0.06 = 0.16 m against
    # 0.04 m direct, 0.12 m over the 1 cm tolerance: dropped. Every other triple is collinear and
    # monotone (via = direct): kept. A clean arc (constant turn of 0.01 rad per step) loses nothing.
    x = np.arange(12) * 0.02
    p = np.c_[x, np.zeros(12), np.zeros(12)]
    p[5, 0] = 0.18
    keep = despike_odometry(p, 0.01, 0.02)
    assert np.flatnonzero(~keep).tolist() == [5]
    # a heading spike alone: sample 3 turned by 0.1 rad and back (via 0.2 rad against 0 direct)
    q = np.c_[x, np.zeros(12), np.zeros(12)]
    q[3, 2] = 0.1
    assert np.flatnonzero(~despike_odometry(q, 0.01, 0.02)).tolist() == [3]
    th = np.arange(30) * 0.01
    arc = np.c_[np.sin(th), 1 - np.cos(th), th]
    assert despike_odometry(arc, 0.01, 0.02).all()


def test_correct_yaw_bias_turns_a_straight_drive_into_an_arc():
    # A straight drive of 1 m steps with a drift of pi/20 rad per metre: after the k-th step the heading
    # is k pi/20, and the step from sample k is taken along heading k pi/20 (composing the body-frame step
    # (1, 0) onto the corrected heading), so sample 10 is at sum_k (cos, sin)(k pi/20), k = 0..9, heading
    # pi/2. Checked against an explicit composition loop.
    p = np.c_[np.arange(11.0), np.zeros(11), np.zeros(11)]
    b = np.pi / 20
    out = correct_yaw_bias(p, b)
    exp = np.zeros((11, 3))
    for k in range(10):
        exp[k + 1] = compose(exp[k], np.array([1.0, 0.0, b]))
    assert np.allclose(out, exp, atol=1e-12)
    assert np.isclose(out[10, 2], np.pi / 2)
    assert np.allclose(correct_yaw_bias(p, 0.0), p)


def test_prepared_odometry_gives_poses_at_every_original_stamp():
    # A short simulated run with every 50th odometry sample displaced 0.3 m ahead (out of order): with
    # odometry_despike those samples are dropped (and counted), the result still has one pose per
    # original stamp, and the reported trajectory carries no 0.3 m spike.
    import dataclasses
    rec = simulate("thesis-hallway", seed=2, duration_s=30.0)
    p = rec.odom_pose.copy()
    bad = np.arange(25, len(p) - 1, 50)
    p[bad] = compose(p[bad], np.array([0.3, 0.0, 0.0]))
    spiky = dataclasses.replace(rec, odom_pose=p)
    res = graph.run(spiky, small_config(odometry__despike=True))
    assert res.extra["odometry_despiked"] >= len(bad)
    assert res.poses.shape == rec.odom_pose.shape and np.array_equal(res.t, rec.odom_t)
    jump = np.hypot(*np.diff(res.poses[:, :2], axis=0).T)
    assert jump.max() < 0.1
    # a given bias is applied and reported
    res2 = graph.run(rec, small_config(odometry__yaw_bias_rad_per_m=0.01))
    assert res2.extra["odometry_yaw_bias_rad_per_m"] == 0.01


def test_a_first_generation_config_file_is_refused_naming_the_new_key(tmp_path):
    from sonarslam.pipeline.config import ConfigError, load_config
    p = tmp_path / "old.yaml"
    p.write_text("graph:\n  submap_max_range_m: 3.0\n")
    with pytest.raises(ConfigError, match=r"old\.yaml.*graph\.submap_max_range_m .*use graph\.submaps\.max_range_m"):
        load_config(p)
    p.write_text("graph:\n  odometry: {yaw_bias_refine_passes: 2}\n")   # superseded by the calibration
    with pytest.raises(ConfigError, match=r"yaw_bias_refine_passes is gone.*graph\.odometry\.calibration"):
        load_config(p)
    p.write_text("graph:\n  odometry: {yaw_bias_auto: true}\n")   # the map-blur search, replaced by it too
    with pytest.raises(ConfigError, match=r"yaw_bias_auto is gone.*graph\.odometry\.calibration"):
        load_config(p)
    p.write_text("graph:\n  sequential: true\n")       # the old flat bool, now a section
    with pytest.raises(ConfigError, match=r"use graph\.sequential\.enabled"):
        load_config(p)
    p.write_text("graph:\n  sequential: {enabled: true}\n  loops: {min_separation_m: 6.0}\n")
    cfg = load_config(p)
    assert cfg.graph.sequential.enabled and cfg.graph.loops.min_separation_m == 6.0


def test_the_incremental_builder_gives_the_batch_estimate(hallway):
    # The interface a live mapper drives: submaps added one at a time, the estimate read after each.
    cfg = small_config()
    sms = graph.build_submaps(hallway, cfg)
    b = graph.GraphBuilder(cfg)
    for k, sm in enumerate(sms):
        b.add_submap(sm)
        assert b.estimate.shape == (k + 1, 3)
    batch = graph.build_graph(sms, cfg)
    assert np.array_equal(b.estimate, batch.estimate)
    assert np.allclose(b.solve().poses, batch.solve().poses)


def test_calibration_recovers_the_simulated_heading_drift_and_beats_raw_odometry():
    # The simulator's wheel radii are 0.1 % apart on a 0.40 m wheelbase: odometry turns by
    # (0.0005 + 0.0005) / 0.40 = +0.0025 rad per metre of straight drive, so the correction is -0.0025 rad/m.
    # The hallway's collinear walls (line factors) measure it; calibration on (default) vs off, wall frames
    # off in both (their heading factors correct the drift too, and `auto` may pick either run: measured
    # with the GNC last solve, frames off 0.023 vs 0.074 m; frames on 0.019 vs 0.024 m; auto 0.023 vs 0.024).
    rec = simulate("thesis-hallway", seed=0)          # the whole run: 40.8 m, 16 line factors
    on = graph.run(rec, small_config(heading__enabled=False))
    off = graph.run(rec, small_config(heading__enabled=False, odometry__calibration=False))
    cal = on.extra["calibration"]
    assert not cal["held_at_zero"]
    assert abs(cal["drift_rad_per_m"] - (-0.0025)) < 0.001
    assert ate(rec, on) < 0.8 * ate(rec, off)
    assert "calibration" not in off.extra


def test_calibration_is_held_at_zero_without_broad_support():
    # The first 75 s of open-hall give two sparse factors and nothing else: too little to estimate a global
    # variable from (odometry.calibration_min_factors), so the graph is solved with the calibration at zero.
    rec = simulate("open-hall", seed=0, duration_s=75.0)
    res = graph.run(rec, small_config())
    assert res.extra["calibration"]["held_at_zero"] and res.extra["calibration"]["drift_rad_per_m"] == 0.0
    off = graph.run(rec, small_config(odometry__calibration=False))
    assert np.allclose(res.poses, off.poses, atol=1e-6)


def test_the_loop_window_grows_with_the_path_no_kept_loop_spans():
    # anchors 10 m apart along one path: 0, 10, ..., 90 m
    from sonarslam.pipeline.backends.graph.loops import untied_path_m
    path = [10.0 * q for q in range(10)]
    assert untied_path_m(path, [], 1, 8) == 70.0
    # a loop between 6 and 8 (the latest, where the first generation reset its window to the 0 m since it)
    # ties only the stretch 6-8: 1 -> 6 is 50 m
    assert untied_path_m(path, [(6, 8)], 1, 8) == 50.0
    # loops 2-7 and 7-8: 1 -> 2 (10 m), then through both loops; with 2-7 alone, 7 -> 8 adds 10 m
    assert untied_path_m(path, [(7, 8), (2, 7)], 1, 8) == 10.0
    assert untied_path_m(path, [(2, 7)], 1, 8) == 20.0
    # two loops in a row: 0 -> 3 -> 6 -> (9), and k = 9 behind the second
    assert untied_path_m(path, [(0, 3), (3, 6)], 0, 9) == 30.0
    assert untied_path_m(path, [(2, 7)], 4, 5) == 10.0    # the chain is shorter than the way round


def test_the_concurrent_auto_run_equals_the_serial_one(monkeypatch):
    # heading.enabled auto runs without and with the wall frames; auto_concurrent runs the first in a forked
    # child. Same trajectories bit for bit, same choice, same held-out scores.
    monkeypatch.delenv("SONARSLAM_GRAPH_PROCESSES", raising=False)     # a suite runner's pin, if one ran
    rec = simulate("thesis-room", seed=0)               # auto chooses "on" here: the child's run is not it
    serial_cfg = small_config(heading__auto_concurrent=False)
    serial = graph.run(rec, serial_cfg)
    assert graph._concurrent(small_config())             # this test is meaningless where fork is missing
    conc = graph.run(rec, small_config())
    assert conc.extra["heading_selection"]["concurrent"] and not serial.extra["heading_selection"]["concurrent"]
    assert np.array_equal(conc.poses, serial.poses)
    assert np.array_equal(conc.grid.logodds, serial.grid.logodds) and conc.grid.offset == serial.grid.offset
    for name in ("off", "on"):
        assert conc.extra["heading_selection"][name] == serial.extra["heading_selection"][name]
    assert conc.extra["heading_selection"]["chosen"] == serial.extra["heading_selection"]["chosen"]
    # the run without the frames, the one made in the child, equals its serial self too
    off = graph.run_once(rec, graph.with_heading(serial_cfg, False))
    assert conc.extra["heading_selection"]["off"]["loop_closures_accepted"] == off.extra["loop_closures_accepted"]


def test_a_failure_in_the_forked_auto_run_reaches_the_caller(monkeypatch):
    from sonarslam.pipeline.backends.graph import run_once as real_run_once
    from sonarslam.errors import SonarslamError

    def failing(recording, config, progress=None):
        if config.graph.heading.enabled is False:
            raise SonarslamError("the run without frames failed")
        return real_run_once(recording, config, progress)
    monkeypatch.setattr(graph, "run_once", failing)       # the forked child inherits the patch
    with pytest.raises(SonarslamError, match="the run without frames failed"):
        graph.run(simulate("thesis-hallway", seed=3, duration_s=20.0), small_config())


def test_local_map_cells_cached_per_submap_give_the_same_map(hallway, monkeypatch):
    from sonarslam.pipeline.backends.graph import local_map as LM
    cfg = small_config()
    sms = graph.build_submaps(hallway, cfg)[:6]
    c = cfg.grid.cell_size_m
    poses = np.array([[0.3 * q, 0.1 * q, 0.05 * q] for q in range(len(sms))])
    first = local_map(sms, poses, c)                   # fills the cache
    again = local_map(sms, poses, c)                   # reads it

    def uncached(sm, cell):                            # what local_map computed per call before the cache
        jj, ii = np.nonzero(sm.logodds)
        return np.c_[(ii + sm.offset[0] + 0.5) * cell, (jj + sm.offset[1] + 0.5) * cell], sm.logodds[jj, ii].astype(float)
    with monkeypatch.context() as m:
        m.setattr(LM, "nonzero_cells", uncached)
        fresh = local_map(sms, poses, c)
    for lm in (first, again):
        assert np.array_equal(lm.logodds, fresh.logodds) and np.array_equal(lm.known, fresh.known)
        assert lm.offset == fresh.offset
    ctr, val = LM.nonzero_cells(sms[0], c)
    assert LM.nonzero_cells(sms[0], c)[0] is ctr              # computed once
    assert not ctr.flags.writeable and not val.flags.writeable
    assert LM.nonzero_cells(sms[0], 2 * c)[0] is not ctr      # another cell size: recomputed


def _report_concurrent(conn):
    conn.send(graph._concurrent(small_config()))
    conn.close()


def test_auto_runs_serially_inside_a_suite_worker_and_when_told(monkeypatch):
    # the suite runners map in daemonic forked workers, one per core: no second process there
    import multiprocessing as mp
    from sonarslam.evaluation.threads import THREAD_ENV
    monkeypatch.delenv("SONARSLAM_GRAPH_PROCESSES", raising=False)
    assert not graph._concurrent(small_config(heading__auto_concurrent=False))
    # Ray workers are not daemonic: the runners' thread pins (evaluation.threads) say one process per job
    monkeypatch.setenv("SONARSLAM_GRAPH_PROCESSES", THREAD_ENV["SONARSLAM_GRAPH_PROCESSES"])
    assert not graph._concurrent(small_config())
    monkeypatch.delenv("SONARSLAM_GRAPH_PROCESSES")
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    p = ctx.Process(target=_report_concurrent, args=(child,), daemon=True)
    p.start()
    assert parent.recv() is False
    p.join()


def test_axis_points_are_the_cells_of_the_echoes_on_their_sensor_axes(hallway):
    """``submaps.points: axis`` (the cone ignored; measured against the arcs in docs/experiments.md): each
    submap's points are lattice cell centres, each cell once, each holding the axis point of one of the
    submap's echoes below occupied_max_range_m; the fused grid is the same as with the arcs."""
    from scipy.spatial import cKDTree
    from sonarslam.factors.se2 import between
    cfg = Config()
    c, r_max = cfg.grid.cell_size_m, cfg.graph.submaps.occupied_max_range_m
    arcs = graph.build_submaps(hallway, small_config())
    axis = graph.build_submaps(hallway, small_config(submaps__points="axis"))
    mount = hallway.ring.poses()[hallway.range_sensor]
    odom_r = hallway.reading_poses()
    for a, s in zip(arcs, axis):
        assert (a.start, a.stop) == (s.start, s.stop) and np.array_equal(a.logodds, s.logodds)
        idx = np.arange(s.start, s.stop)
        idx = idx[np.isfinite(hallway.range_m[idx]) & (hallway.range_m[idx] < r_max)]
        if not len(s.points):
            continue
        sensor = compose(between(s.anchor_odom, odom_r[idx]), mount[idx])
        r = hallway.range_m[idx]
        echo = np.c_[sensor[:, 0] + r * np.cos(sensor[:, 2]), sensor[:, 1] + r * np.sin(sensor[:, 2])]
        k = s.points / c - 0.5
        assert np.allclose(k, np.round(k)) and len(np.unique(np.round(k), axis=0)) == len(k)
        d, _ = cKDTree(echo).query(s.points)
        assert np.all(d <= c * np.sqrt(0.5) + 1e-9)
    assert sum(len(s.points) for s in axis) != sum(len(a.points) for a in arcs)


def test_final_solve_weighs_the_runs_loops_by_gnc():
    # The loop scenario up to 60 %, wall frames off: the running estimate is made under Cauchy, the last
    # solve under GNC (solver.final_kernel) over the same loops (the local_map search's, kept through the
    # rebuild, in order); with final_kernel null the graph is solved as it was built.
    rec = simulate("loop", seed=0, duration_scale=0.6)
    for final, kernel in (("gnc", "gnc"), (None, "cauchy")):
        cfg = small_config(heading__enabled=False, solver__final_kernel=final, loops__rematch_passes=0)
        submaps = graph.build_submaps(rec, cfg)
        builder = graph.build_graph(submaps, cfg, recording=rec)
        before = [(r.i, r.j, tuple(r.measured)) for r in builder.loop_records]
        assert builder.graph.loop_kernel == "cauchy" and len(before) >= 1
        sol = builder.solve()
        assert builder.graph.loop_kernel == kernel
        assert [(r.i, r.j, tuple(r.measured)) for r in builder.loop_records] == before
        assert len(sol.loop_weights) == len(before) and builder.details(sol)["loop_closures_accepted"] >= 1


def test_the_running_estimate_is_solved_by_gnc_every_few_loops():
    # solver.gnc_every_loops: every 2nd loop added the running estimate is solved again by GNC over a copy of
    # the graph (the graph stays Cauchy); None: never. Counted in the details as gnc_solves.
    rec = simulate("loop", seed=0, duration_scale=0.6)
    for every in (2, None):
        cfg = small_config(heading__enabled=False, solver__gnc_every_loops=every, solver__final_kernel=None)
        builder = graph.build_graph(graph.build_submaps(rec, cfg), cfg, recording=rec)
        n = builder.details(builder.solve())["gnc_solves"]
        assert builder.graph.loop_kernel == "cauchy" and builder.loops_added >= 2
        assert n == (builder.loops_added // 2 if every else 0)


def _hand_submap(k: int, anchor: np.ndarray, path_m: float, pts: np.ndarray, c: float) -> "graph.Submap":
    """A submap whose occupied cells are those of ``pts`` (anchor frame), log-odds 5 there."""
    idx = np.unique(np.floor(pts / c).astype(int), axis=0) if len(pts) else np.zeros((0, 2), int)
    off = tuple(idx.min(axis=0)) if len(idx) else (0, 0)
    shape = (tuple(idx.max(axis=0) - np.array(off) + 1) if len(idx) else (1, 1))[::-1]
    lo = np.zeros(shape, np.float32)
    lo[idx[:, 1] - off[1], idx[:, 0] - off[0]] = 5.0
    centres = (idx + 0.5) * c
    return graph.Submap(k, 10 * k, 10 * k + 10, float(k), np.asarray(anchor, float), path_m, path_m + 0.1, lo,
                        (int(off[0]), int(off[1])), centres, 10, 3.0 if k else 0.0, 0.0)


@pytest.mark.parametrize("room, refused", [("round", True), ("corner", False)])
def test_a_loop_match_that_leaves_the_yaw_open_is_refused(room, refused):
    """Back at the start of a 12 m square: the submap there matches the first one exactly. When all it saw
    is a round wall 0.5 m about the anchor, a turn of a few degrees moves no point by more than the field's
    sigma (the matcher flags the yaw), and the loop is refused, counted by its reason; with
    ``loops.refuse_unconstrained_yaw`` off it enters the graph. In a corner the same return is a loop."""
    from sonarslam.pipeline.backends.graph.builder import GraphBuilder
    a = np.linspace(0.0, 2 * np.pi, 400, endpoint=False)
    if room == "round":
        pts = 0.5 * np.c_[np.cos(a), np.sin(a)]
    else:
        s = np.arange(0.0, 2.5, 0.02)
        pts = np.r_[np.c_[s - 0.5, np.full_like(s, -1.0)], np.c_[np.full_like(s, -0.5), s - 1.0]]
    anchors = np.array([[0, 0, 0], [3, 0, 0], [3, 3, 0], [0, 3, 0], [0, 0, 0.0]])
    for full in (True, False):
        cfg = small_config(loops__refuse_unconstrained_yaw=full)
        b = GraphBuilder(cfg)
        for k, p in enumerate(anchors):
            b.add_submap(_hand_submap(k, p, 3.0 * k, pts if k in (0, 4) else np.zeros((0, 2)), b.c))
        assert b.loops_tried >= 1
        if full and refused:
            assert b.loops_added == 0 and b.reasons["loop_unconstrained_yaw"] == 1
        else:
            assert b.loops_added == 1 and not b.reasons["loop_unconstrained_yaw"]
            rec = b.loop_records[0]
            assert (rec.i, rec.j) == (0, 4) and np.allclose(rec.measured, 0.0, atol=0.02)


def test_the_rematch_at_the_solution_corrects_a_loop_measured_off_in_yaw(monkeypatch):
    """Two passes through a corridor end (submaps 0-2 and 5-7 see the same three walls): a loop 0 -> 6 that
    was measured 4 deg and 10 cm off is matched again between the ends' local maps (the submaps within
    rematch_span_m of path of each end, placed by the solution) and comes back at the true relative pose;
    a loop between two submaps that saw different walls keeps its measurement, counted."""
    from collections import Counter
    from sonarslam.factors.pose_graph import FactorRecord
    from sonarslam.factors.se2 import between
    from sonarslam.pipeline.backends.graph.builder import GraphBuilder
    from sonarslam.pipeline.backends.graph.rematch import rematch_loops
    s = np.arange(0.0, 4.0, 0.02)
    walls = np.r_[np.c_[s - 1.0, np.full_like(s, -1.0)], np.c_[np.full_like(s, -1.0), s - 1.0],
                  np.c_[s - 1.0, np.full_like(s, 2.0)]]
    elsewhere = [np.c_[np.full_like(s, 20.0), s], np.c_[s, np.full_like(s, 30.0)]]
    cfg = small_config()
    b = GraphBuilder(cfg)
    poses = np.array([[0.2 * k, 0.1 * k, 0.05 * k] for k in range(3)] + [[18.0, 1.0, 0.0], [1.0, 28.0, 1.0]]
                     + [[0.2 * k + 0.05, 0.1 * k - 0.05, 0.05 * k + 0.02] for k in range(3)])
    path = [0.0, 3.0, 6.0, 100.0, 200.0, 15.0, 18.0, 21.0]
    seen = [walls] * 3 + elsewhere + [walls] * 3
    sub = [_hand_submap(k, p, path[k], _in_frame(p, seen[k]), b.c) for k, p in enumerate(poses)]
    truth = between(poses[0], poses[6])
    off = compose(truth, [0.08, -0.06, np.radians(4.0)])
    cov = np.diag([0.05 ** 2, 0.05 ** 2, 0.05 ** 2])
    loop, stray = FactorRecord("loop", 0, 6, off, cov), FactorRecord("loop", 3, 4, np.zeros(3), cov)
    stats = Counter()
    new = rematch_loops(sub, poses, [loop, stray], cfg.graph, b.c, b.loop_params, stats)
    assert set(new) == {id(loop)} and stats == Counter(rematched=1, kept_low_inlier_fraction=1)
    import sonarslam.pipeline.backends.graph.rematch as rematch_module   # one thread: the same, bit for bit
    monkeypatch.setattr(rematch_module, "_threads", lambda n: 1)
    again = rematch_loops(sub, poses, [loop, stray], cfg.graph, b.c, b.loop_params, Counter())
    assert set(again) == {id(loop)} and np.array_equal(again[id(loop)], new[id(loop)])
    d = between(truth, new[id(loop)])
    assert np.hypot(d[0], d[1]) < 0.02 and abs(d[2]) < np.radians(0.6)
    assert np.hypot(*between(truth, off)[:2]) > 0.09      # the first measurement was off


def _in_frame(pose, pts):
    """``pts`` (world frame) in the frame of ``pose``."""
    from sonarslam.factors.registration import transform_points
    from sonarslam.factors.se2 import between as _between
    return transform_points(_between(pose, np.zeros(3)), pts)


def test_the_rematch_moves_the_loops_of_a_simulated_lap_towards_the_truth():
    """The loop scenario up to 60 %, wall frames off: after the rematch (loops.rematch_passes 1) the loops'
    measurements are nearer the truth in translation than as first measured (median over the loops, 0.050
    -> 0.015 m) and stay within half a degree in yaw (0.23 -> 0.36 deg: both below the matcher's 0.5 deg yaw
    step), every loop is rematched or kept and counted, and the covariances are the first ones."""
    from sonarslam.factors.se2 import between, interpolate_poses
    rec = simulate("loop", seed=0, duration_scale=0.6)
    errors = {}
    for passes in (0, 1):
        cfg = small_config(heading__enabled=False, loops__rematch_passes=passes)
        builder = graph.build_graph(graph.build_submaps(rec, cfg), cfg, recording=rec)
        covs = [r.covariance.copy() for r in builder.loop_records]
        sol = builder.solve()
        t = np.array([s.t_anchor for s in builder.submaps])
        truth = interpolate_poses(t, rec.truth_t, rec.truth_pose)
        e = np.array([between(between(truth[r.i], truth[r.j]), r.measured) for r in builder.loop_records])
        errors[passes] = (np.median(np.hypot(e[:, 0], e[:, 1])), np.median(np.abs(e[:, 2])))
        assert all(np.array_equal(a, r.covariance) for a, r in zip(covs, builder.loop_records))
        st = builder.details(sol)["loop_rematch"]
        n = sum(v for k, v in st.items() if k != "time_s")
        assert n == (len(builder.loop_records) if passes else 0)
        if passes:
            assert st["rematched"] >= 1
    assert errors[1][0] < 0.5 * errors[0][0] and errors[1][1] < np.radians(0.5)
