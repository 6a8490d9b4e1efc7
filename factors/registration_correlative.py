"""Correlative matching of a submap's occupied points against a likelihood field over (x, y, yaw).

Search (after Olson 2009, "Real-time correlative scan matching"):

1. For every yaw on a lattice of ``yaw_step_rad`` over +-``window_yaw_rad`` about the guess, rotate the
   source points once; translations are whole cells, so a candidate's score is a set of table look-ups
   at shifted integer indices, all translations of one yaw in one vectorised gather. The score is the
   mean log-likelihood over the supported source points (``covariance.mean_score``); it has no
   useful upper bound under max-pooling, so the (small: a few thousand poses) lattice is scored
   exhaustively rather than by branch and bound.
2. Local refinement: Nelder-Mead on the exact log-likelihood (distances to the target points, not to
   cell centres) from the best lattice pose, so the pose is not quantised to a cell.
3. Covariance from the score surface about the refined pose (``covariance.surface_covariance``).
"""
from __future__ import annotations

from typing import Callable, Optional

import numpy as np
from scipy import ndimage

from .covariance import (LikelihoodField, build_likelihood_field, inlier_fraction, mean_only, mean_score,
                         surface_covariance)
from .registration import (REASON_LOW_INLIER_FRACTION, REASON_TOO_FEW_SOURCE_POINTS,
                           REASON_TOO_FEW_TARGET_POINTS, REASON_UNCONSTRAINED, MatchParams,
                           RegistrationError, RegistrationResult, check_points, check_pose,
                           transform_points)

def _fail(reason: str, guess: np.ndarray, n_source: int, n_target: int) -> RegistrationResult:
    return RegistrationResult(False, guess.copy(), np.full((3, 3), np.nan), reason=reason,
                              n_source=n_source, n_target=n_target)


def prior_penalty(params: MatchParams, w: np.ndarray, prior: np.ndarray | None, dx, dy, dyaw):
    """The prior on the pose (Gaussian about ``prior`` with sigmas ``prior_sigma_xy_m`` /
    ``prior_sigma_yaw_rad``) in units of the mean log-likelihood score: the surface is read as the
    posterior exp(temperature * sum(w) * mean) (Olson 2009), so the prior's negative log divided by
    temperature * sum(w). ``dx, dy, dyaw`` are offsets from ``prior`` (broadcastable). Without it a
    direction along which the score is flat (a featureless corridor) has its maximum anywhere in the
    window, and argmax picks the window's edge."""
    if prior is None or params.prior_sigma_xy_m is None:
        return 0.0
    n = params.score_temperature * max(float(np.sum(w)), 1e-12)
    pen = 0.5 * (np.square(dx) + np.square(dy)) / params.prior_sigma_xy_m ** 2
    pen = pen + 0.5 * np.square(dyaw) / params.prior_sigma_yaw_rad ** 2
    return pen / n


