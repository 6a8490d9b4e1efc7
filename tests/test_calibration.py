"""Odometry calibration in the factor graph (factors/calibration.py and PoseGraph's calibration variable)."""
import gtsam
import numpy as np
import pytest

from sonarslam.factors import calibration as cal
from sonarslam.factors.pose_graph import Isam2Session, PoseGraph
from sonarslam.factors.odometry import OdometryNoise
from sonarslam.factors.se2 import between, compose, wrap_angle

DEG = np.pi / 180.0


# --- a simulated course with revisits ------------------------------------------------------------------
def course_steps(laps: int = 2, step_m: float = 0.05) -> np.ndarray:
    """(n, 2) true body steps (forward distance [m], heading change [rad]) of an 8 m x 5 m rectangle
    driven counter-clockwise then clockwise (a figure of eight: turns both ways make the rotation scale
    observable apart from the drift), corners of 0.5 m radius, ``laps`` times."""
    steps = []
    for _ in range(laps):
        for sign in (1.0, -1.0):
            for side in (8.0, 5.0, 8.0, 5.0):
                steps += [(step_m, 0.0)] * int(round((side - 1.0) / step_m))
                n = int(round(0.5 * np.pi / 2 / step_m))
                steps += [(0.5 * np.pi / 2 / n, sign * np.pi / 2 / n)] * n
    return np.array(steps)


def integrate(steps: np.ndarray) -> np.ndarray:
    """(n + 1, 3) poses from body steps (ds, dtheta), each an arc of length ds turning by dtheta (its chord
    is ds sinc(dtheta / 2) long, at dtheta / 2 from the heading: the continuous motion, sampled)."""
    th = np.r_[0.0, np.cumsum(steps[:, 1])]
    chord = steps[:, 0] * np.sinc(steps[:, 1] / (2 * np.pi))
    a = th[:-1] + 0.5 * steps[:, 1]
    xy = np.r_[np.zeros((1, 2)), np.cumsum(chord[:, None] * np.c_[np.cos(a), np.sin(a)], axis=0)]
    return np.c_[xy, wrap_angle(th)]


def simulate(c_true, seed=0, laps=2):
    """Truth and odometry: the odometry's steps are the true ones under the inverse of the calibration
    model (d_o = d / (1 + s), w_o = (w - b d_o) / (1 + e)), plus seeded random-walk noise of 2 mm and
    1 mrad per 5 cm of path."""
    rng = np.random.default_rng(seed)
    st = course_steps(laps)
    b, s, e = c_true
    d_o = st[:, 0] / (1.0 + s)
    w_o = (st[:, 1] - b * d_o) / (1.0 + e)
    k = np.sqrt(d_o / 0.05)
    d_o = d_o + rng.normal(0.0, 0.002, len(d_o)) * k
    w_o = w_o + rng.normal(0.0, 0.001, len(d_o)) * k
    return integrate(st), integrate(np.c_[d_o, w_o])


def anchor_indices(odom, max_d=2.5, max_r=1.6):
    """Sample indices of anchors: a new one after max_d of path or max_r of turning (as submaps)."""
    u = between(odom[:-1], odom[1:])
    idx, acc_d, acc_r = [0], 0.0, 0.0
    for i, (dd, rr) in enumerate(zip(np.hypot(u[:, 0], u[:, 1]), np.abs(u[:, 2]))):
        acc_d, acc_r = acc_d + dd, acc_r + rr
        if acc_d >= max_d or acc_r >= max_r:
            idx.append(i + 1)
            acc_d = acc_r = 0.0
    return np.array(idx)


LOOP_SIGMA = np.array([0.02, 0.02, 0.005])


def build(c_true, seed=0, calibrate=True, loops=True, kernel="cauchy", laps=2):
    """The graph of the simulated course: odometry factors (calibrated or plain) with OdometryNoise's
    default covariance, a prior on the first node, loop factors from the truth between anchors 8 or more
    apart within 3 m and 0.8 rad of each other (the offset along a corridor is what makes the distance
    scale observable: a closed loop closes whatever the scale)."""
    truth, odom = simulate(c_true, seed, laps)
    ai = anchor_indices(odom)
    ta, oa = truth[ai], odom[ai]
    segs = cal.segments_from_samples([odom[ai[k]:ai[k + 1] + 1] for k in range(len(ai) - 1)])
    noise = OdometryNoise()
    pg = PoseGraph(kernel)
    for p in oa:
        pg.add_node(p)
    pg.add("prior", 0, 0, ta[0], np.eye(3) * 1e-6)
    if calibrate:
        pg.enable_calibration()
    for k in range(len(segs)):
        cov = noise.covariance(segs.distance_m[k], segs.rotation_rad[k])
        if calibrate:
            pg.add_calibrated_odometry(k, k + 1, segs[k], cov)
        else:
            pg.add("odometry", k, k + 1, segs.z[k], cov)
    rng = np.random.default_rng(seed + 1000)
    if loops:
        for j in range(len(ta)):
            for i in range(j - 8):
                if (np.hypot(*(ta[j, :2] - ta[i, :2])) < 3.0
                        and abs(wrap_angle(ta[j, 2] - ta[i, 2])) < 0.8):
                    z = between(ta[i], ta[j]) + rng.normal(0.0, 1.0, 3) * LOOP_SIGMA
                    pg.add("loop", i, j, z, np.diag(LOOP_SIGMA ** 2))
    return pg, ta, oa, segs, odom, truth, ai


