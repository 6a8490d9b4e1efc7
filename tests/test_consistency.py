"""Pairwise consistency maximisation of loop candidates (factors/consistency.py)."""
import itertools

import numpy as np
import pytest

from sonarslam.factors.consistency import (CHI2_3DOF_99, ConsistencyError, OdometryChain, adjoint, logmap,
                                           max_clique, odometry_consistency, pairwise_consistency,
                                           select_consistent)
from sonarslam.factors.odometry import OdometryNoise
from sonarslam.factors.se2 import between, compose, inverse


def test_chi2_constant():
    from scipy.stats import chi2
    assert CHI2_3DOF_99 == pytest.approx(chi2.ppf(0.99, 3), rel=1e-12)


def test_adjoint_and_logmap():
    rng = np.random.default_rng(0)
    for _ in range(20):
        t = rng.normal(0, 1, 3)
        xi = rng.normal(0, 0.01, 3)
        # T Exp(xi) T^-1 = Exp(Ad(T) xi); for small xi, Exp(xi) ~ (xi_x, xi_y, xi_yaw) to first order
        lhs = logmap(compose(compose(t, xi), inverse(t)))
        assert np.allclose(lhs, adjoint(t) @ xi, atol=2e-4)
    # Logmap of a pure rotation and of a quarter-circle arc: yaw pi/2 after the arc of radius 1 ends at
    # (1, 1), whose tangent vector is (pi/2, 0, pi/2) (unit speed along x for pi/2, turning)
    assert np.allclose(logmap(np.array([0.0, 0.0, 0.3])), [0, 0, 0.3])
    assert np.allclose(logmap(np.array([1.0, 1.0, np.pi / 2])), [np.pi / 2, 0.0, np.pi / 2])


# --- the odometry chain -------------------------------------------------------------------------------
def curvy_path(n=30, seed=0):
    rng = np.random.default_rng(seed)
    steps = np.c_[np.full(n, 0.5), rng.normal(0, 0.05, n), rng.normal(0.05, 0.2, n)]
    x = np.zeros((n, 3))
    for k in range(1, n):
        x[k] = compose(x[k - 1], steps[k])
    return x, steps


NOISE = OdometryNoise(floor_xy_m=0.02, xy_var_m2_per_m=4e-3, floor_yaw_rad=0.01, yaw_var_rad2_per_m=1e-3)


def sample_paths(x, steps, chain, m, rng):
    """m odometry paths: every step perturbed on the right by its own noise."""
    out = np.zeros((m,) + x.shape)
    for k in range(1, len(x)):
        xi = rng.standard_normal((m, 3)) @ np.linalg.cholesky(chain.step_covariances[k]).T
        out[:, k] = compose(compose(out[:, k - 1], np.broadcast_to(steps[k], (m, 3))), xi)
    return out


def test_chain_covariance_matches_monte_carlo():
    # heading noise early in the chain turns into lateral error later (lever arm): the propagated
    # covariance must match sampled paths in both directions, not only the summed step variances
    rng = np.random.default_rng(1)
    x, steps = curvy_path()
    chain = OdometryChain.from_noise(x, NOISE)
    paths = sample_paths(x, steps, chain, 6000, rng)
    for a, b in [(3, 25), (25, 3), (10, 11), (0, 29)]:
        pose, cov = chain.relative(a, b)
        assert np.allclose(pose, between(x[a], x[b]))
        err = logmap(compose(inverse(pose), compose(inverse(paths[:, a]), paths[:, b])))
        emp = np.cov(err.T)
        assert np.allclose(np.sqrt(np.diag(emp)), np.sqrt(np.diag(cov)), rtol=0.06), (a, b)
        corr = cov[0, 2] / np.sqrt(cov[0, 0] * cov[2, 2])
        assert abs(emp[0, 2] / np.sqrt(emp[0, 0] * emp[2, 2]) - corr) < 0.05
    # the summed-variance shortcut would be far off: lateral sigma over 25 steps from heading alone
    _, cov = chain.relative(0, 29)
    assert np.sqrt(cov[1, 1]) > 2 * np.sqrt(NOISE.covariance(14.5, 0.0)[1, 1])
    # vectorised: arrays of node pairs
    poses, covs = chain.relative(np.array([3, 25]), np.array([25, 3]))
    assert poses.shape == (2, 3) and covs.shape == (2, 3, 3)


