"""Registration front-ends, score-surface covariance, odometry noise and the GTSAM pose graph."""
import numpy as np
import pytest

from sonarslam.factors.pose_graph import Isam2Session, PoseGraph
from sonarslam.factors.odometry import OdometryNoise, path_increments
from sonarslam.factors.registration import (REASON_TOO_FEW_SOURCE_POINTS, MatchParams, RegistrationError,
                                            to_between_covariance, transform_points)
from sonarslam.factors.registration_correlative import match_correlative
from sonarslam.factors.registration_icp import match_icp, match_kiss
from sonarslam.factors.se2 import between, compose, inverse


def walls(segs, step):
    pts = []
    for x0, y0, x1, y1 in segs:
        n = int(np.hypot(x1 - x0, y1 - y0) / step) + 1
        t = np.linspace(0.0, 1.0, n)
        pts.append(np.c_[x0 + t * (x1 - x0), y0 + t * (y1 - y0)])
    return np.vstack(pts)


# A 3 m x 2 m room with a 0.5 m partition: constrains x, y and yaw.
ROOM = [(0, 0, 3, 0), (3, 0, 3, 2), (3, 2, 0, 2), (0, 2, 0, 0), (1, 1, 1.5, 1)]
TRUE = np.array([0.08, -0.05, 0.04])      # target_T_source, inside the default +-0.25 m / +-0.1 rad window


def room_pair(step_target=0.035, seed=0):
    rng = np.random.default_rng(seed)
    target = walls(ROOM, step_target)
    sample = walls(ROOM, 0.035)
    sample = sample[rng.random(len(sample)) < 0.5]
    source = transform_points(inverse(TRUE), sample)     # the same walls seen from the source frame
    return source, target


def test_correlative_recovers_known_offset():
    source, target = room_pair()
    r = match_correlative(source, target, np.zeros(3), MatchParams())
    assert r.ok
    # exact distances in the refinement: sub-millimetre on noise-free points
    assert np.allclose(r.pose, TRUE, atol=2e-3)
    assert r.inlier_fraction > 0.95
    # without the score-surface covariance: the same pose, score and inlier fraction, no covariance
    q = match_correlative(source, target, np.zeros(3), MatchParams(), covariance=False)
    assert q.ok and np.array_equal(q.pose, r.pose) and q.score == r.score
    assert q.inlier_fraction == r.inlier_fraction and np.all(np.isnan(q.covariance_target))


@pytest.mark.parametrize("front_end", ["icp", "gicp", "kiss"])
def test_icp_front_ends_recover_known_offset(front_end):
    # ICP pairs points with their nearest neighbours: on a target sampled at one cell (35 mm) it stops
    # within a cell; on a dense (5 mm) target it reaches the offset to millimetres.
    source, target = room_pair(step_target=0.005)
    p = MatchParams(icp_max_iterations=200)
    if front_end == "kiss":
        r = match_kiss(source, target, np.zeros(3), p)
    else:
        r = match_icp(source, target, np.zeros(3), p, method="gicp" if front_end == "gicp" else "point_to_point")
    assert r.ok, r.reason
    assert np.allclose(r.pose[:2], TRUE[:2], atol=0.01)
    assert abs(r.pose[2] - TRUE[2]) < 0.01


def test_corridor_covariance_weak_along_strong_across():
    # Two parallel walls along x, 1.2 m apart, no features: x unobservable, y and yaw observable.
    cor = walls([(0, 0, 4, 0), (0, 1.2, 4, 1.2)], 0.035)
    src = transform_points(inverse(TRUE), cor[(cor[:, 0] > 1) & (cor[:, 0] < 2.5)])
    r = match_correlative(src, cor, np.zeros(3), MatchParams())
    assert r.ok
    assert r.constrained_directions == 1
    assert abs(r.pose[1] - TRUE[1]) < 0.005          # across: recovered
    var_along, var_across = r.covariance_target[0, 0], r.covariance_target[1, 1]
    assert var_along > 100 * var_across
    # Rotated corridor (walls along the 45 deg diagonal): the weak axis rotates with it.
    rot = np.array([0.0, 0.0, np.pi / 4])
    r2 = match_correlative(transform_points(rot, src), transform_points(rot, cor),
                           np.zeros(3), MatchParams())
    assert r2.ok
    evals, evecs = np.linalg.eigh(r2.covariance_target[:2, :2])
    weak = evecs[:, np.argmax(evals)]
    assert abs(abs(weak @ np.array([1, 1]) / np.sqrt(2)) - 1) < 0.05


