"""The reduced calibration solver evaluates the joint graph's cost only when a round compares it: the same
result, bit for bit, as the loop that evaluated it every round (kept here as the reference); its cost and
its Gauss-Newton step come from the fixed-calibration graph, not the calibrated factors' callbacks: the
callbacks' numbers to rounding."""
import gtsam
import numpy as np
import pytest

from sonarslam.factors import calibration as cal
from sonarslam.factors.pose_graph import PoseGraph, _arr, _pose2
from sonarslam.factors.se2 import between, compose
from test_calibration import DEG, build


def eager_alternating(self, start, max_iterations, relative_error_tol, max_rounds, tol, reduced):
    """``PoseGraph._alternating`` as it was before the lazy cost (the cost evaluated every round)."""
    lm = gtsam.LevenbergMarquardtParams()
    lm.setMaxIterations(max_iterations)
    lm.setRelativeErrorTol(relative_error_tol)
    cal_recs = [r for r in self.records if r.segment is not None]
    segs = cal.concatenate_segments([r.segment for r in cal_recs]) if cal_recs else None
    covs = np.array([r.covariance for r in cal_recs])
    sig = self.calibration_prior.sigmas()
    c = np.asarray(start.atVector(self.calibration_key()), dtype=float)
    poses = self._poses_only(start)
    iterations, rounds, moved, backtracks = 0, 0, np.inf, 0
    c_acc, f_acc, poses_acc = None, np.inf, None
    cal_rows = [n for n, r in enumerate(self.records) if r.segment is not None]
    while rounds < max(1, max_rounds):
        fixed = self._fixed_calibration_graph(c, segs)
        opt = gtsam.LevenbergMarquardtOptimizer(fixed, poses, lm)
        poses = opt.optimize()
        iterations += int(opt.iterations())
        rounds += 1
        if segs is None:
            break
        f = self._joint_error(fixed, poses, c)
        if reduced and c_acc is not None and f > f_acc * (1.0 + 1e-9):
            backtracks += 1
            c = c_acc + 0.5 * (c - c_acc)
            poses = poses_acc
            moved = float(np.max(np.abs(c - c_acc) / sig))
            if moved < tol:
                c = c_acc
                break
            continue
        c_acc, f_acc, poses_acc = c, f, poses
        if reduced:
            c_new = c + self._reduced_calibration_step(fixed, poses, c, segs, cal_rows)
        else:
            arr = self.values_to_array(poses)
            rel = np.array([_arr(_pose2(arr[r.i]).between(_pose2(arr[r.j]))) for r in cal_recs])
            c_new, _ = cal.fit_calibration_relative(rel, segs, covs, self.calibration_prior, c0=c)
        moved = float(np.max(np.abs(c_new - c) / sig))
        c = c_new
        if moved < tol:
            break
    values = gtsam.Values(poses)
    values.insert(self.calibration_key(), c)
    return values, iterations, {"calibration_rounds": rounds, "calibration_last_step_sigmas": moved,
                                "calibration_backtracks": backtracks}


@pytest.mark.parametrize("solver", ["reduced", "alternating"])
def test_lazy_cost_gives_the_eager_loops_result_bit_for_bit(monkeypatch, solver):
    seen_rounds = set()
    for seed, scale, rounds, tol in ((0, 0.8, 40, 1e-4), (1, 0.5, 3, 1e-3), (2, 1.0, 20, 1e-3), (3, 0.0, 1, 1e-3)):
        c_true = np.array([3 * DEG, 0.02, -0.03])
        pg, ta, oa, segs, odom, truth, ai = build(c_true, seed=seed)
        c0 = scale * c_true
        init = cal.correct_odometry(odom, c0)[ai]
        init = compose(ta[0], between(init[0], init))
        kw = dict(initial=init, initial_calibration=c0, calibration_solver=solver, max_calibration_rounds=rounds,
                  calibration_tol=tol)
        got = pg.optimize(**kw)
        with monkeypatch.context() as m:
            m.setattr(PoseGraph, "_alternating", eager_alternating)
            ref = pg.optimize(**kw)
        assert np.array_equal(got.poses, ref.poses) and np.array_equal(got.calibration, ref.calibration)
        assert got.iterations == ref.iterations and got.info == ref.info
        seen_rounds.add(got.info["calibration_rounds"])
    assert 1 in seen_rounds and max(seen_rounds) > 2


@pytest.mark.parametrize("seed", range(3))
def test_cost_and_step_without_callbacks_are_the_joint_graphs(seed):
    # at poses solved under a calibration 30 % short of the joint optimum (a step of some size), and at
    # the odometry's own poses (far from any optimum)
    c_true = np.array([3 * DEG, 0.02, -0.03])
    pg, ta, oa, segs, odom, truth, ai = build(c_true, seed=seed)
    c = 0.7 * pg.optimize(calibration_solver="joint").calibration
    recs = [r for r in pg.records if r.segment is not None]
    sg = cal.concatenate_segments([r.segment for r in recs])
    rows = [n for n, r in enumerate(pg.records) if r.segment is not None]
    fixed = pg._fixed_calibration_graph(c, sg)
    lm = gtsam.LevenbergMarquardtParams()
    solved = gtsam.LevenbergMarquardtOptimizer(fixed, pg._poses_only(pg.initial), lm).optimize()
    for poses in (solved, pg._poses_only(pg.initial)):
        joint = gtsam.Values(poses)
        joint.insert(pg.calibration_key(), c)
        want = np.asarray(pg.graph.linearize(joint).optimize().at(pg.calibration_key()))
        got = pg._reduced_calibration_step(fixed, poses, c, sg, rows)
        assert np.abs(want).max() > 1e-3
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
        assert pg._joint_error(fixed, poses, c) == pytest.approx(float(pg.graph.error(joint)), rel=1e-12)