def test_pair_distance_is_chi2_3_for_consistent_pairs_including_overlaps():
    # candidates drawn from the truth with their own noise, estimate = a sampled odometry path: the
    # cycle d^2 must be chi-square with 3 dof (mean 3, 1 % above 11.34), also when the two odometry
    # stretches overlap (pair 0-1: i 2 -> 15 and j 10 -> 20 share steps 11..15)
    rng = np.random.default_rng(2)
    x, steps = curvy_path()
    chain0 = OdometryChain.from_noise(x, NOISE)
    i = np.array([2, 15, 5])
    j = np.array([20, 10, 27])
    c = np.diag([0.05, 0.08, 0.02]) ** 2
    covs = np.repeat(c[None], 3, axis=0)
    z = between(x[i], x[j])
    m = 1500
    paths = sample_paths(x, steps, chain0, m, rng)
    d2 = np.empty((m, 3))
    for s in range(m):
        zs = compose(z, rng.standard_normal((3, 3)) @ np.linalg.cholesky(c).T)
        d = pairwise_consistency(i, j, zs, covs, OdometryChain(paths[s], chain0.step_covariances))
        d2[s] = d[0, 1], d[0, 2], d[1, 2]
    # mean of chi2(3) over 1500 samples: 3 +- 0.063 (one sigma)
    assert np.all(np.abs(d2.mean(axis=0) - 3.0) < 0.3), d2.mean(axis=0)
    assert np.all(np.mean(d2 > CHI2_3DOF_99, axis=0) < 0.025)
    # ignoring the overlap (treating the shared steps as independent) would not be chi2(3): check the
    # pair really overlaps
    assert max(2, 10) < min(15, 20)


# --- the aliasing corridor ----------------------------------------------------------------------------
DOOR_PERIOD_M = 5.0


def corridor(seed=0):
    """Out along a 40 m corridor (y = 0), turn, back along y = 0.3 m; nodes every 0.5 m. Odometry: 1 %
    scale error, 0.5 mrad heading drift per step, small noise."""
    rng = np.random.default_rng(seed)
    out = np.c_[np.arange(0, 40.01, 0.5), np.zeros(81), np.zeros(81)]
    back = np.c_[np.arange(40, -0.01, -0.5), np.full(81, 0.3), np.full(81, np.pi)]
    truth = np.vstack([out, [[40.3, 0.15, np.pi / 2]], back])
    odo = np.zeros_like(truth)
    for k in range(1, len(truth)):
        st = between(truth[k - 1], truth[k]) * np.array([1.01, 1.0, 1.0])
        odo[k] = compose(odo[k - 1], st + np.array([0.0, 0.0, 0.0005]) + rng.normal(0, [0.005, 0.005, 0.002]))
    return truth, odo


def out_node(x):
    return int(round(x / 0.5))


def back_node(x):
    return 82 + int(round((40 - x) / 0.5))


def corridor_candidates(truth, true_at=(8, 14, 20, 26, 32), false_at=((20, 25),), seed=1):
    """True loops between the out and back nodes at the same x; false loops (door aliasing): the out node
    at x1 and the back node at x2 = x1 + 5 m, measured as if they were at the same place."""
    rng = np.random.default_rng(seed)
    sig = np.array([0.05, 0.03, 0.01])      # along / across the corridor, yaw (doors fix the along part)
    i, j, z = [], [], []
    for x in true_at:
        i.append(out_node(x))
        j.append(back_node(x))
        z.append(between(truth[i[-1]], truth[j[-1]]) + rng.normal(0, sig))
    for x1, x2 in false_at:
        i.append(out_node(x1))
        j.append(back_node(x2))
        z.append(between(truth[i[-1]], truth[j[-1]]) - np.array([x2 - x1, 0.0, 0.0]) + rng.normal(0, sig))
    cov = np.repeat(np.diag(sig ** 2)[None], len(i), axis=0)
    return np.array(i), np.array(j), np.array(z), cov


