"""Odometry noise fitted to relations: a simulated odometry with known noise gives its parameters back;
the normalised errors of the right model are chi-square; leave-one-log-out on simulated logs; the
Freiburg logs (skipped when the datasets are absent)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sonarslam.evaluation.loo import (CHI2_95_3DOF, LooError, OdometrySamples, fit_noise, folds, format_report,
                                      leave_one_out, main, nees_stats, relation_samples, yaw_drift)
from sonarslam.evaluation.relations import Relations
from sonarslam.factors.odometry import OdometryNoise
from sonarslam.factors.se2 import between, compose

from conftest import dataset_path

# The simulated model: xy 2.5e-3 m^2/m (real.yaml's intel fit), yaw 4e-5 rad^2/m and 1e-4 rad^2/rad, floors
# 0.02 m / 0.01 rad (white noise on each relation's end pose). The yaw noise is kept small because the
# model has no xy-yaw coupling: a heading error met early in a stretch swings the rest of it sideways,
# and with real.yaml's yaw noise (4e-4, 7e-3) the fit's xy slope comes out 7.1e-3, 2.8x the simulated
# 2.5e-3 (seed 0), the NEES of the xy part under the simulated model 4.6 instead of 2.
TRUE = OdometryNoise(floor_xy_m=0.02, xy_var_m2_per_m=2.5e-3, floor_yaw_rad=0.01, yaw_var_rad2_per_m=4e-5,
                     yaw_var_rad2_per_rad=1e-4)


def simulated_log(seed: int, n: int = 4000, name: str = "sim", noise: OdometryNoise = TRUE) -> OdometrySamples:
    """n independent stretches of odometry, each 0.1-3 m long (steps of 5 cm, random curvature; 30 % of
    them start with a turn in place), integrated step by step with the random-walk noise of ``noise``,
    plus the floor's white noise on the end pose; the relation is the true motion and the error
    true^-1 odometry, as relation_samples takes it."""
    rng = np.random.default_rng(seed)
    max_steps = 60
    steps = rng.integers(2, max_steps, n)
    live = np.arange(max_steps)[None, :] < steps[:, None]                 # (n, max_steps)
    ds = np.where(live, 0.05, 0.0)
    dth = np.where(live, rng.normal(0.0, 0.03, (n, max_steps)), 0.0)
    turn = (rng.random(n) < 0.3)[:, None] & (np.arange(max_steps)[None, :] < (steps // 2)[:, None])
    ds = np.where(turn, 0.0, ds)
    dth = np.where(turn, rng.normal(0.0, 0.2, (n, max_steps)), dth)
    e = np.zeros((n, 3))      # odometry pose error in the frame of the true pose so far
    for k in range(max_steps):
        s, th = ds[:, k], dth[:, k]
        w = rng.normal(0.0, 1.0, (n, 3)) * np.c_[np.sqrt(noise.xy_var_m2_per_m * s),
                                                   np.sqrt(noise.xy_var_m2_per_m * s),
                                                   np.sqrt(noise.yaw_var_rad2_per_m * s
                                                           + noise.yaw_var_rad2_per_rad * np.abs(th))]
        step = np.c_[s, np.zeros(n), th]
        e = between(step, compose(e, step + w))
    e = e + rng.normal(0.0, [noise.floor_xy_m, noise.floor_xy_m, noise.floor_yaw_rad], (n, 3))
    return OdometrySamples(name, e, ds.sum(axis=1), np.abs(dth).sum(axis=1))


@pytest.fixture(scope="module")
def sim():
    return simulated_log(0)


def test_fit_gives_back_the_simulated_noise(sim):
    f = fit_noise(sim)
    # measured over seeds 0-5, fitted / true: xy slope 0.98-1.08, yaw per m 0.70-1.25, yaw per rad 0.90-1.12,
    # floors 0.93-1.06 (seed 0: 1.04, 1.21, 0.97, 0.97 / 0.96)
    assert f.xy_var_m2_per_m == pytest.approx(TRUE.xy_var_m2_per_m, rel=0.2)
    assert f.floor_xy_m == pytest.approx(TRUE.floor_xy_m, rel=0.15)
    assert f.yaw_var_rad2_per_m == pytest.approx(TRUE.yaw_var_rad2_per_m, rel=0.35)
    assert f.yaw_var_rad2_per_rad == pytest.approx(TRUE.yaw_var_rad2_per_rad, rel=0.2)
    assert f.floor_yaw_rad == pytest.approx(TRUE.floor_yaw_rad, rel=0.2)


def test_nees_of_the_true_model_is_chi_square(sim):
    s = nees_stats(sim, TRUE)
    assert s["nees_mean"] == pytest.approx(3.0, abs=0.25)
    assert s["within_95"] == pytest.approx(0.95, abs=0.015)
    # a model 10x too confident fails both
    tight = OdometryNoise(0.002, 2.5e-4, 0.001, 4e-5, 7e-4)
    assert nees_stats(sim, tight)["within_95"] < 0.5
    assert CHI2_95_3DOF == pytest.approx(7.8147, abs=1e-4)


def test_fit_keeps_coefficients_non_negative():
    # errors that do not grow with the path: the slopes are held at 0 and the floors take it all
    rng = np.random.default_rng(3)
    n = 2000
    s = OdometrySamples("flat", rng.normal(0.0, [0.05, 0.05, 0.02], (n, 3)), rng.uniform(0.1, 3.0, n),
                        rng.uniform(0.0, 2.0, n))
    f = fit_noise(s)
    assert f.xy_var_m2_per_m < 2e-4 and f.yaw_var_rad2_per_m < 2e-5 and f.yaw_var_rad2_per_rad < 2e-5
    assert f.floor_xy_m == pytest.approx(0.05, rel=0.05) and f.floor_yaw_rad == pytest.approx(0.02, rel=0.05)


def test_leave_one_out_report_on_simulated_logs():
    logs = [simulated_log(1, 800, "a"), simulated_log(2, 800, "b"), simulated_log(3, 800, "c")]
    rep = leave_one_out(logs)
    assert [f["held_out"] for f in rep["folds"]] == ["a", "b", "c"]
    for f in rep["folds"]:
        fold, default = f["scores"]["fold_fit"], f["scores"]["defaults"]
        # the held-out log has the same noise: the fold's fit is near chi-square, the defaults are not
        assert fold["within_95"] == pytest.approx(0.95, abs=0.03)
        assert default["nees_mean"] > 3 * fold["nees_mean"]          # 14.8 vs 3.0 on "a"
    text = format_report(rep)
    assert "without a" in text and "all logs" in text and "held out" in text
    with pytest.raises(LooError, match="at least 2 logs"):
        leave_one_out(logs[:1])


def test_yaw_drift_recovers_an_injected_drift(sim):
    # 2 deg per metre of path added to every yaw error; the zero-mean noise leaves the slope within 0.1 deg/m
    drift = math.radians(2.0)
    e = sim.error.copy()
    e[:, 2] += drift * sim.path_m
    got = yaw_drift(OdometrySamples("drift", e, sim.path_m, sim.rot_rad))
    assert math.degrees(got) == pytest.approx(2.0, abs=0.1)
    assert abs(math.degrees(yaw_drift(sim))) < 0.1


def test_generic_folds_hand_made():
    # fit = mean of the others' numbers, score = held-out minus model: hand-computable
    items = [1.0, 2.0, 6.0]
    f = folds(items, lambda xs: sum(xs) / len(xs), lambda x, m: x - m, {"zero": 0.0})
    assert [r["fit"] for r in f] == [4.0, 3.5, 1.5]
    assert [r["scores"]["fold_fit"] for r in f] == [-3.0, -1.5, 4.5]
    assert [r["scores"]["all_logs_fit"] for r in f] == [-2.0, -1.0, 3.0]
    assert [r["scores"]["zero"] for r in f] == items


def test_relation_samples_from_odometry_and_path_limit():
    # odometry = truth on a straight line at 1 m/s, one relation 2 m long reporting 0.1 m too little, one
    # 5 m long (beyond the 3 m path limit), one outside the odometry
    t = np.arange(0.0, 10.01, 0.1)
    odo = np.c_[t, np.zeros_like(t), np.zeros_like(t)]
    rel = Relations(np.array([1.0, 2.0, 9.0]), np.array([3.0, 7.0, 12.0]),
                    np.array([[1.9, 0.0, 0.0], [5.0, 0.0, 0.0], [3.0, 0.0, 0.0]]), "line", None)
    s = relation_samples(rel, t, odo)
    assert len(s) == 1
    np.testing.assert_allclose(s.error[0], [0.1, 0.0, 0.0], atol=1e-9)
    assert s.path_m[0] == pytest.approx(2.0) and s.rot_rad[0] == pytest.approx(0.0)


@pytest.mark.slow
def test_freiburg_leave_one_out_runs(capsys):
    import json
    root = dataset_path("freiburg").parent
    assert main(["--datasets", str(root), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert [f["held_out"] for f in rep["folds"]] == ["intel", "aces", "fr079"]
    # measured 2026-12-16: the fold fits hold 87-98 % of the held-out relations within the 95 % bound,
    # today's defaults 23-43 %
    for f in rep["folds"]:
        assert f["scores"]["fold_fit"]["within_95"] > 0.8 and f["scores"]["defaults"]["within_95"] < 0.6, f
    assert main(["--datasets", str(root), "--max-path-m", "0"]) == 2
