"""The graph back-end end to end on short simulated runs (real GTSAM, real sonar model)."""
import numpy as np
import pytest

from sonarslam.evaluation.sim import SCENARIOS, simulate
from sonarslam.pipeline.backends import graph
from sonarslam.pipeline.config import Config
from sonarslam.pipeline.recording import compose


def small_config(**graph_overrides):
    cfg = Config()
    for k, v in graph_overrides.items():
        setattr(cfg.graph, k, v)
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
    assert res.counts["rendered"] == res.counts["used"]
    assert not res.grid.empty


def test_fixed_seed_gives_identical_trajectories(hallway):
    a = graph.run(hallway, small_config())
    b = graph.run(simulate("thesis-hallway", seed=3, duration_s=40.0), small_config())
    assert np.array_equal(a.poses, b.poses)
    assert np.array_equal(a.grid.logodds, b.grid.logodds)


def test_online_isam2_mode_runs(hallway):
    res = graph.run(hallway, small_config(online=True))
    assert res.extra["online"] is True
    assert np.all(np.isfinite(res.poses))


@pytest.mark.parametrize("front_end", ["icp", "kiss"])
def test_other_front_ends_run(hallway, front_end):
    res = graph.run(hallway, small_config(registration=front_end))
    assert res.extra["registration"] == front_end and np.all(np.isfinite(res.poses))


def test_submaps_respect_the_limits(hallway):
    cfg = small_config(submap_maturity_readings=100, submap_max_distance_m=0.5)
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