def test_a_round_room_leaves_the_yaw_unconstrained_and_a_corner_does_not():
    # A circular wall about the source origin: any turn about it fits, so the yaw is flagged and given the
    # capped sigma; both translations are still fixed. An L-shaped corner fixes all three.
    a = np.linspace(0.0, 2 * np.pi, 360, endpoint=False)
    ring = 2.0 * np.c_[np.cos(a), np.sin(a)]
    r = match_correlative(ring, ring, np.zeros(3), MatchParams())
    assert r.ok and r.constrained_directions == 2 and not r.yaw_constrained
    assert np.isclose(r.covariance_target[2, 2], MatchParams().unconstrained_sigma_rad ** 2)
    corner = walls([(0, 0, 3, 0), (0, 0, 0, 2)], 0.035)
    src = transform_points(inverse(TRUE), corner[(corner[:, 0] < 2.2) & (corner[:, 1] < 1.6)])
    r = match_correlative(src, corner, np.zeros(3), MatchParams())
    assert r.ok and r.constrained_directions == 2 and r.yaw_constrained
    assert r.covariance_target[2, 2] < 0.01 * MatchParams().unconstrained_sigma_rad ** 2


def test_uninformative_submap_gives_no_factor():
    # An open hall: a handful of points from one far pillar.
    target = walls(ROOM, 0.035)
    src = np.array([[1.0, 1.0], [1.03, 1.0], [1.06, 1.0], [1.0, 1.03]])
    r = match_correlative(src, target, np.zeros(3), MatchParams())
    assert not r.ok and r.reason == REASON_TOO_FEW_SOURCE_POINTS
    r = match_kiss(src, target, np.zeros(3), MatchParams())
    assert not r.ok and r.reason == REASON_TOO_FEW_SOURCE_POINTS


def test_bad_input_names_the_argument():
    with pytest.raises(RegistrationError, match="source"):
        match_correlative(np.zeros((5, 3)), np.zeros((30, 2)), np.zeros(3), MatchParams())
    with pytest.raises(RegistrationError, match="window_xy_m"):
        MatchParams(window_xy_m=-1.0)


def test_between_covariance_rotates_translation_into_source_frame():
    # Pose with yaw 90 deg: a target-frame x uncertainty is the source frame's -y... i.e. xi_t = R^T d_t
    # with R = [[0, -1], [1, 0]]: d_t = (1, 0) -> xi_t = (0, -1): variance moves from x to y.
    cov_t = np.diag([4.0, 1.0, 0.5])
    out = to_between_covariance(np.array([0.0, 0.0, np.pi / 2]), cov_t)
    assert np.allclose(out, np.diag([1.0, 4.0, 0.5]), atol=1e-12)


def test_odometry_noise_grows_with_distance_and_rotation():
    n = OdometryNoise()
    a = n.covariance(0.0, 0.0)
    b = n.covariance(1.0, 0.0)
    c = n.covariance(1.0, 1.0)
    # var_xy(1 m) = 0.005^2 + 4e-4 * 1 = 4.25e-4; var_yaw(1 m, 1 rad) = 0.002^2 + 1e-4 + 4e-4 = 5.04e-4
    assert np.isclose(b[0, 0], 4.25e-4) and np.isclose(c[2, 2], 5.04e-4)
    assert a[0, 0] < b[0, 0] and b[2, 2] < c[2, 2]
    d, r = path_increments(np.array([[0, 0, 0], [1, 0, 0.5], [1, 1, 0.0]]))
    assert np.allclose(d, [0, 1, 2]) and np.allclose(r, [0, 0.5, 1.0])


def _square_graph(kernel):
    truth = np.array([[0, 0, 0], [1, 0, np.pi / 2], [1, 1, np.pi], [0, 1, -np.pi / 2], [0, 0, 0]], float)
    rng = np.random.default_rng(1)
    pg = PoseGraph(kernel)
    est = truth[0].copy()
    for k in range(5):
        if k > 0:
            z = between(truth[k - 1], truth[k]) + rng.normal(0, 0.05, 3)
            est = compose(est, z)
        pg.add_node(est)
        if k == 0:
            pg.add("prior", 0, 0, truth[0], np.eye(3) * 1e-6)
        else:
            pg.add("odometry", k - 1, k, z, np.eye(3) * 0.05 ** 2)
    pg.add("loop", 0, 4, np.zeros(3), np.eye(3) * 0.01 ** 2)              # true loop
    return pg, truth


@pytest.mark.parametrize("kernel", ["cauchy", "gnc"])
def test_false_loop_is_down_weighted(kernel):
    pg, truth = _square_graph(kernel)
    clean = pg.optimize()
    pg2, _ = _square_graph(kernel)
    pg2.add("loop", 1, 3, np.array([3.0, 0.0, 0.0]), np.eye(3) * 0.01 ** 2)   # false: 3 m off
    r = pg2.optimize()
    assert r.loop_weights[0] > 0.5 and r.loop_weights[1] < 0.01
    err_clean = np.abs(clean.poses - truth)[:, :2].max()
    err = np.abs(r.poses - truth)[:, :2].max()
    assert err < 2 * err_clean + 0.01
    # Without a kernel the false loop wrecks the solution (the test can fail).
    pg3, _ = _square_graph("none")
    pg3.add("loop", 1, 3, np.array([3.0, 0.0, 0.0]), np.eye(3) * 0.01 ** 2)
    assert np.abs(pg3.optimize().poses - truth)[:, :2].max() > 0.5