def _lattice_search(field: LikelihoodField, src: np.ndarray, w: np.ndarray, guess: np.ndarray,
                    params: MatchParams, window_xy_m: float | None = None, window_yaw_rad: float | None = None,
                    yaw_step_rad: float | None = None, shift_cells: int = 1,
                    logl: np.ndarray | None = None, prior: np.ndarray | None = None
                    ) -> tuple[np.ndarray, float, int]:
    """Best pose on the (``shift_cells`` cells, yaw step) lattice within the window, scored exhaustively
    on ``logl`` (default: the field's own log-likelihood table; the coarse stage passes a max-pooled one).
    """
    c = params.cell_size_m
    wxy = params.window_xy_m if window_xy_m is None else window_xy_m
    wyaw = params.window_yaw_rad if window_yaw_rad is None else window_yaw_rad
    ystep = params.yaw_step_rad if yaw_step_rad is None else yaw_step_rad
    table = field.logl if logl is None else logl
    nw = int(np.ceil(wxy / (c * shift_cells) - 1e-9)) * shift_cells      # translations -nw..nw cells
    nyaw = int(np.ceil(wyaw / ystep - 1e-9))
    yaws = guess[2] + np.arange(-nyaw, nyaw + 1) * ystep
    shifts = np.arange(-nw, nw + 1, shift_cells)
    idx = [field.indices(transform_points(np.array([guess[0], guess[1], yaw]), src)) for yaw in yaws]
    ny, nx = table.shape
    padded = None
    if _shifted_values_compiled is not None:
        f, plx, ply = np.ascontiguousarray(table, dtype=float), 0, 0
        v = np.empty((len(shifts), len(shifts), len(src)))
        padded = _floor_padded(f, float(field.floor_logl), idx, nw + 1)
        if padded is not None:
            f, plx, ply = padded
            rbase = np.empty(len(src), dtype=np.int64)
    else:
        ix_all = np.concatenate([i[0] for i in idx])
        iy_all = np.concatenate([i[1] for i in idx])
        # Pad with the floor so that every base index plus every shift stays inside.
        reach = nw + 1
        plx = max(0, reach - int(ix_all.min()))
        phx = max(0, int(ix_all.max()) + reach - nx + 1)
        ply = max(0, reach - int(iy_all.min()))
        phy = max(0, int(iy_all.max()) + reach - ny + 1)
        f = np.pad(table, ((ply, phy), (plx, phx)), mode="constant", constant_values=field.floor_logl)
    best = (-np.inf, 0, 0, 0)
    total = max(float(np.sum(w)), 1e-12)
    pen_xy = None
    if prior is not None and params.prior_sigma_xy_m is not None:
        # prior_penalty's translation part and divisor are the same for every yaw: made once, then each
        # yaw's penalty is (pen_xy + its yaw term) / pen_n, prior_penalty's operations on the same numbers
        pen_n = params.score_temperature * max(float(np.sum(w)), 1e-12)
        dx = guess[0] + shifts[None, :] * c - prior[0]
        dy = guess[1] + shifts[:, None] * c - prior[1]
        pen_xy = 0.5 * (np.square(dx) + np.square(dy)) / params.prior_sigma_xy_m ** 2
    for k in range(len(yaws)):
        ix = idx[k][0] + plx
        iy = idx[k][1] + ply
        if padded is not None:
            _shifted_values_padded_compiled(f.reshape(-1), f.shape[1], ix, iy, shifts, rbase, v)
        elif _shifted_values_compiled is not None:
            _shifted_values_compiled(f, float(field.floor_logl), ix, iy, shifts, v)
        else:
            v = f[iy[None, None, :] + shifts[:, None, None], ix[None, None, :] + shifts[None, :, None]]
        s = mean_only(v, w, field, params.min_support_fraction, params.score_all_points, total)   # (sy, sx)
        if pen_xy is not None:
            s = s - (pen_xy + 0.5 * np.square(yaws[k] - prior[2]) / params.prior_sigma_yaw_rad ** 2) / pen_n
        jy, jx = np.unravel_index(int(np.argmax(s)), s.shape)
        if not np.isfinite(s[jy, jx]):
            continue                   # no candidate of this yaw has enough supported points
        # ties: keep the candidate nearest the guess (first yaw in order of |offset| wins below)
        if s[jy, jx] > best[0] + 1e-12 or (abs(s[jy, jx] - best[0]) <= 1e-12 and
                                           abs(k - nyaw) < abs(best[1] - nyaw)):
            best = (float(s[jy, jx]), k, int(shifts[jx]), int(shifts[jy]))
    evals = len(yaws) * len(shifts) ** 2
    _, k, sx, sy = best
    # A shift of whole cells moves every point by exactly (sx c, sy c): the same index offsets.
    pose = np.array([guess[0] + sx * c, guess[1] + sy * c, yaws[k]])
    return pose, best[0], evals


def _shifted_values(table: np.ndarray, floor: float, ix: np.ndarray, iy: np.ndarray, shifts: np.ndarray,
                    out: np.ndarray) -> None:
    """out[a, b, n] = table[iy[n] + shifts[a], ix[n] + shifts[b]], ``floor`` outside the table: the
    floor-padded gather of ``_lattice_search``, value for value, without the padded copy and the
    (shifts, shifts, points) index arrays."""
    ny, nx = table.shape
    for a in range(shifts.shape[0]):
        for b in range(shifts.shape[0]):
            for n in range(ix.shape[0]):
                x = ix[n] + shifts[b]
                y = iy[n] + shifts[a]
                if x >= 0 and x < nx and y >= 0 and y < ny:
                    out[a, b, n] = table[y, x]
                else:
                    out[a, b, n] = floor


