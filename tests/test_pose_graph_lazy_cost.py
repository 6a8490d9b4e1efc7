"""The reduced calibration solver evaluates the joint graph's cost only when a round compares it: the same
result, bit for bit, as the loop that evaluated it every round (kept here as the reference)."""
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
    while rounds < max(1, max_rounds):
        opt = gtsam.LevenbergMarquardtOptimizer(self._fixed_calibration_graph(c, segs), poses, lm)
        poses = opt.optimize()
        iterations += int(opt.iterations())
        rounds += 1
        if segs is None:
            break
        joint = gtsam.Values(poses)
        joint.insert(self.calibration_key(), c)
        f = float(self.graph.error(joint))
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
            delta = self.graph.linearize(joint).optimize()
            c_new = c + np.asarray(delta.at(self.calibration_key()))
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