def test_aliasing_corridor_refuses_the_false_loop():
    truth, odo = corridor()
    chain = OdometryChain.from_noise(odo, OdometryNoise())
    i, j, z, cov = corridor_candidates(truth)
    r = select_consistent(i, j, z, cov, chain)
    assert r.indices.tolist() == [0, 1, 2, 3, 4]        # the five true loops, not the aliased one (5)
    assert r.exact and r.upper_bound == 5
    assert np.all(r.distances[:5, :5] < CHI2_3DOF_99)
    assert np.all(r.distances[5, :5] > 10 * CHI2_3DOF_99)
    assert not r.adjacency[5].any()


def test_aliasing_corridor_with_a_poor_odometry_model():
    # a slippery-floor odometry model (200x the default translation variance, 0.08 m^2 per m): over the
    # 45 m between the aliased nodes the chain's along-track sigma is 1.9 m, so the lone check cannot
    # tell a 5 m alias from a true loop; over the 6 m stretches between neighbouring loops it is
    # 1.0 m, and the pairwise cycles still refuse it
    truth, odo = corridor()
    noise = OdometryNoise(xy_var_m2_per_m=0.08, yaw_var_rad2_per_m=1e-3)
    chain = OdometryChain.from_noise(odo, noise)
    i, j, z, cov = corridor_candidates(truth)
    lone = odometry_consistency(i, j, z, cov, chain)
    assert lone[5] < CHI2_3DOF_99                      # the lone check would keep the false loop
    r = select_consistent(i, j, z, cov, chain)
    assert r.indices.tolist() == [0, 1, 2, 3, 4]
    # with the lone check as a pre-filter, nothing changes
    r2 = select_consistent(i, j, z, cov, chain, odometry_threshold=CHI2_3DOF_99)
    assert r2.indices.tolist() == [0, 1, 2, 3, 4]


def test_two_false_loops_agreeing_with_each_other_are_outvoted():
    # two aliased loops shifted by the same door period are consistent with each other, but three true
    # loops outnumber them
    truth, odo = corridor()
    chain = OdometryChain.from_noise(odo, OdometryNoise())
    i, j, z, cov = corridor_candidates(truth, true_at=(10, 20, 30), false_at=((12, 17), (22, 27)))
    r = select_consistent(i, j, z, cov, chain)
    assert r.adjacency[3, 4]                            # the two false loops agree
    assert r.indices.tolist() == [0, 1, 2]


def test_lone_candidate_check_against_odometry():
    truth, odo = corridor()
    chain = OdometryChain.from_noise(odo, OdometryNoise())
    i, j, z, cov = corridor_candidates(truth)
    lone = odometry_consistency(i, j, z, cov, chain)
    assert np.all(lone[:5] < CHI2_3DOF_99) and lone[5] > 10 * CHI2_3DOF_99
    r = select_consistent(i[5:], j[5:], z[5:], cov[5:], chain, odometry_threshold=CHI2_3DOF_99)
    assert r.indices.tolist() == []                     # judged alone against odometry: refused
    r = select_consistent(i[5:], j[5:], z[5:], cov[5:], chain)
    assert r.indices.tolist() == [0]                    # PCM as published keeps a lone candidate


def test_all_consistent_set_is_kept_whole():
    truth, odo = corridor()
    chain = OdometryChain.from_noise(odo, OdometryNoise())
    xs = tuple(np.arange(2.0, 39.0, 1.5))
    i, j, z, cov = corridor_candidates(truth, true_at=xs, false_at=())
    r = select_consistent(i, j, z, cov, chain)
    assert r.indices.tolist() == list(range(len(xs))) and r.exact