def _shifted_values_padded(flat: np.ndarray, nxp: int, ix: np.ndarray, iy: np.ndarray, shifts: np.ndarray,
                           rbase: np.ndarray, out: np.ndarray) -> None:
    """out[a, b, n] = table[iy[n] + shifts[a], ix[n] + shifts[b]] of a table padded with the floor far
    enough that every index is inside (``flat``: it row by row, ``nxp`` columns; ``rbase`` scratch of
    len(ix)): ``_shifted_values``' numbers without a bounds test per value, a point's row offset made once
    per row shift."""
    for a in range(shifts.shape[0]):
        sa = shifts[a]
        for n in range(ix.shape[0]):
            rbase[n] = (iy[n] + sa) * nxp + ix[n]
        for b in range(shifts.shape[0]):
            sb = shifts[b]
            for n in range(ix.shape[0]):
                out[a, b, n] = flat[rbase[n] + sb]


# A padded copy of the table is made when it holds at most this many times the table's cells; otherwise
# (source points far outside the field) the gather tests its bounds value by value.
_MAX_PADDED_RATIO = 4.0


def _floor_padded(table: np.ndarray, floor: float, idx: list, reach: int):
    """(padded table, x pad, y pad): ``table`` padded with ``floor`` so that every base index of ``idx``
    ((ix, iy) per yaw) plus every shift within ``reach`` cells is inside, or None if that copy would be
    more than ``_MAX_PADDED_RATIO`` times the table."""
    ny, nx = table.shape
    if not idx or not len(idx[0][0]):
        return None
    ix_all = np.concatenate([i[0] for i in idx])
    iy_all = np.concatenate([i[1] for i in idx])
    lo_x, hi_x = int(ix_all.min()), int(ix_all.max())
    lo_y, hi_y = int(iy_all.min()), int(iy_all.max())
    plx, phx = max(0, reach - lo_x), max(0, hi_x + reach - nx + 1)
    ply, phy = max(0, reach - lo_y), max(0, hi_y + reach - ny + 1)
    if (ny + ply + phy) * (nx + plx + phx) > _MAX_PADDED_RATIO * ny * nx:
        return None
    out = np.full((ny + ply + phy, nx + plx + phx), floor)
    out[ply:ply + ny, plx:plx + nx] = table
    return out, plx, ply


try:                                   # compiled where numba is installed
    import numba as _numba
    _shifted_values_compiled = _numba.njit(cache=True, nogil=True)(_shifted_values)
    _shifted_values_padded_compiled = _numba.njit(cache=True, nogil=True)(_shifted_values_padded)
except ImportError:                    # pragma: no cover - exercised where numba is absent
    _shifted_values_compiled = None
    _shifted_values_padded_compiled = None


def _coarse_to_fine(field: LikelihoodField, src: np.ndarray, w: np.ndarray, guess: np.ndarray,
                    params: MatchParams) -> tuple[np.ndarray, float, int]:
    """Wide windows: the whole window on a lattice of ``coarse_cells`` cells and ``coarse_yaw_step_rad``
    against the field max-pooled over ``coarse_cells`` (so a pose within half a coarse step of the
    optimum scores at least as well as the optimum's fine score), then the fine lattice over one coarse
    step about the best coarse pose."""
    b = params.coarse_cells
    pooled = ndimage.maximum_filter(field.logl, size=b, mode="constant", cval=field.floor_logl)
    coarse, _, e1 = _lattice_search(field, src, w, guess, params, yaw_step_rad=params.coarse_yaw_step_rad,
                                    shift_cells=b, logl=pooled, prior=guess)
    fine, score, e2 = _lattice_search(field, src, w, coarse, params, window_xy_m=b * params.cell_size_m,
                                      window_yaw_rad=params.coarse_yaw_step_rad, prior=guess)
    return fine, score, e1 + e2


def _scalar_prior_penalty(params: MatchParams, w: np.ndarray, prior: np.ndarray | None):
    """``penalty(p)``: ``float(prior_penalty(params, w, prior, *(p - prior)))`` of one pose (3,) (0 without a
    prior), in Python floats: the same operations in the same order on the same doubles, without a
    dozen numpy scalar operations and the sum of the weights at every step of the refinement."""
    if prior is None or params.prior_sigma_xy_m is None:
        return lambda p: 0.0
    n = params.score_temperature * max(float(np.sum(w)), 1e-12)
    sxy2, syaw2 = params.prior_sigma_xy_m ** 2, params.prior_sigma_yaw_rad ** 2
    px, py, pyaw = (float(v) for v in prior)

    def penalty(p) -> float:
        dx, dy, dyaw = float(p[0]) - px, float(p[1]) - py, float(p[2]) - pyaw
        return (0.5 * (dx * dx + dy * dy) / sxy2 + 0.5 * (dyaw * dyaw) / syaw2) / n
    return penalty