def ate(poses, truth):
    return float(np.sqrt(np.mean(np.sum((poses[:, :2] - truth[:, :2]) ** 2, axis=1))))


# --- the model -------------------------------------------------------------------------------------------
def wiggly_segment(seed=0, n=60, length=2.5):
    rng = np.random.default_rng(seed)
    st = np.c_[np.full(n, length / n), rng.normal(0.0, 0.05, n) + 0.02]
    return compose(np.array([1.0, -2.0, 0.7]), integrate(st))     # in some other frame


def test_series_matches_composing_every_step():
    smp = wiggly_segment()
    seg = cal.segments_from_samples([smp])
    for c, tol in (([3 * DEG, 0.02, -0.03], 1e-6), ([0.0, 0.0, 0.0], 1e-12), ([10 * DEG, -0.05, 0.1], 5e-4)):
        got = cal.calibrated_increments(seg, c)[0]
        ref = cal.integrate_increment(smp, c)
        assert np.abs(got - ref).max() < tol, (c, got - ref)
    # c = 0: the raw increment, and it is between(first, last)
    raw = between(smp[0], smp[-1])
    assert np.allclose(seg.z[0, :2], raw[:2], atol=1e-12) and np.isclose(wrap_angle(seg.z[0, 2]), raw[2])
    assert np.isclose(seg.distance_m[0], 2.5, atol=1e-3)      # the sum of the chords


def test_truncation_order():
    # 2.5 m arc of 1.6 rad at 10 deg/m with e = 0.1: the error falls by ~10x per order (module docstring).
    smp = integrate(np.c_[np.full(100, 0.025), np.full(100, 0.016)])
    c = [10 * DEG, 0.0, 0.1]
    ref = cal.integrate_increment(smp, c)
    err = [np.hypot(*(cal.calibrated_increments(cal.segments_from_samples([smp], order=o), c)[0] - ref)[:2])
           for o in (2, 3, 4, 5)]
    assert err[0] > 0.01 and 1e-3 < err[1] < 5e-3 and 1e-4 < err[2] < 5e-4 and err[3] < 5e-5


def test_increment_jacobian_matches_finite_differences():
    smp = wiggly_segment(1)
    seg = cal.segments_from_samples([smp])
    c = np.array([2 * DEG, 0.01, -0.02])
    _, J = cal.calibrated_increments(seg, c, jacobian=True)
    h = 1e-6
    Jn = np.stack([(cal.calibrated_increments(seg, c + h * np.eye(3)[a])[0]
                    - cal.calibrated_increments(seg, c - h * np.eye(3)[a])[0]) / (2 * h) for a in range(3)], axis=1)
    assert np.allclose(J[0], Jn, atol=1e-7)