def test_equal_groups_resolved_by_summed_distance_then_indices():
    # two cliques of three with no edge between them: the group with the smaller summed d^2 wins, in
    # whatever order the candidates come; with equal weights, the lexicographically smaller indices
    adj = np.zeros((6, 6), bool)
    for g in ((0, 1, 2), (3, 4, 5)):
        for a, b in itertools.combinations(g, 2):
            adj[a, b] = adj[b, a] = True
    w = np.zeros((6, 6))
    w[np.ix_([3, 4, 5], [3, 4, 5])] = 1.0
    w[np.ix_([0, 1, 2], [0, 1, 2])] = 2.0
    idx, exact, bound = max_clique(adj, w)
    assert idx.tolist() == [3, 4, 5] and exact and bound == 3
    perm = np.array([4, 0, 5, 2, 1, 3])                  # candidate perm[n] is old candidate n
    idx, _, _ = max_clique(adj[np.ix_(perm, perm)], w[np.ix_(perm, perm)])
    assert sorted(perm[idx].tolist()) == [3, 4, 5]
    assert max_clique(adj)[0].tolist() == [0, 1, 2]
    assert max_clique(adj[np.ix_(perm, perm)])[0].tolist() == [0, 2, 5]   # old {4, 5, 3}


def brute_force(adj, w):
    k = len(adj)
    best = None
    for size in range(k, 0, -1):
        for c in itertools.combinations(range(k), size):
            if all(adj[a, b] for a, b in itertools.combinations(c, 2)):
                key = (-size, sum(w[a, b] for a, b in itertools.combinations(c, 2)), c)
                best = key if best is None or key < best else best
        if best is not None:
            return list(best[2])
    return []


@pytest.mark.parametrize("seed", range(60))
def test_max_clique_equals_brute_force(seed):
    rng = np.random.default_rng(seed)
    k = int(rng.integers(1, 13))
    p = rng.uniform(0.2, 0.9)
    upper = np.triu(rng.random((k, k)) < p, 1)
    adj = upper | upper.T
    # integer weights (ties common) on every other seed
    w = rng.integers(0, 3, (k, k)).astype(float) if seed % 2 else rng.random((k, k))
    w = np.triu(w, 1) + np.triu(w, 1).T
    idx, exact, bound = max_clique(adj, w)
    assert exact and bound == len(idx)
    assert idx.tolist() == brute_force(adj, w)


def test_max_clique_budget_gives_a_bounded_answer():
    rng = np.random.default_rng(7)
    k = 120
    upper = np.triu(rng.random((k, k)) < 0.5, 1)
    adj = upper | upper.T
    idx, exact, bound = max_clique(adj, max_calls=50)
    assert not exact and len(idx) >= 2 and bound >= len(idx)
    assert all(adj[a, b] for a, b in itertools.combinations(idx.tolist(), 2))
    full, exact_full, _ = max_clique(adj)
    assert exact_full and len(full) <= bound


def test_empty_and_single():
    x, _ = curvy_path(5)
    chain = OdometryChain.from_noise(x, NOISE)
    r = select_consistent(np.zeros(0, int), np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 3, 3)), chain)
    assert r.indices.tolist() == [] and r.distances.shape == (0, 0)
    r = select_consistent([0], [4], between(x[0], x[4])[None], np.eye(3)[None] * 0.01, chain)
    assert r.indices.tolist() == [0]


@pytest.mark.parametrize("case", ["node_out_of_range", "float_nodes", "nan_z", "bad_cov_shape", "bad_chain",
                                  "bad_threshold"])