def _refine(field: LikelihoodField, src: np.ndarray, w: np.ndarray, pose: np.ndarray,
            params: MatchParams, prior: np.ndarray | None = None) -> np.ndarray:
    """Sub-cell refinement on the exact log-likelihood (distances to the target points themselves),
    kept within one lattice step of the lattice optimum."""
    c = params.cell_size_m
    scale = np.array([c, c, params.yaw_step_rad])
    total = max(float(np.sum(w)), 1e-12)

    penalty = _scalar_prior_penalty(params, w, prior)

    def neg(z: np.ndarray) -> float:
        p = pose + z * scale
        m = mean_only(field.exact(transform_points(p, src)), w, field, params.min_support_fraction,
                      params.score_all_points, total)
        if not np.isfinite(m):
            return 1e6
        return -float(m) + penalty(p)

    z = np.clip(_nelder_mead(neg, _REFINE_SIMPLEX, xatol=0.02, fatol=1e-6, maxiter=200), -1.0, 1.0)
    return pose + z * scale


_REFINE_SIMPLEX = ((0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (0.0, 0.5, 0.0), (0.0, 0.0, 0.5))


def _nelder_mead(fun: Callable[[np.ndarray], float], simplex, xatol: float, fatol: float,
                 maxiter: int) -> np.ndarray:
    """``scipy.optimize.minimize(fun, x0, method="Nelder-Mead", options={"xatol", "fatol", "maxiter",
    "initial_simplex": simplex})``'s ``x``, bit for bit, for finite ``fun`` values: scipy's non-adaptive
    algorithm (rho 1, chi 2, psi 0.5, sigma 0.5; no bounds, no maxfev) step for step, the vertices in Python
    floats instead of (N + 1, N) arrays (the same products, differences and row sums in the same order;
    the vertices ordered by scipy's ``np.argsort`` of their values wherever two values tie). scipy's own
    bookkeeping per iteration (tiny array operations, a result object per step) was a fifth of a loop
    match's refinement."""
    sim = [[float(v) for v in row] for row in simplex]
    n = len(sim[0])
    if len(sim) != n + 1 or any(len(row) != n for row in sim):
        raise ValueError("the initial simplex must be (N + 1, N)")
    fsim = [float(fun(np.array(row))) for row in sim]

    def order(sim, fsim):
        if len(set(fsim)) == len(fsim):          # all distinct: one order, whatever the sort
            ind = sorted(range(len(fsim)), key=fsim.__getitem__)
        else:
            ind = [int(k) for k in np.argsort(np.array(fsim))]
        return [sim[k] for k in ind], [fsim[k] for k in ind]

    sim, fsim = order(sim, fsim)
    sim, fsim = order(sim, fsim)                 # scipy sorts twice before its first step
    iterations = 1
    while iterations < maxiter:
        s0 = sim[0]
        if (max(abs(row[k] - s0[k]) for row in sim[1:] for k in range(n)) <= xatol
                and max(abs(fsim[0] - f) for f in fsim[1:]) <= fatol):
            break
        xbar = list(sim[0])
        for row in sim[1:-1]:
            xbar = [a + b for a, b in zip(xbar, row)]
        xbar = [a / n for a in xbar]
        worst = sim[-1]
        xr = [2 * a - 1 * b for a, b in zip(xbar, worst)]              # (1 + rho) xbar - rho x_worst
        fxr = float(fun(np.array(xr)))
        if fxr < fsim[0]:
            xe = [3 * a - 2 * b for a, b in zip(xbar, worst)]          # (1 + rho chi) xbar - rho chi x_worst
            fxe = float(fun(np.array(xe)))
            sim[-1], fsim[-1] = (xe, fxe) if fxe < fxr else (xr, fxr)
        elif fxr < fsim[-2]:
            sim[-1], fsim[-1] = xr, fxr
        else:
            shrink = False
            if fxr < fsim[-1]:
                xc = [1.5 * a - 0.5 * b for a, b in zip(xbar, worst)]  # (1 + psi rho) xbar - psi rho x_worst
                fxc = float(fun(np.array(xc)))
                if fxc <= fxr:
                    sim[-1], fsim[-1] = xc, fxc
                else:
                    shrink = True
            else:
                xcc = [0.5 * a + 0.5 * b for a, b in zip(xbar, worst)]  # (1 - psi) xbar + psi x_worst
                fxcc = float(fun(np.array(xcc)))
                if fxcc < fsim[-1]:
                    sim[-1], fsim[-1] = xcc, fxcc
                else:
                    shrink = True
            if shrink:
                for j in range(1, n + 1):
                    sim[j] = [a + 0.5 * (b - a) for a, b in zip(sim[0], sim[j])]
                    fsim[j] = float(fun(np.array(sim[j])))
        iterations += 1
        sim, fsim = order(sim, fsim)
    return np.array(sim[0])


def match_correlative(source: np.ndarray, target: np.ndarray, guess: np.ndarray,
                      params: MatchParams, source_weights: np.ndarray | None = None,
                      field: LikelihoodField | None = None,
                      gate: Callable[[np.ndarray], Optional[str]] | None = None,
                      covariance: bool = True) -> RegistrationResult:
    """Register ``source`` (N, 2) to ``target`` (M, 2) about ``guess`` = target_T_source (3,).

    ``source_weights`` (N,) >= 0 (default 1); ``field`` may be given to reuse a likelihood field built
    from ``target`` with ``build_likelihood_field(target, params, margin)``. ``gate(pose)``: the caller's
    own acceptance test at the refined pose, a failure reason or None, asked before the score-surface
    covariance (most of a refused match's cost) is computed. ``covariance=False``: the pose only
    (``covariance_target`` NaN) for a caller that keeps a covariance it has; the score surface is about
    half of a match's cost.
    """
    src = check_points("source", source)
    tgt = check_points("target", target)
    guess = check_pose("guess", guess)
    w = np.ones(len(src)) if source_weights is None else np.asarray(source_weights, dtype=float)
    if w.shape != (len(src),) or np.any(~np.isfinite(w)) or np.any(w < 0):
        raise RegistrationError(f"source_weights must be ({len(src)},) finite and >= 0")
    if len(src) < params.min_source_points:
        return _fail(REASON_TOO_FEW_SOURCE_POINTS, guess, len(src), len(tgt))
    if len(tgt) < params.min_target_points:
        return _fail(REASON_TOO_FEW_TARGET_POINTS, guess, len(src), len(tgt))
    if field is None:
        field = build_likelihood_field(tgt, params, params.window_xy_m)
    if params.coarse_cells > 1 and params.window_xy_m > params.coarse_cells * params.cell_size_m:
        lattice, lattice_score, evals = _coarse_to_fine(field, src, w, guess, params)
    else:
        lattice, lattice_score, evals = _lattice_search(field, src, w, guess, params, prior=guess)
    pose = _refine(field, src, w, lattice, params, prior=guess)
    frac = inlier_fraction(field, src, w, pose)
    score = float(mean_score(field.exact(transform_points(pose, src)), w, field, 0.0)[0])
    if frac < params.min_inlier_fraction:
        r = _fail(REASON_LOW_INLIER_FRACTION, guess, len(src), len(tgt))
        r.pose, r.inlier_fraction, r.score, r.evaluations = pose, frac, score, evals
        return r
    reason = gate(pose) if gate is not None else None
    if reason is not None:
        r = _fail(reason, guess, len(src), len(tgt))
        r.pose, r.inlier_fraction, r.score, r.evaluations = pose, frac, score, evals
        return r
    if not covariance:
        return RegistrationResult(True, pose, np.full((3, 3), np.nan), score=score, inlier_fraction=frac,
                                  n_source=len(src), n_target=len(tgt), evaluations=evals,
                                  info={"lattice_pose": lattice, "lattice_score": lattice_score})
    cov, constrained, yaw_constrained = surface_covariance(field, src, w, pose, params)
    if constrained == 0:
        r = _fail(REASON_UNCONSTRAINED, guess, len(src), len(tgt))
        r.pose, r.inlier_fraction, r.score, r.evaluations = pose, frac, score, evals
        return r
    return RegistrationResult(True, pose, cov, score=score, inlier_fraction=frac, n_source=len(src),
                              n_target=len(tgt), constrained_directions=constrained,
                              yaw_constrained=yaw_constrained, evaluations=evals,
                              info={"lattice_pose": lattice, "lattice_score": lattice_score})