def test_factor_jacobians_match_finite_differences_and_equal_between_at_zero():
    smp = wiggly_segment(2)
    seg = cal.segments_from_samples([smp])
    cov = np.diag([1e-3, 2e-3, 1e-4])
    kc = cal.calibration_key()
    f = cal.calibrated_odometry_factor(1, 2, kc, seg[0], cov)
    v = gtsam.Values()
    v.insert(1, gtsam.Pose2(0.3, -0.2, 0.5))
    v.insert(2, gtsam.Pose2(2.4, 1.0, 1.9))
    v.insert(kc, np.array([3 * DEG, 0.02, -0.03]))
    A, _ = f.linearize(v).jacobian()
    R = np.linalg.cholesky(np.linalg.inv(cov)).T          # whitening: A = R dErr/dx
    e0 = f.unwhitenedError(v)
    An = np.zeros((3, 9))
    h = 1e-7
    for col in range(9):
        key = (1, 2, kc)[col // 3]
        dl = np.zeros(3)
        dl[col % 3] = h
        vv = gtsam.Values(v)
        vv.update(key, v.atPose2(key).retract(dl) if col < 6 else v.atVector(key) + dl)
        An[:, col] = (f.unwhitenedError(vv) - e0) / h
    assert np.allclose(A, R @ An, atol=1e-4 * np.abs(A).max())
    # at c = 0 the factor is the plain BetweenFactorPose2 of the raw increment
    v.update(kc, np.zeros(3))
    bf = gtsam.BetweenFactorPose2(1, 2, gtsam.Pose2(*seg.z[0]), gtsam.noiseModel.Gaussian.Covariance(cov))
    assert np.isclose(f.error(v), bf.error(v), rtol=1e-12)


def test_closed_form_is_exact_on_arcs_and_its_error_elsewhere():
    """The numbers of the module docstring (2.5 m segments, b = 3 deg/m or e = 0.05)."""
    n = 100
    shapes = {
        "straight": [(0.025, 0.0)] * n,
        "arc": [(0.025, 0.016)] * n,
        "L": [(0.025, 0.0)] * 50 + [(0.0, np.pi / 20)] * 10 + [(0.025, 0.0)] * 50,
        "turn_then_straight": [(0.0, 0.16)] * 10 + [(0.025, 0.0)] * n,
    }
    expected_cm = {"straight": (0.0, 0.0), "arc": (0.0, 0.0), "L": (2.6, 5.1), "turn_then_straight": (4.5, 10.3)}
    for name, st in shapes.items():
        smp = integrate(np.array(st))
        exact = cal.segments_from_samples([smp])
        closed = cal.segments_from_increments(exact.z, exact.distance_m, exact.rotation_rad)
        assert not closed.exact[0] and exact.exact[0]
        for c, want in zip(([3 * DEG, 0.0, 0.0], [0.0, 0.0, 0.05]), expected_cm[name]):
            ref = cal.integrate_increment(smp, c)
            err_cm = 100 * np.hypot(*(cal.calibrated_increments(closed, c)[0] - ref)[:2])
            assert abs(err_cm - want) < 0.06, (name, c, err_cm)
            assert abs(cal.calibrated_increments(closed, c)[0, 2] - ref[2]) < 1e-12     # heading: exact
        # distance scale alone: exact for any shape
        ref = cal.integrate_increment(smp, [0.0, 0.03, 0.0])
        assert np.allclose(cal.calibrated_increments(closed, [0.0, 0.03, 0.0])[0], ref, atol=1e-9)


def test_correct_odometry():
    truth, odom = simulate([3 * DEG, 0.02, -0.03], seed=3, laps=1)
    # c = 0 is the identity
    assert np.allclose(cal.correct_odometry(odom, np.zeros(3)), odom, atol=1e-9)
    # the injected calibration restores the truth up to the injected noise (2 mm / 1 mrad per 5 cm:
    # after ~50 m the random walk is decimetres; the systematic part, metres, is gone)
    c_true = np.array([3 * DEG, 0.02, -0.03])
    fixed = cal.correct_odometry(odom, c_true)
    noiseless = cal.correct_odometry(simulate_noiseless(c_true), c_true)
    assert np.abs(noiseless[:, :2] - truth[:, :2]).max() < 2e-3
    assert np.abs(fixed[:, :2] - truth[:, :2]).max() < 0.5 < np.abs(odom[:, :2] - truth[:, :2]).max()
    # the calibrated odometry since any sample is the calibration of the steps since it
    a, t = 400, 450        # 2.5 m (the series is for anchor-length segments)
    sub = cal.correct_odometry(odom[a:t + 1], c_true)
    assert np.allclose(between(fixed[a], fixed[t]), between(sub[0], sub[-1]), atol=1e-9)
    # and its increment over a segment is the segment's prediction
    seg = cal.segments_from_samples([odom[a:t + 1]])
    z = cal.calibrated_increments(seg, c_true)[0]
    rel = between(fixed[a], fixed[t])
    assert np.allclose(z[:2], rel[:2], atol=1e-6) and np.isclose(wrap_angle(z[2]), rel[2], atol=1e-9)
    # drift only: the graph back-end's correct_yaw_bias (the left-point rule, copied here because the
    # back-end is being rewritten without it) up to b/2 * step per metre
    cy = left_point_yaw_bias(odom, 3 * DEG)
    co = cal.correct_odometry(odom, [3 * DEG, 0.0, 0.0])
    assert np.allclose(cy[:, 2], co[:, 2], atol=1e-9)
    assert 1e-4 < np.abs(cy[:, :2] - co[:, :2]).max() < 0.05
    with pytest.raises(cal.CalibrationError):
        cal.correct_odometry(odom[:, :2], c_true)


def left_point_yaw_bias(poses, bias_rad_per_m):
    """pipeline/backends/graph.py correct_yaw_bias as of 7be4e18: world step k rotated by bias * s_k."""
    out = poses.copy()
    d = np.diff(poses[:, :2], axis=0)
    s = np.r_[0.0, np.cumsum(np.hypot(d[:, 0], d[:, 1]))]
    a = bias_rad_per_m * s[:-1]
    rot = np.c_[np.cos(a) * d[:, 0] - np.sin(a) * d[:, 1], np.sin(a) * d[:, 0] + np.cos(a) * d[:, 1]]
    out[1:, :2] = poses[0, :2] + np.cumsum(rot, axis=0)
    out[:, 2] = wrap_angle(poses[:, 2] + bias_rad_per_m * s)
    return out


def correct_poses(t_query, odom_query, t_anchor, anchor_odom, anchor_opt):
    """The graph back-end's correct_poses as of 7be4e18 (copied: the back-end is being rewritten): each
    query pose from its two surrounding anchors composed with the odometry since them, blended in time."""
    k = np.clip(np.searchsorted(t_anchor, t_query, side="right") - 1, 0, len(t_anchor) - 1)
    k2 = np.minimum(k + 1, len(t_anchor) - 1)
    p1 = compose(anchor_opt[k], between(anchor_odom[k], odom_query))
    p2 = compose(anchor_opt[k2], between(anchor_odom[k2], odom_query))
    span = t_anchor[k2] - t_anchor[k]
    a = np.clip(np.where(span > 0, (t_query - t_anchor[k]) / np.where(span > 0, span, 1.0), 0.0), 0.0, 1.0)
    out = np.empty_like(p1)
    out[:, :2] = p1[:, :2] + a[:, None] * (p2[:, :2] - p1[:, :2])
    out[:, 2] = wrap_angle(p1[:, 2] + a * wrap_angle(p2[:, 2] - p1[:, 2]))
    return out


def simulate_noiseless(c_true, laps=1):
    st = course_steps(laps)
    b, s, e = c_true
    d_o = st[:, 0] / (1.0 + s)
    return integrate(np.c_[d_o, (st[:, 1] - b * d_o) / (1.0 + e)])


def test_segments_from_odometry_interpolates_the_anchors():
    t = np.arange(200) * 0.1
    odom = integrate(np.c_[np.full(199, 0.03), np.full(199, 0.01)])
    t_anchor = np.array([0.55, 5.05, 12.31, 19.0])
    segs = cal.segments_from_odometry(t, odom, t_anchor)
    assert len(segs) == 3 and segs.exact.all()
    # the increments compose to the odometry between the first and the last anchor
    x0 = np.array([np.interp(0.55, t, odom[:, i]) for i in range(2)] + [np.interp(0.55, t, np.unwrap(odom[:, 2]))])
    p = x0
    for k in range(3):
        p = compose(p, segs.z[k])
    assert np.allclose(p, odom[190], atol=1e-9)                  # t = 19.0 is sample 190
    assert np.isclose(segs.distance_m.sum(), 0.03 * (190 - 5.5), atol=1e-5)
    with pytest.raises(cal.CalibrationError):
        cal.segments_from_odometry(t, odom, t_anchor[::-1])
    with pytest.raises(cal.CalibrationError):
        cal.segments_from_samples([odom[:1]])


# --- in the graph ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("solver", ["joint", "reduced"])
def test_graph_recovers_injected_drift_and_scales(solver):
    """Odometry with a heading drift of -3 deg/m (so b = +3 deg/m corrects it), +2 % distance and -3 %
    rotation scale errors: the joint solve recovers c within 0.1 deg/m and 0.5 % and the trajectory
    error falls to the noise level (the same course's graph with error-free odometry), from 5-8 m
    (measured: c = 2.9988 deg/m, +1.99 %, -3.02 %; ATE 7.26 -> 0.0247 m, noise level 0.0287 m)."""
    c_true = np.array([3 * DEG, 0.02, -0.03])
    pg, ta, oa, *_ = build(c_true)
    r = pg.optimize(calibration_solver=solver)
    c = r.calibration
    assert abs(c[0] - c_true[0]) < 0.1 * DEG and abs(c[1] - c_true[1]) < 0.005 and abs(c[2] - c_true[2]) < 0.005, c
    ref, ta0, *_ = build(np.zeros(3), calibrate=False)
    noise_level = ate(ref.optimize().poses, ta0)
    assert ate(oa, ta) > 5.0
    assert ate(r.poses, ta) < 1.3 * noise_level + 0.005, (ate(r.poses, ta), noise_level)
    # without calibration the same graph cannot close its loops (Cauchy kernel switches them off)
    plain, *_ = build(c_true, calibrate=False)
    assert ate(plain.optimize().poses, ta) > 5.0
    # the calibrated measurement of each odometry factor, for exports
    rec = next(r_ for r_ in pg.records if r_.kind == "odometry")
    assert np.allclose(pg.measured_at(rec, c), wrap_pose(between(ta[0], ta[1])), atol=0.03)


def wrap_pose(p):
    return np.r_[p[:2], wrap_angle(p[2])]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_calibration_is_harmless_on_good_odometry(seed):
    """No systematic error: c stays within 0.1 deg/m and 0.6 %, and the trajectory error within 10 % + 2 mm
    of the plain graph's (measured: 0.0284/0.0287, 0.0268/0.0261, 0.0343/0.0349 m, seeds 0-2; c at most
    0.03 deg/m, 0.43 %, 0.07 %)."""
    pg, ta, *_ = build(np.zeros(3), seed=seed)
    r = pg.optimize()
    plain, *_ = build(np.zeros(3), seed=seed, calibrate=False)
    rp = plain.optimize()
    c = r.calibration
    assert abs(c[0]) < 0.1 * DEG and abs(c[1]) < 0.006 and abs(c[2]) < 0.006, c
    assert ate(r.poses, ta) <= 1.1 * ate(rp.poses, ta) + 0.002


def test_without_loops_the_calibration_stays_at_its_prior():
    # Nothing makes the drift observable: every c is explained by moving the poses, so the prior wins.
    pg, ta, oa, *_ = build(np.array([3 * DEG, 0.02, 0.0]), loops=False)
    r = pg.optimize()
    assert np.abs(r.calibration).max() < 1e-9
    assert np.allclose(r.poses[:, :2], oa[:, :2] - oa[0, :2] + ta[0, :2], atol=1e-6)


def test_isam2_and_gnc_with_calibration():
    c_true = np.array([3 * DEG, 0.02, -0.03])
    pg, ta, *_ = build(c_true)
    batch = pg.optimize(calibration_solver="joint")
    # ISAM2 in time order: nodes, then every factor whose later node is the new one
    pg2 = PoseGraph("cauchy")
    pg2.enable_calibration()
    s = Isam2Session(pg2)
    init = pg.values_to_array(pg.initial)
    for k in range(pg.n_nodes):
        pg2.add_node(init[k] if k == 0 else compose(est[-1], between(init[k - 1], init[k])))
        for rec in pg.records:
            if max(rec.i, rec.j) == k:
                if rec.segment is not None:
                    pg2.add_calibrated_odometry(rec.i, rec.j, rec.segment, rec.covariance)
                else:
                    pg2.add(rec.kind, rec.i, rec.j, rec.measured, rec.covariance)
        est = s.step(extra_updates=3 if k == pg.n_nodes - 1 else 0)
    assert np.abs(s.calibration - batch.calibration).max() < 0.2 * DEG
    assert ate(est, ta) < 0.05
    # GNC: the calibration prior and the odometry are known inliers
    pg3, ta3, *_ = build(c_true, kernel="gnc")
    r3 = pg3.optimize()
    assert np.abs(r3.calibration - c_true).max() < 0.005 and ate(r3.poses, ta3) < 0.05


def test_fixed_calibration_solve_under_gnc_rejects_a_false_loop():
    # The solve with the calibration held (too little support to estimate it) weighs the loops by GNC too:
    # a confident false loop 3 m off between two halves of the course is switched off, and the trajectory
    # is as good as without it; plain LM (no kernel on GNC's loops) lets it wreck the solution.
    c_true = np.array([3 * DEG, 0.02, -0.03])
    clean, ta, *_ = build(c_true, kernel="gnc")
    e_clean = ate(clean.optimize_calibration_fixed(c_true, clean.values_to_array(clean.initial))[0], ta)
    pg, ta, *_ = build(c_true, kernel="gnc")
    n = pg.n_nodes
    pg.add("loop", n // 4, 3 * n // 4, np.array([3.0, 0.0, 0.0]), np.diag(LOOP_SIGMA ** 2))
    poses, iterations, _ = pg.optimize_calibration_fixed(c_true, pg.values_to_array(pg.initial))
    assert iterations == -1 and ate(poses, ta) < 1.1 * e_clean + 0.005
    plain = PoseGraph("none")
    for p in pg.values_to_array(pg.initial):
        plain.add_node(p)
    plain.enable_calibration()
    for rec in pg.records:
        if rec.segment is not None:
            plain.add_calibrated_odometry(rec.i, rec.j, rec.segment, rec.covariance)
        else:
            plain.add(rec.kind, rec.i, rec.j, rec.measured, rec.covariance)
    assert ate(plain.optimize_calibration_fixed(c_true, plain.values_to_array(plain.initial))[0], ta) > 0.2


def test_graph_calibration_api_errors():
    pg = PoseGraph()
    pg.add_node(np.zeros(3))
    pg.add_node(np.array([1.0, 0.0, 0.0]))
    seg = cal.segments_from_increments(np.array([[1.0, 0.0, 0.0]]), np.array([1.0]), np.array([0.0]))
    with pytest.raises(ValueError, match="enable_calibration"):
        pg.add_calibrated_odometry(0, 1, seg, np.eye(3) * 1e-3)
    pg.enable_calibration()
    with pytest.raises(ValueError, match="already"):
        pg.enable_calibration()
    with pytest.raises(ValueError, match="node 5"):
        pg.add_calibrated_odometry(0, 5, seg, np.eye(3) * 1e-3)
    pg.add("prior", 0, 0, np.zeros(3), np.eye(3) * 1e-6)
    pg.add_calibrated_odometry(0, 1, seg, np.eye(3) * 1e-3)
    r = pg.optimize(initial_calibration=np.array([0.01, 0.0, 0.0]))
    assert np.abs(r.calibration).max() < 1e-9 and pg.counts()["odometry"] == 1 and pg.counts()["prior"] == 1
    with pytest.raises(cal.CalibrationError):
        cal.CalibrationPrior(drift_sigma_rad_per_m=0.0)
    plain = PoseGraph()
    plain.add_node(np.zeros(3))
    assert plain.optimize().calibration is None


def test_fit_calibration_from_solved_anchors():
    # The alternating scheme's second half: c from anchors held fixed. From the true anchors it is the
    # injected calibration up to the odometry noise.
    c_true = np.array([3 * DEG, 0.02, -0.03])
    pg, ta, oa, segs, *_ = build(c_true)
    noise = OdometryNoise()
    covs = np.array([noise.covariance(d, r) for d, r in zip(segs.distance_m, segs.rotation_rad)])
    c, cov_c = cal.fit_calibration(ta, segs, covs)
    assert np.abs(c - c_true).max() < 0.01 and np.all(np.linalg.eigvalsh(cov_c) > 0)
    # from the odometry's own anchors: the prior (nothing to explain)
    c0, _ = cal.fit_calibration(oa, segs, covs)
    assert np.abs(c0).max() < 1e-9


@pytest.mark.parametrize("solver", ["reduced", "alternating"])
def test_cheaper_solvers_reach_the_joint_optimum(solver):
    # From a warm start (c 20 % short of the joint solution, poses chained from the odometry calibrated
    # with it: what a back-end re-optimising after new loops has), both reach the joint optimum.
    c_true = np.array([3 * DEG, 0.02, -0.03])
    pg, ta, oa, segs, odom, truth, ai = build(c_true)
    joint = pg.optimize(calibration_solver="joint")
    c0 = 0.8 * joint.calibration
    init = cal.correct_odometry(odom, c0)[ai]
    init = compose(ta[0], between(init[0], init))
    r = pg.optimize(initial=init, initial_calibration=c0, calibration_solver=solver, max_calibration_rounds=40,
                    calibration_tol=1e-4)
    sig = cal.CalibrationPrior().sigmas()
    assert np.max(np.abs(r.calibration - joint.calibration) / sig) < 2e-3, (r.calibration, joint.calibration)
    assert abs(ate(r.poses, ta) - ate(joint.poses, ta)) < 1e-3
    assert 1 <= r.info["calibration_rounds"] <= 40
    with pytest.raises(ValueError, match="calibration_solver"):
        pg.optimize(calibration_solver="magic")


def test_chain_increments_is_the_calibrated_odometry_at_the_anchors():
    c = np.array([3 * DEG, 0.02, -0.03])
    truth, odom = simulate(c, seed=4, laps=1)
    ai = anchor_indices(odom)
    segs = cal.segments_from_samples([odom[ai[k]:ai[k + 1] + 1] for k in range(len(ai) - 1)])
    start = np.array([1.0, 2.0, 0.5])
    chain = cal.chain_increments(start, segs, c)
    cor = cal.correct_odometry(odom, c)[ai]
    ref = compose(start, between(cor[0], cor))
    assert np.allclose(chain[:, :2], ref[:, :2], atol=1e-5)
    assert np.allclose(wrap_angle(chain[:, 2] - ref[:, 2]), 0, atol=1e-9)


@pytest.mark.parametrize("solver", ["reduced", "alternating"])
def test_cheaper_solvers_without_loops_stay_at_the_prior(solver):
    pg, ta, oa, *_ = build(np.array([3 * DEG, 0.02, 0.0]), loops=False)
    r = pg.optimize(calibration_solver=solver)
    assert np.abs(r.calibration).max() < 1e-9 and r.info["calibration_rounds"] == 1


def test_correct_poses_with_the_calibrated_odometry():
    # The back-end's correct_poses composes each anchor with "the odometry since the anchor": with a
    # calibration that odometry must be the calibrated one (correct_odometry), the anchors' odometry poses
    # taken from it too. Every sample's pose is then within the anchors' error of the truth; composing the
    # raw odometry instead adds the drift within a segment (3 deg/m over up to 2.5 m). Measured: anchors
    # 0.0247 m, every sample 0.0252 m calibrated, 0.0420 m raw.
    c_true = np.array([3 * DEG, 0.02, -0.03])
    pg, ta, oa, segs, odom, truth, ai = build(c_true)
    r = pg.optimize()
    t = np.arange(len(odom)) * 0.1
    odom_cal = cal.correct_odometry(odom, r.calibration)
    fixed = correct_poses(t, odom_cal, t[ai], odom_cal[ai], r.poses)
    raw = correct_poses(t, odom, t[ai], odom[ai], r.poses)
    assert np.allclose(fixed[ai], r.poses, atol=1e-9)
    err_anchor, err_fixed, err_raw = ate(r.poses, ta), ate(fixed, truth), ate(raw, truth)
    assert err_fixed < 1.3 * err_anchor and err_raw > err_fixed + 0.005, (err_anchor, err_fixed, err_raw)


def test_vectorised_logmap_is_gtsams():
    rng = np.random.default_rng(5)
    p = np.c_[rng.normal(0, 2, (50, 2)), rng.uniform(-3, 3, 50)]
    p[0, 2] = 0.0
    ref = np.array([gtsam.Pose2.Logmap(gtsam.Pose2(*q)) for q in p])
    assert np.allclose(cal._se2_log(p), ref, atol=1e-12)


def test_growing_solve_escapes_the_local_minimum_of_a_cold_start():
    # Three laps: 61 nodes, 3 deg/m. Cold from the raw odometry the solve falls into a local minimum
    # (measured ATE 5.15 m); growing (20, 40, 61 nodes) fixes c on the first lap and recovers it
    # (measured 2.970 deg/m, +1.98 %, -3.01 %, ATE 0.026 m).
    c_true = np.array([3 * DEG, 0.02, -0.03])
    pg, ta, *_ = build(c_true, laps=3)
    assert ate(pg.optimize().poses, ta) > 1.0
    g = pg.optimize_growing()
    assert g.info["growing_stages"] == [20, 40, 61]
    assert ate(g.poses, ta) < 0.05
    assert abs(g.calibration[0] - c_true[0]) < 0.1 * DEG and np.abs(g.calibration[1:] - c_true[1:]).max() < 0.005
    # without calibration it grows too (and cannot close the loops: the drift stays in the odometry)
    plain, *_ = build(c_true, laps=3, calibrate=False)
    assert plain.optimize_growing().calibration is None
    with pytest.raises(ValueError, match="sets initial"):
        pg.optimize_growing(initial=np.zeros((pg.n_nodes, 3)))


def test_fixed_calibration_graph_measures_what_measured_at_does_bit_for_bit():
    """``_fixed_calibration_graph`` takes the calibrated measurements of all records from one batched
    ``calibrated_increments`` call: each must be ``measured_at`` of its record to the last bit (the graph
    back-end's results are compared byte for byte), over calibrations of every sign and a zero one, with
    the segments given or concatenated by the graph itself."""
    pg, *_ = build(np.array([3 * DEG, 0.02, -0.03]), laps=1)
    cal_recs = [r for r in pg.records if r.segment is not None]
    segs = cal.concatenate_segments([r.segment for r in cal_recs])
    rng = np.random.default_rng(5)
    for c in [np.zeros(3), np.array([3 * DEG, 0.02, -0.03])] + [rng.normal(0.0, [0.1, 0.05, 0.05]) for _ in range(5)]:
        for given in (segs, None):
            fixed = pg._fixed_calibration_graph(c, given)
            assert fixed.size() == len(pg.records)
            for rec in cal_recs:
                got = fixed.at(rec.index - 1)     # the fixed graph has no calibration prior in front
                want = gtsam.Pose2(*(float(v) for v in pg.measured_at(rec, c)))   # as the graph held it
                m = got.measured()
                assert (m.x(), m.y(), m.theta()) == (want.x(), want.y(), want.theta()), (c, rec.i)


def test_calibrated_factor_reuses_its_last_calibration_bit_for_bit():
    """The factor keeps what depends on c alone for the last c it saw: in any order of evaluations (cost,
    linearisation, other poses, another c, back again) it gives what a factor built afresh gives, to the
    last bit, for calibrations that differ in one bit and in the sign of a zero."""
    segs = cal.segments_from_samples([wiggly_segment(0)])
    cov = OdometryNoise().covariance(segs.distance_m[0], segs.rotation_rad[0])
    ki, kj, kc = gtsam.symbol("x", 0), gtsam.symbol("x", 1), cal.calibration_key()
    kept = cal.calibrated_odometry_factor(ki, kj, kc, segs[0], cov)
    c1 = np.array([0.05, 0.02, -0.03])
    cs = [c1, np.array([0.0, 0.0, 0.0]), np.array([-0.0, 0.0, -0.0]), np.nextafter(c1, 1.0), c1]
    rng = np.random.default_rng(9)
    for c in cs + cs[::-1]:
        for _ in range(2):
            v = gtsam.Values()
            v.insert(ki, gtsam.Pose2(*rng.normal(0.0, 1.0, 3)))
            v.insert(kj, gtsam.Pose2(*rng.normal(0.0, 1.0, 3)))
            v.insert(kc, c)
            fresh = cal.calibrated_odometry_factor(ki, kj, kc, segs[0], cov)
            for first in ("error", "linearize"):
                for f in ((kept,) if first == "error" else (kept, kept)):
                    if first == "error":
                        assert f.error(v) == fresh.error(v)
                    a, b = f.linearize(v).jacobian()
                    ra, rb = cal.calibrated_odometry_factor(ki, kj, kc, segs[0], cov).linearize(v).jacobian()
                    assert np.array_equal(a, ra) and np.array_equal(b, rb)
                    assert np.array_equal(np.signbit(a), np.signbit(ra))


@pytest.mark.parametrize("calibrate", [True, False])
def test_optimize_result_costs_read_later_are_those_of_the_graph_it_solved(calibrate):
    """``optimize`` leaves the initial and final cost and the loop weights to be evaluated when read: read
    after nodes and factors were added to the graph, they are those read at once, to the last bit."""
    c_true = np.array([2 * DEG, 0.01, -0.02])
    now, *_ = build(c_true, calibrate=calibrate, laps=1)
    later, ta, *_ = build(c_true, calibrate=calibrate, laps=1)
    r_now = now.optimize()
    ref = (r_now.initial_error, r_now.final_error, r_now.loop_weights.copy())
    r_later = later.optimize()
    k = later.add_node(ta[-1] + 1.0)
    later.add("loop", 0, k, np.array([5.0, 0.0, 0.0]), np.eye(3) * 1e-4)
    later.add("odometry", k - 1, k, np.array([1.0, 0.0, 0.0]), np.eye(3) * 1e-2)
    assert (r_later.initial_error, r_later.final_error) == ref[:2]
    assert np.array_equal(r_later.loop_weights, ref[2]) and len(ref[2]) > 0
    assert np.array_equal(r_later.poses, r_now.poses)
    # the graph with the new factors has another cost
    assert float(later.graph.error(later.initial)) != pytest.approx(ref[0])


def test_poses_only_is_the_nodes_copied_one_by_one():
    for calibrate in (True, False):
        pg, *_ = build(np.array([1 * DEG, 0.0, 0.0]), calibrate=calibrate, laps=1)
        extra = gtsam.Values(pg.initial)
        extra.insert(gtsam.symbol("l", 0), gtsam.Pose2(1.0, 2.0, 3.0))     # a key that is not a node
        for values in (pg.initial, extra):
            got = pg._poses_only(values)
            assert sorted(got.keys()) == [pg.key(k) for k in range(pg.n_nodes)]
            for k in range(pg.n_nodes):
                a, b = got.atPose2(pg.key(k)), values.atPose2(pg.key(k))
                assert (a.x(), a.y(), a.theta()) == (b.x(), b.y(), b.theta())


def test_values_to_array_is_the_nodes_read_one_by_one():
    rng = np.random.default_rng(12)
    for calibrate in (True, False):
        pg, *_ = build(np.array([1 * DEG, 0.0, 0.0]), calibrate=calibrate, laps=1)
        moved = gtsam.Values()
        for k in range(pg.n_nodes):
            moved.insert(pg.key(k), gtsam.Pose2(*rng.normal(0.0, 10.0, 3)))
        extra = gtsam.Values(moved)
        extra.insert(gtsam.symbol("l", 0), gtsam.Pose2(1.0, 2.0, 3.0))     # a Pose2 that is not a node
        for values in (pg.initial, moved, extra):
            ref = np.array([[p.x(), p.y(), p.theta()] for p in (values.atPose2(pg.key(k)) for k in range(pg.n_nodes))])
            got = pg.values_to_array(values)
            assert np.array_equal(got, ref) and np.array_equal(np.signbit(got), np.signbit(ref))