def test_bad_input_raises(case):
    x, _ = curvy_path(5)
    chain = OdometryChain.from_noise(x, NOISE)
    args = dict(i=np.array([0, 1]), j=np.array([3, 4]), z=np.zeros((2, 3)), cov=np.repeat(np.eye(3)[None], 2, 0),
                chain=chain)
    if case == "node_out_of_range":
        args["j"] = np.array([3, 5])
    elif case == "float_nodes":
        args["i"] = np.array([0.0, 1.0])
    elif case == "nan_z":
        args["z"] = np.array([[0.0, np.nan, 0.0], [0.0, 0.0, 0.0]])
    elif case == "bad_cov_shape":
        args["cov"] = np.eye(3)
    elif case == "bad_chain":
        args["chain"] = x
    elif case == "bad_threshold":
        args["chi2_threshold"] = -1.0
    with pytest.raises(ConsistencyError):
        select_consistent(**args)


def test_bad_chain_raises():
    with pytest.raises(ConsistencyError):
        OdometryChain(np.zeros((3, 2)), np.zeros((3, 3, 3)))
    with pytest.raises(ConsistencyError):
        OdometryChain(np.zeros((3, 3)), np.zeros((2, 3, 3)))
    with pytest.raises(ConsistencyError):
        OdometryChain.from_noise(np.zeros((3, 3)), NOISE, step_distance_m=np.zeros(2))
    with pytest.raises(ConsistencyError):
        max_clique(np.array([[False, True], [False, False]]))


def test_distances_do_not_depend_on_candidate_order_or_direction():
    # the same loops listed in reverse order, or each stated the other way round (j -> i, z^-1, its
    # covariance moved to the other end: Ad(z) C Ad(z)^T), give the same d^2 to first order
    truth, odo = corridor()
    chain = OdometryChain.from_noise(odo, OdometryNoise())
    i, j, z, cov = corridor_candidates(truth, true_at=(8, 14, 20, 26, 32), false_at=((20, 25), (10, 15)))
    d = pairwise_consistency(i, j, z, cov, chain)
    r = np.arange(len(i))[::-1]
    back = np.argsort(r)
    d_rev = pairwise_consistency(i[r], j[r], z[r], cov[r], chain)[np.ix_(back, back)]
    assert np.allclose(d_rev, d, rtol=0.01, atol=1e-3)
    zi = inverse(z)
    ci = adjoint(z) @ cov @ np.swapaxes(adjoint(z), -1, -2)
    assert np.allclose(pairwise_consistency(j, i, zi, ci, chain), d, rtol=0.01, atol=1e-3)
    assert np.allclose(odometry_consistency(j, i, zi, ci, chain), odometry_consistency(i, j, z, cov, chain),
                       rtol=0.01, atol=1e-3)


def test_known_distances_are_reused_when_candidates_are_appended():
    # the selection re-run after new candidates arrive (and the chain grew by appending nodes) computes
    # only the new pairs and gives the same distances and set as from scratch
    truth, odo = corridor()
    i, j, z, cov = corridor_candidates(truth)
    short = OdometryChain.from_noise(odo[:135], OdometryNoise())
    first = np.flatnonzero(j < 135)
    assert 0 < len(first) < len(i)
    r0 = select_consistent(i[first], j[first], z[first], cov[first], short)
    order = np.r_[first, np.setdiff1d(np.arange(len(i)), first)]
    chain = OdometryChain.from_noise(odo, OdometryNoise())
    full = select_consistent(i[order], j[order], z[order], cov[order], chain)
    inc = select_consistent(i[order], j[order], z[order], cov[order], chain, known_distances=r0.distances)
    assert np.allclose(inc.distances, full.distances, rtol=1e-9, atol=1e-9)
    assert inc.indices.tolist() == full.indices.tolist()
    # the reused block is taken as given, not recomputed
    fake = r0.distances.copy()
    fake[0, 1] = fake[1, 0] = 1e6
    assert select_consistent(i[order], j[order], z[order], cov[order], chain,
                             known_distances=fake).distances[0, 1] == 1e6
    with pytest.raises(ConsistencyError):
        pairwise_consistency(i, j, z, cov, chain, known=np.zeros((len(i) + 1, len(i) + 1)))
