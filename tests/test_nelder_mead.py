"""The loop matcher's own Nelder-Mead (factors/registration_correlative._nelder_mead) against scipy's, bit for bit."""
import numpy as np
from scipy import optimize

from sonarslam.factors import covariance as C
from sonarslam.factors import registration_correlative as RC
from sonarslam.factors.registration import MatchParams

SIMPLEX = np.array(RC._REFINE_SIMPLEX)


def scipy_x(fun, simplex=SIMPLEX, xatol=0.02, fatol=1e-6, maxiter=200) -> np.ndarray:
    return optimize.minimize(fun, np.zeros(simplex.shape[1]), method="Nelder-Mead",
                             options={"xatol": xatol, "fatol": fatol, "maxiter": maxiter,
                                      "initial_simplex": simplex}).x


def test_nelder_mead_is_scipys_on_smooth_plateaued_and_quantised_functions():
    rng = np.random.default_rng(20)
    n_ties = 0
    for trial in range(300):
        a = rng.normal(0.0, 1.0, (3, 3))
        hess = a @ a.T + 0.05 * np.eye(3)
        centre = rng.normal(0.0, 0.7, 3)
        kind = trial % 4
        q = float(rng.uniform(1e-4, 1e-2))

        def fun(z, hess=hess, centre=centre, kind=kind, q=q):
            d = z - centre
            v = float(d @ hess @ d) + 0.1 * float(np.sin(7.0 * z[0]))
            if kind == 1 and np.abs(z).max() > 0.8:
                return 1e6                                  # the refinement's "no support" plateau
            if kind == 2:
                return float(np.round(v / q) * q)            # ties between vertices
            if kind == 3:
                return float(np.abs(z[0] - centre[0]))       # flat in two directions
            return v

        got = RC._nelder_mead(fun, RC._REFINE_SIMPLEX, 0.02, 1e-6, 200)
        ref = scipy_x(fun)
        assert np.array_equal(got, ref) and np.array_equal(np.signbit(got), np.signbit(ref)), trial
        if kind in (1, 2):
            n_ties += 1
    # other tolerances, iteration caps and simplices
    for trial in range(60):
        centre = rng.normal(0.0, 1.0, 3)
        simplex = np.r_[np.zeros((1, 3)), np.diag(rng.uniform(0.1, 1.0, 3))]
        maxiter = int(rng.integers(1, 60))

        def fun(z, centre=centre):
            return float(np.sum(np.abs(z - centre) ** 1.5))
        got = RC._nelder_mead(fun, simplex, 1e-4, 1e-9, maxiter)
        assert np.array_equal(got, scipy_x(fun, simplex, 1e-4, 1e-9, maxiter))
    assert n_ties


def test_refinement_is_scipys_on_likelihood_fields(monkeypatch):
    """``_refine`` (the matcher's Nelder-Mead on the exact log-likelihood with the prior) against the same
    objective minimised by scipy, on random fields and poses."""
    rng = np.random.default_rng(21)
    for trial in range(12):
        target = np.cumsum(rng.normal(0.0, 0.03, (int(rng.integers(300, 1500)), 2)), axis=0)
        n = int(rng.integers(30, 600))
        src = target[rng.integers(0, len(target), n)] + rng.normal(0.0, 0.02, (n, 2))
        params = MatchParams(prior_sigma_xy_m=0.3, prior_sigma_yaw_rad=0.1, score_all_points=bool(trial % 2))
        field = C.build_likelihood_field(target, params, 0.5)
        w = np.ones(n) if trial % 3 else rng.uniform(0.2, 1.0, n)
        pose = rng.normal(0.0, 0.03, 3)
        prior = pose + rng.normal(0.0, 0.05, 3)
        got = RC._refine(field, src, w, pose, params, prior=prior)

        def scipy_nm(fun, simplex, xatol, fatol, maxiter):
            return scipy_x(fun, np.array(simplex), xatol, fatol, maxiter)
        with monkeypatch.context() as m:
            m.setattr(RC, "_nelder_mead", scipy_nm)
            ref = RC._refine(field, src, w, pose, params, prior=prior)
        assert np.array_equal(got, ref), trial
