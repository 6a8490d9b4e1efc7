"""Metrics on hand-computed cases (derivations in the comments)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sonarslam.evaluation.metrics import (MetricsError, align_se2, ate, ate_rmse, map_prf, relation_error,
                                          rpe)
from sonarslam.factors.se2 import compose


def _poses(xy, yaw=None):
    xy = np.asarray(xy, dtype=float)
    yaw = np.zeros(len(xy)) if yaw is None else np.asarray(yaw, dtype=float)
    return np.column_stack([xy, yaw])


# --- alignment and ATE ----------------------------------------------------------------------------------
def test_align_se2_recovers_a_rigid_motion():
    rng = np.random.default_rng(0)
    est = rng.uniform(-5, 5, size=(50, 2))
    T = np.array([3.0, -2.0, 0.7])
    ref = compose(T, _poses(est))[:, :2]
    np.testing.assert_allclose(align_se2(est, ref), T, atol=1e-12)


def test_ate_of_alternating_offsets_is_the_offset():
    # ref (0,0) (1,0) (2,0) (3,0); est = ref + (0, s_i d) with s = +, -, -, +. The offsets have zero mean
    # (no translation) and sum s_i x'_i = -1.5 + 0.5 - 0.5 + 1.5 = 0 with x' = x - 1.5, so
    # sum cross(e', r') = -d sum s_i x'_i = 0: no rotation. Every residual is d: RMSE = d.
    d = 0.3
    t = np.arange(4.0)
    ref = _poses([[0, 0], [1, 0], [2, 0], [3, 0]])
    est = _poses([[0, d], [1, -d], [2, -d], [3, d]])
    res = ate(t, est, t, ref)
    assert res.rmse_m == pytest.approx(d, abs=1e-12)
    assert res.max_m == pytest.approx(d, abs=1e-12)
    np.testing.assert_allclose(res.alignment, [0, 0, 0], atol=1e-12)


def test_ate_of_a_mirrored_path_is_not_zero():
    # L-shaped ref (0,0) (1,0) (2,0) (2,1) (2,2), est = the mirror image (x, -y).
    # Centred: a = x - 1.4 = [-1.4, -0.4, 0.6, 0.6, 0.6], b = y - 0.6 = [-0.6, -0.6, -0.6, 0.4, 1.4];
    # e' = (a, -b), r' = (a, b). sum cross(e', r') = sum 2ab = 2 * 1.8 = 3.6, sum dot = sum a^2 - b^2
    # = 3.2 - 3.2 = 0, so theta = atan2(3.6, 0) = pi/2 and R e' = (b, a). Residual (b - a, a - b):
    # |res|^2 = 2 (a - b)^2, a - b = [-0.8, 0.2, 1.2, 0.2, -0.8], sum = 2 * 2.8 = 5.6, mean 1.12,
    # RMSE = sqrt(1.12) = 1.058301. (A reflection-allowing or translation-only alignment scores 0 / more.)
    t = np.arange(5.0)
    xy = np.array([[0, 0], [1, 0], [2, 0], [2, 1], [2, 2]], dtype=float)
    res = ate(t, _poses(xy * [1, -1]), t, _poses(xy))
    assert res.alignment[2] == pytest.approx(math.pi / 2, abs=1e-12)
    assert res.rmse_m == pytest.approx(math.sqrt(1.12), abs=1e-12)


def test_ate_associates_by_interpolating_the_reference():
    # ref at 1 Hz along y = 2x from t = 0 to 4 s; est at 4 Hz on the same line, shifted by (5, 5):
    # interpolation puts every est stamp on the ref line, alignment removes the shift: ATE = 0.
    # Est stamps after 4 s (outside the reference) are left out.
    t_ref = np.arange(5.0)
    ref = _poses(np.column_stack([t_ref, 2 * t_ref]))
    t_est = np.arange(0, 5.0, 0.25)
    est = _poses(np.column_stack([t_est + 5, 2 * t_est + 5]))
    res = ate(t_est, est, t_ref, ref)
    assert res.n == 17
    assert res.rmse_m == pytest.approx(0.0, abs=1e-12)
    assert ate_rmse(t_est, est, t_ref, ref) == res.rmse_m


def test_ate_rejects_bad_input():
    t = np.arange(3.0)
    with pytest.raises(MetricsError, match="shape"):
        ate(t, np.zeros((2, 3)), t, np.zeros((3, 3)))
    with pytest.raises(MetricsError, match="inside the reference"):
        ate(t + 10, np.zeros((3, 3)), t, np.zeros((3, 3)))


# --- RPE ------------------------------------------------------------------------------------------------
def test_rpe_of_a_scale_error():
    # ref moves 1 m/s along x sampled at 10 Hz for 5 s; est reports 1.1 m per metre. Every pair 1 m apart
    # on the ref: ref motion (1, 0, 0), est motion (1.1, 0, 0), error (0.1, 0, 0): 0.1 m, 0 rad.
    # Pairs: i = 0..40 (j = i + 10 <= 50): 41.
    t = np.arange(51) / 10.0
    ref = _poses(np.column_stack([t, 0 * t]))
    est = _poses(np.column_stack([1.1 * t, 0 * t]))
    res = rpe(t, est, t, ref, delta_m=1.0)
    assert res.n_pairs == 41
    assert res.trans_rmse_m == pytest.approx(0.1, abs=1e-9)
    assert res.trans_mean_m == pytest.approx(0.1, abs=1e-9)
    assert res.rot_rmse_rad == pytest.approx(0.0, abs=1e-12)


def test_rpe_of_a_heading_drift():
    # Same positions, est yaw = 0.1 rad per metre travelled. Over a 1 m pair from x_i: est motion in est_i's
    # frame is (cos a, -sin a, 0.1) with a = 0.1 x_i, the ref motion (1, 0, 0); the error is
    # (cos a - 1, -sin a, 0.1): rotation exactly 0.1 rad, translation 2 sin(a / 2).
    t = np.arange(51) / 10.0
    ref = _poses(np.column_stack([t, 0 * t]))
    est = _poses(np.column_stack([t, 0 * t]), yaw=0.1 * t)
    res = rpe(t, est, t, ref, delta_m=1.0)
    assert res.rot_rmse_rad == pytest.approx(0.1, abs=1e-12)
    a = 0.1 * t[:41]
    assert res.trans_mean_m == pytest.approx(np.mean(2 * np.sin(a / 2)), abs=1e-12)
    # a 5 m window on a 5 m path: one pair (0 -> 50)
    assert rpe(t, est, t, ref, delta_m=5.0).n_pairs == 1
    assert rpe(t, est, t, ref, delta_m=6.0).n_pairs == 0


# --- relations ------------------------------------------------------------------------------------------
def test_relation_error_hand_computed():
    # est moves 1.1 m/s along x, yaw 0, at 10 Hz for 10 s.
    # relation A: t 2 -> 4, reference motion (2, 0, 0); est motion (2.2, 0, 0): error 0.2 m, 0 deg.
    # relation B: t 0 -> 1, reference (1.1, 0, 0.1); est (1.1, 0, 0): inverse(ref) (+) est =
    #   (-1.1 cos 0.1 + 1.1 cos 0.1, 1.1 sin 0.1 - 1.1 sin 0.1, -0.1) = (0, 0, -0.1): 0 m, 5.729578 deg.
    # relation C ends at 20 s, outside the estimate: left out.
    # trans mean 0.1, std 0.1; rot mean 2.864789 deg, std 2.864789 deg.
    t = np.arange(101) / 10.0
    est = _poses(np.column_stack([1.1 * t, 0 * t]))
    res = relation_error(t, est, [2.0, 0.0, 5.0], [4.0, 1.0, 20.0], [[2, 0, 0], [1.1, 0, 0.1], [1, 0, 0]])
    assert res.n == 2
    assert res.trans_mean_m == pytest.approx(0.1, abs=1e-9)
    assert res.trans_std_m == pytest.approx(0.1, abs=1e-9)
    assert res.rot_mean_deg == pytest.approx(math.degrees(0.1) / 2, abs=1e-9)
    assert res.rot_std_deg == pytest.approx(math.degrees(0.1) / 2, abs=1e-9)


# --- maps -----------------------------------------------------------------------------------------------
def _line_case():
    # Truth: row j = 2, i = 0..6 occupied (7 cells) on a 5 x 7 canvas at offset (0, 0).
    truth = np.zeros((5, 7), dtype=bool)
    truth[2, :] = True
    # Prediction: (i, j) = (0,2) (1,2) (2,2) on the line, (3,3) one cell off it, (6,0) two cells off it.
    grid = np.full((5, 7), -1, dtype=np.int8)
    for i, j in ((0, 2), (1, 2), (2, 2), (3, 3), (6, 0)):
        grid[j, i] = 100
    return grid, truth


def test_map_prf_with_one_cell_tolerance():
    grid, truth = _line_case()
    m = map_prf(grid, (0, 0), truth, (0, 0), tolerance_cells=1, cell_size_m=0.05)
    # precision: (0,2) (1,2) (2,2) (3,3) have a truth cell within Chebyshev 1, (6,0) does not: 4/5.
    # recall: truth (0..4, 2) have a prediction within 1 ((3,2) and (4,2) via (3,3)); (5,2) and (6,2) are
    # 2 away from (3,3) and (6,0): 5/7. F1 = 2 (4/5)(5/7) / (4/5 + 5/7) = 40/53.
    assert m.precision == pytest.approx(0.8)
    assert m.recall == pytest.approx(5 / 7)
    assert m.f1 == pytest.approx(40 / 53)
    assert (m.n_pred_occupied, m.n_truth_occupied) == (5, 7)
    # nearest truth from each prediction: 0, 0, 0, 1, 2 -> 0.6 cells = 0.03 m
    assert m.mean_nearest_occupied_cells == pytest.approx(0.6)
    assert m.mean_nearest_occupied_m == pytest.approx(0.03)
    # nearest prediction from each truth cell: 0, 0, 0, 1, sqrt 2, sqrt 5, 2 -> / 7
    assert m.mean_nearest_predicted_cells == pytest.approx((3 + math.sqrt(2) + math.sqrt(5)) / 7)
    # coverage: known cells are only the 5 predictions; truth (5,2) and (6,2) have none within 1: 5/7
    assert m.coverage == pytest.approx(5 / 7)
    assert m.cross_entropy is None
    # strict (tolerance 0): precision 3/5, recall 3/7
    m0 = map_prf(grid, (0, 0), truth, (0, 0), tolerance_cells=0)
    assert (m0.precision, m0.recall) == (pytest.approx(0.6), pytest.approx(3 / 7))
    assert m0.mean_nearest_occupied_m is None
    # a free cell observed at (6, 1) covers (5, 2) and (6, 2): coverage 1, nothing else changes
    grid[1, 6] = 0
    m2 = map_prf(grid, (0, 0), truth, (0, 0))
    assert m2.coverage == pytest.approx(1.0) and m2.f1 == pytest.approx(40 / 53)


def test_map_prf_places_arrays_by_their_offsets():
    grid, truth = _line_case()
    # both shifted by the same global offset: same answer
    m = map_prf(grid, (-30, 12), truth, (-30, 12))
    assert m.f1 == pytest.approx(40 / 53)
    # a 1 x 1 grid at global (3, 2) (on the truth line) and one at (3, 4) (two rows above)
    one = np.array([[100]], dtype=np.int8)
    assert map_prf(one, (3, 2), truth, (0, 0), tolerance_cells=0).precision == 1.0
    far = map_prf(one, (3, 4), truth, (0, 0), tolerance_cells=1)
    assert far.precision == 0.0 and far.recall == 0.0 and far.f1 == 0.0


def test_map_cross_entropy_on_observed_cells():
    # Cells (0,0) occupied in truth with p = 0.9, (1,0) free with p = 0.2, (2,0) unobserved (p = 0.5,
    # left out): CE = -(ln 0.9 + ln 0.8) / 2 = (0.1053605 + 0.2231436) / 2 = 0.1642520.
    truth = np.array([[True, False, False]])
    grid = np.array([[100, 0, -1]], dtype=np.int8)
    prob = np.array([[0.9, 0.2, 0.5]])
    m = map_prf(grid, (0, 0), truth, (0, 0), probability=prob)
    assert m.n_observed == 2
    assert m.cross_entropy == pytest.approx(-(math.log(0.9) + math.log(0.8)) / 2, abs=1e-12)


def test_map_prf_rejects_bad_grids():
    with pytest.raises(MetricsError, match="grid\\[0, 1\\] = 50"):
        map_prf(np.array([[0, 50]], dtype=np.int8), (0, 0), np.zeros((1, 2), bool), (0, 0))
    with pytest.raises(MetricsError, match="probability"):
        map_prf(np.zeros((2, 2), np.int8), (0, 0), np.zeros((2, 2), bool), (0, 0), probability=np.zeros((1, 2)))


def test_map_prf_against_the_simulator_raster():
    # The truth raster scored against itself (as a thresholded grid) is perfect; shifted diagonally by 3 cells
    # (beyond the 1-cell tolerance) only crossings and corners still match (measured F1 0.077).
    from sonarslam.evaluation.sim import scenario_world
    occ, off = scenario_world("thesis-room").raster(0.05)
    grid = np.where(occ, 100, 0).astype(np.int8)
    m = map_prf(grid, off, occ, off)
    assert (m.precision, m.recall, m.f1, m.coverage) == (1.0, 1.0, 1.0, 1.0)
    shifted = map_prf(grid, (off[0] + 3, off[1] + 3), occ, off)
    assert shifted.f1 < 0.2
