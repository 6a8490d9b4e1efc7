"""The reference trajectory solved from relations: exactness on noise-free relations, components with and
without odometry bridges, coverage, interpolation along the odometry; the Freiburg files."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sonarslam.evaluation.reference import ReferenceError, despiked, reference_summary, solve_reference
from sonarslam.evaluation.relations import Relations, load_relations
from sonarslam.factors.se2 import between

from conftest import dataset_path

R_M, V_MPS = 2.0, 0.5          # circle radius [m], speed [m/s]: yaw rate 0.25 rad/s


def circle(t: np.ndarray) -> np.ndarray:
    """A robot driving a circle of radius R counter-clockwise from (0, 0) heading +x."""
    a = V_MPS / R_M * t
    return np.c_[R_M * np.sin(a), R_M * (1 - np.cos(a)), a]


def chain(t: np.ndarray, pairs: list[tuple[int, int]] | None = None, source: str = "synthetic") -> Relations:
    """Noise-free relations between consecutive stamps (and the extra index pairs) of the circle."""
    p = circle(t)
    idx = [(k, k + 1) for k in range(len(t) - 1)] + list(pairs or [])
    a, b = np.array([i for i, _ in idx]), np.array([j for _, j in idx])
    return Relations(t[a], t[b], between(p[a], p[b]), source, np.zeros((len(a), 3)))


def concat(*rels: Relations) -> Relations:
    return Relations(np.concatenate([r.t1 for r in rels]), np.concatenate([r.t2 for r in rels]),
                     np.concatenate([r.motion for r in rels]), "synthetic", None)


def test_noise_free_relations_give_back_the_trajectory():
    t = np.arange(0.0, 30.0, 1.0)
    ref = solve_reference(chain(t, [(0, 25), (3, 28)]))
    assert ref.n_components == 1 and ref.bridged and ref.info["bridges"] == 0
    # the gauge is the first stamp at the origin, and the circle starts there: poses equal the truth
    np.testing.assert_allclose(ref.poses[:, :2], circle(t)[:, :2], atol=1e-6)
    np.testing.assert_allclose(np.cos(ref.poses[:, 2] - circle(t)[:, 2]), 1.0, atol=1e-10)
    s = reference_summary(ref, chain(t, [(0, 25), (3, 28)]))
    assert s["self_relation_error"]["trans_mean_m"] < 1e-6
    # path: 29 chords of a circle, each 2 R sin(0.25 / 2)
    assert s["path_m"] == pytest.approx(29 * 2 * R_M * math.sin(0.125), rel=1e-6)


def test_two_components_without_odometry_are_two_frames():
    t = np.arange(0.0, 20.0, 1.0)
    rel = concat(chain(t[:10]), chain(t[12:]))          # stamps 10, 11 never appear; 9 -> 12 not related
    ref = solve_reference(rel)
    assert ref.n_components == 2 and not ref.bridged
    np.testing.assert_array_equal(ref.component, [0] * 10 + [1] * 8)
    # within a component the relative poses are exact; across the two there is no answer
    want = between(circle(t[[2]]), circle(t[[7]]))
    np.testing.assert_allclose(ref.relative(np.array([2.0]), np.array([7.0])), want, atol=1e-6)
    assert np.all(np.isnan(ref.relative(np.array([2.0]), np.array([15.0]))))
    assert not ref.comparable(np.array([2.0]), np.array([15.0]))[0]
    # the gap between the components (9 s .. 12 s) is not covered
    np.testing.assert_array_equal(ref.covered(np.array([8.5, 10.0, 12.0, 25.0])), [True, False, True, False])


def test_odometry_bridges_components_into_one_frame():
    t = np.arange(0.0, 20.0, 1.0)
    rel = concat(chain(t[:10]), chain(t[12:]))
    odom_t = np.arange(-1.0, 21.0, 0.1)
    ref = solve_reference(rel, odom_t, circle(odom_t))    # odometry equal to the truth
    assert ref.n_components == 2 and ref.bridged and ref.info["bridges"] == 1
    # the bridge 9 s -> 12 s is 3 s of odometry at 0.5 m/s (1.5 m of arc)
    assert ref.info["bridge_odometry_path_m"] == pytest.approx(1.5, abs=1e-3)
    want = between(circle(t[[2]]), circle(t[[15]]))
    np.testing.assert_allclose(ref.relative(np.array([2.0]), np.array([15.0])), want, atol=1e-6)
    # bridged: the gap between the components is covered, placed along the odometry
    np.testing.assert_allclose(ref.poses_at(np.array([10.5]))[0, :2], circle(np.array([10.5]))[0, :2], atol=1e-6)


def test_interpolation_follows_the_odometry_and_respects_max_gap():
    t = np.arange(0.0, 21.0, 2.0)                          # nodes 2 s apart: 0.5 rad of arc each
    rel = chain(t)
    q = np.array([1.0, 5.0])
    linear = solve_reference(rel)
    # without odometry: the chord's midpoint, R (1 - cos(0.25)) = 0.0622 m inside the arc
    err = np.hypot(*(linear.poses_at(q)[:, :2] - circle(q)[:, :2]).T)
    np.testing.assert_allclose(err, R_M * (1 - math.cos(0.25)), atol=1e-6)
    odom_t = np.arange(0.0, 20.01, 0.05)
    along = solve_reference(rel, odom_t, circle(odom_t))
    np.testing.assert_allclose(along.poses_at(q)[:, :2], circle(q)[:, :2], atol=1e-6)
    # a max gap below the node spacing leaves only the nodes themselves covered
    tight = solve_reference(rel, max_gap_s=1.5)
    np.testing.assert_array_equal(tight.covered(np.array([1.0, 2.0, 4.0])), [False, True, True])
    assert np.all(np.isnan(tight.poses_at(np.array([1.0]))))


def test_noisy_relations_least_squares_and_bad_input():
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 40.0, 1.0)
    rel = chain(t, [(0, 30), (5, 35), (2, 38)])
    noisy = Relations(rel.t1, rel.t2, rel.motion + rng.normal(0, [0.01, 0.01, 0.005], rel.motion.shape),
                      "noisy", None)
    s = reference_summary(solve_reference(noisy), noisy)
    # the solution spreads the noise: its own error is above 0 and below the injected noise's (~0.0125 m)
    assert 0 < s["self_relation_error"]["trans_mean_m"] < 0.0125
    with pytest.raises(ReferenceError, match="not inside the odometry's span"):
        solve_reference(rel, np.array([5.0, 6.0]), np.zeros((2, 3)))
    with pytest.raises(ReferenceError, match="must be > 0"):
        solve_reference(rel, sigma_xy_m=0.0)


def test_despiked_drops_a_sample_out_of_order():
    t = np.arange(6.0)
    p = np.c_[np.arange(6.0) * 0.1, np.zeros(6), np.zeros(6)]
    # a sample from the future: sample 3 via 0.2 -> 0.9 -> 0.4 adds 1.0 m to the direct 0.2 m; its
    # neighbour 4 (0.9 -> 0.4 -> 0.5) is bad too but never dropped in the same round, and fine after
    p[3, 0] = 0.9
    kt, kp = despiked(t, p)
    np.testing.assert_array_equal(kt, [0, 1, 2, 4, 5])


@pytest.mark.parametrize("name, components", [("intel", 4), ("aces", 13), ("fr079", 1)])
def test_freiburg_reference_is_consistent(name, components):
    rel = load_relations(dataset_path("freiburg", name, f"{name}.relations"))
    ref = solve_reference(rel)
    s = reference_summary(ref, rel)
    assert s["components"] == components and s["nodes"] == len(np.unique(np.r_[rel.t1, rel.t2]))
    # measured 2026-12-16: own relation error 0.0067 / 0.0028 / 0.0090 m
    assert s["self_relation_error"]["trans_mean_m"] < 0.01
    if name == "intel":
        assert 500 < s["path_m"] < 520           # 509.0 m measured


def test_placement_check_says_how_well_stamps_between_nodes_are_placed():
    """Every other node left out and placed from the rest: exact through odometry that is the truth, off by
    the chord's sagitta and the arc's heading along straight lines (nodes 2 s apart, 4 s once thinned)."""
    from sonarslam.evaluation.reference import placement_check
    t = np.arange(0.0, 41.0, 2.0)
    rel = chain(t)
    odom_t = np.arange(0.0, 40.01, 0.05)
    through = placement_check(solve_reference(rel, odom_t, circle(odom_t)))
    assert through["through"] == "odometry" and through["nodes"] == 10 and through["gap_median_s"] == 4.0
    assert through["xy_p90_m"] < 1e-6 and through["yaw_p90_deg"] < 1e-4
    line = placement_check(solve_reference(rel))
    # the left-out node is the middle of a 1 rad arc: the chord's midpoint R (1 - cos 0.5) inside it, the
    # heading interpolated exactly (the circle turns at a constant rate)
    assert line["through"] == "straight lines"
    assert line["xy_median_m"] == pytest.approx(R_M * (1 - math.cos(0.5)), rel=1e-4)
    assert line["yaw_p90_deg"] < 1e-4
    s = reference_summary(solve_reference(rel), rel)
    assert s["placement"] == line
    assert placement_check(solve_reference(chain(np.array([0.0, 1.0])))) is None


def weave(t: np.ndarray) -> np.ndarray:
    """A path whose yaw rate changes (a time shift of its odometry shows in its yaw increments)."""
    tt = np.arange(0.0, t.max() + 1.0, 0.01)
    yaw = 0.8 * np.sin(0.4 * tt)
    x = np.cumsum(0.5 * np.cos(yaw)) * 0.01
    y = np.cumsum(0.5 * np.sin(yaw)) * 0.01
    return np.c_[np.interp(t, tt, x), np.interp(t, tt, y), np.interp(t, tt, yaw)]


def test_odometry_stamped_early_is_timed_by_the_relations_and_placed_better():
    from sonarslam.evaluation.reference import odometry_time_offset, placement_check
    t = np.arange(1.0, 60.0, 1.0)
    p = weave(t)
    a, b = np.arange(len(t) - 1), np.arange(1, len(t))
    rel = Relations(t[a], t[b], between(p[a], p[b]), "weave", None)
    to = np.arange(0.0, 61.0, 0.02)
    odo_t, odo_p = to - 0.12, weave(to)             # stamped 0.12 s early against the relations
    d, info = odometry_time_offset(rel, odo_t, odo_p)
    assert d == pytest.approx(0.12, abs=1e-9) and info["relations"] >= 20
    assert info["yaw_median_deg_at_offset"] < 0.1 * info["yaw_median_deg_at_zero"]
    aligned = solve_reference(rel, odo_t, odo_p)
    plain = solve_reference(rel, odo_t, odo_p, align_time=False)
    assert aligned.info["odometry_time_offset"]["offset_s"] == pytest.approx(0.12)
    assert placement_check(aligned)["yaw_p90_deg"] < 0.5 * placement_check(plain)["yaw_p90_deg"]
    # a straight drive gives no turning relation to time it by
    line = Relations(t[a], t[b], np.c_[np.full(len(a), 0.5), np.zeros(len(a)), np.zeros(len(a))], "line", None)
    d, info = odometry_time_offset(line, odo_t, np.c_[0.5 * to, 0 * to, 0 * to])
    assert d == 0.0 and "fewer than 20" in info["reason"]