def test_robust_kinds_put_the_kernel_on_sequential_factors():
    # A false sequential factor 3 m off between nodes 1 and 3 of the square: with "sequential" among the
    # robust kinds its Cauchy weight at the solution is tiny and the square stays within 2x the clean error
    # (+1 cm); by default (loops and lines only) it is a plain Gaussian and drags the square > 0.5 m.
    pg, truth = _square_graph("cauchy")
    err_clean = np.abs(pg.optimize().poses - truth)[:, :2].max()
    for robust_kinds, wrecked in ((("loop", "line", "sequential"), False), (("loop", "line"), True)):
        pg2 = PoseGraph("cauchy", robust_kinds=robust_kinds)
        for k, p in enumerate(pg.values_to_array(pg.initial)):
            pg2.add_node(p)
        for rec in pg.records:
            pg2.add(rec.kind, rec.i, rec.j, rec.measured, rec.covariance)
        bad = pg2.add("sequential", 1, 3, np.array([3.0, 0.0, 0.0]), np.eye(3) * 0.01 ** 2)
        assert bad.robust is not wrecked
        r = pg2.optimize()
        err = np.abs(r.poses - truth)[:, :2].max()
        assert (err > 0.5) if wrecked else (err < 2 * err_clean + 0.01 and pg2.factor_weight(bad, r.poses) < 0.01)
    with pytest.raises(ValueError, match="robust_kinds"):
        PoseGraph("cauchy", robust_kinds=("prior",))


def test_copy_keeps_nodes_and_chosen_factors_under_another_kernel():
    # copy(): the same factors in the same order (a filter drops some), nodes at the given poses, another
    # loop kernel; the mapping names each copied record. Solved, the GNC copy equals a GNC graph built so.
    pg, truth = _square_graph("cauchy")
    false = pg.add("loop", 1, 3, np.array([3.0, 0.0, 0.0]), np.eye(3) * 0.01 ** 2)
    cp, moved = pg.copy("gnc", truth, keep=lambda r: r is not false)
    assert cp.loop_kernel == "gnc" and cp.n_nodes == pg.n_nodes and id(false) not in moved
    assert [(r.kind, r.i, r.j) for r in cp.records] == [(r.kind, r.i, r.j) for r in pg.records if r is not false]
    assert all(moved[id(r)].kind == r.kind and np.array_equal(moved[id(r)].measured, r.measured)
               for r in pg.records if r is not false)
    assert np.allclose(cp.values_to_array(cp.initial), truth)
    clean, _ = _square_graph("gnc")
    assert np.allclose(cp.optimize().poses, clean.optimize(initial=truth).poses, atol=1e-9)


def test_isam2_matches_batch():
    pg, truth = _square_graph("cauchy")
    batch = pg.optimize().poses
    pg2 = PoseGraph("cauchy")
    s = Isam2Session(pg2)
    for k in range(pg.n_nodes):
        pg2.add_node(pg.values_to_array(pg.initial)[k])
        for rec in pg.records:
            if max(rec.i, rec.j) == k:
                pg2.add(rec.kind, rec.i, rec.j, rec.measured, rec.covariance)
        est = s.step(extra_updates=2 if k == pg.n_nodes - 1 else 0)
    # ISAM2 relinearises only variables that moved more than its threshold (0.01): within ~1 cm.
    assert np.allclose(est, batch, atol=1e-2)


# --- coarse-to-fine search and the search prior ---------------------------------------------------------
def test_coarse_to_fine_recovers_a_large_offset():
    # The drift of a lap: 1.2 m and 8 deg off the guess, in a +-2 m / +-0.25 rad window (coarse stage on
    # 4-cell steps and 2 deg over a max-pooled field, then the fine lattice, then refinement).
    rng = np.random.default_rng(0)
    target = walls(ROOM, 0.035)
    true = np.array([1.2, -0.7, np.radians(8.0)])
    sample = walls(ROOM, 0.035)
    source = transform_points(inverse(true), sample[rng.random(len(sample)) < 0.5])
    p = MatchParams(window_xy_m=2.0, window_yaw_rad=0.25, prior_sigma_xy_m=1.0, prior_sigma_yaw_rad=0.15)
    r = match_correlative(source, target, np.zeros(3), p)
    assert r.ok
    assert np.allclose(r.pose[:2], true[:2], atol=0.01) and abs(r.pose[2] - true[2]) < np.radians(0.3)


def test_search_prior_keeps_a_flat_direction_at_the_guess():
    # A featureless corridor along x: every x shift scores the same. Without a prior the lattice argmax
    # is the first maximum (the window's -x edge); with one the match stays at the guess along x.
    cor = walls([(0, 0, 6, 0), (0, 1.2, 6, 1.2)], 0.035)
    src = cor[(cor[:, 0] > 2) & (cor[:, 0] < 3.5)] + [0.0, 0.03]         # 3 cm off across
    flat = match_correlative(src, cor, np.zeros(3), MatchParams(window_xy_m=0.2, coarse_cells=1))
    held = match_correlative(src, cor, np.zeros(3), MatchParams(window_xy_m=0.2, coarse_cells=1,
                                                                 prior_sigma_xy_m=0.1))
    assert abs(flat.pose[0]) > 0.15                       # the artefact the prior is there for
    assert abs(held.pose[0]) < 0.02
    assert abs(held.pose[1] + 0.03) < 0.005               # across is still measured


# --- lines -------------------------------------------------------------------------------------------------
def test_extract_lines_finds_walls_and_rejects_a_sonar_arc():
    from sonarslam.factors.lines import extract_lines
    rng = np.random.default_rng(2)
    wall_a = np.c_[np.linspace(0, 3, 90), np.full(90, 1.35)] + rng.normal(0, 0.01, (90, 2))
    wall_b = np.c_[np.linspace(0.5, 3, 75), np.full(75, -1.35)] + rng.normal(0, 0.01, (75, 2))
    # A curved run of points (a parabola of 3 cm sagitta over 1.5 m, about what the arcs of a reading
    # at 1-2 m leave): within the 4 cm inlier band of a line, so only the straightness test rejects it.
    u = np.linspace(-1, 1, 60)
    arc = np.c_[6.75 + 0.75 * u, -5 + 0.03 * (1 - u ** 2)]
    lines = extract_lines(np.vstack([wall_a, wall_b, arc]), seed=0, min_length_m=1.0, min_points=25)
    assert len(lines) == 2
    ys = sorted(float(l.centroid[1]) for l in lines)
    assert abs(ys[0] + 1.35) < 0.01 and abs(ys[1] - 1.35) < 0.01
    assert all(abs(np.sin(l.angle)) < np.sin(np.radians(0.5)) for l in lines)
    # the same run is a line if the straightness test is relaxed (so the test above can fail)
    assert len(extract_lines(np.vstack([wall_a, wall_b, arc]), seed=0, min_length_m=1.0, min_points=25,
                             max_sagitta_m=0.05)) == 3


def test_match_lines_measures_yaw_and_across_from_collinear_walls_that_do_not_overlap():
    from sonarslam.factors.lines import Line, match_lines
    # Frame a: corridor walls y = +-1.35 seen over x in [-2.5, 1.4]; frame b is 2.5 m further on and
    # sees x in [0.4, 3.9] of frame a, i.e. [-2.1, 1.4] of its own frame, with the walls overlapping only
    # over 1 m. True a_T_b: (2.5, 0.04, 0.01 rad); the guess has yaw 0 and y 0.
    def wall(y, t0, t1):
        return Line(np.array([0.5 * (t0 + t1), y]), np.array([1.0, 0.0]), -(t1 - t0) / 2, (t1 - t0) / 2, 100, 0.02)
    lines_a = [wall(1.35, -2.5, 1.4), wall(-1.35, -2.5, 1.4)]
    true = np.array([2.5, 0.04, 0.01])
    lines_b = [l.transformed(inverse(true)) for l in [wall(1.35, 0.4, 3.9), wall(-1.35, 0.4, 3.9)]]
    lines_b = [Line(l.centroid, l.direction * np.sign(l.direction[0]), l.t_min, l.t_max, l.n, l.rms_m)
               for l in lines_b]
    m = match_lines(lines_a, lines_b, np.array([2.5, 0.0, 0.0]), max_gap_m=3.0)
    assert m.ok and m.pairs == 2
    assert abs(m.pose[2] - true[2]) < 1e-9                # yaw: exact on noise-free lines
    assert abs(m.pose[1] - true[1]) < 1e-3                # across the walls
    assert m.covariance[0, 0] > 100 * m.covariance[1, 1]  # along the walls: nothing measured
    # lines too far apart across (a different wall) are not paired
    far = [Line(l.centroid + [0, 0.5], l.direction, l.t_min, l.t_max, l.n, l.rms_m) for l in lines_b]
    assert not match_lines(lines_a, far, np.array([2.5, 0.0, 0.0])).ok
