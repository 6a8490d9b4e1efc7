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

import numpy as np
from scipy import optimize

from .covariance import LikelihoodField, build_likelihood_field, inlier_fraction, mean_score, surface_covariance
from .registration import (REASON_LOW_INLIER_FRACTION, REASON_TOO_FEW_SOURCE_POINTS,
                           REASON_TOO_FEW_TARGET_POINTS, REASON_UNCONSTRAINED, MatchParams,
                           RegistrationError, RegistrationResult, check_points, check_pose,
                           transform_points)

def _fail(reason: str, guess: np.ndarray, n_source: int, n_target: int) -> RegistrationResult:
    return RegistrationResult(False, guess.copy(), np.full((3, 3), np.nan), reason=reason,
                              n_source=n_source, n_target=n_target)


def _block_max(f: np.ndarray, b: int, fill: float) -> np.ndarray:
    """pooled[y, x] = max of f[y:y+b, x:x+b] (cells past the edge count as ``fill``)."""
    ny, nx = f.shape
    g = np.pad(f, ((0, b - 1), (0, b - 1)), mode="constant", constant_values=fill)
    out = f.copy()
    for dy in range(b):
        for dx in range(b):
            np.maximum(out, g[dy:dy + ny, dx:dx + nx], out=out)
    return out


def _lattice_search(field: LikelihoodField, src: np.ndarray, w: np.ndarray, guess: np.ndarray,
                    params: MatchParams) -> tuple[np.ndarray, float, int]:
    """Best pose on the (cell, yaw step) lattice within the window, scored exhaustively."""
    c = params.cell_size_m
    nw = int(np.ceil(params.window_xy_m / c - 1e-9))            # translations -nw..nw cells
    nyaw = int(np.ceil(params.window_yaw_rad / params.yaw_step_rad - 1e-9))
    yaws = guess[2] + np.arange(-nyaw, nyaw + 1) * params.yaw_step_rad
    shifts = np.arange(-nw, nw + 1)
    idx = [field.indices(transform_points(np.array([guess[0], guess[1], yaw]), src)) for yaw in yaws]
    ix_all = np.concatenate([i[0] for i in idx])
    iy_all = np.concatenate([i[1] for i in idx])
    ny, nx = field.logl.shape
    # Pad with the floor so that every base index plus every shift stays inside.
    reach = nw + 1
    plx = max(0, reach - int(ix_all.min()))
    phx = max(0, int(ix_all.max()) + reach - nx + 1)
    ply = max(0, reach - int(iy_all.min()))
    phy = max(0, int(iy_all.max()) + reach - ny + 1)
    f = np.pad(field.logl, ((ply, phy), (plx, phx)), mode="constant", constant_values=field.floor_logl)
    best = (-np.inf, 0, 0, 0)
    for k in range(len(yaws)):
        ix = idx[k][0] + plx
        iy = idx[k][1] + ply
        v = f[iy[None, None, :] + shifts[:, None, None], ix[None, None, :] + shifts[None, :, None]]
        s, _ = mean_score(v, w, field, params.min_support_fraction)          # (sy, sx)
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


def _refine(field: LikelihoodField, src: np.ndarray, w: np.ndarray, pose: np.ndarray,
            params: MatchParams) -> np.ndarray:
    """Sub-cell refinement on the exact log-likelihood (distances to the target points themselves),
    kept within one lattice step of the lattice optimum."""
    c = params.cell_size_m
    scale = np.array([c, c, params.yaw_step_rad])

    def neg(z: np.ndarray) -> float:
        p = pose + z * scale
        m = mean_score(field.exact(transform_points(p, src)), w, field, params.min_support_fraction)[0]
        return -float(m) if np.isfinite(m) else 1e6

    res = optimize.minimize(neg, np.zeros(3), method="Nelder-Mead",
                            options={"xatol": 0.02, "fatol": 1e-6, "maxiter": 200,
                                     "initial_simplex": np.array([[0, 0, 0], [0.5, 0, 0], [0, 0.5, 0],
                                                                  [0, 0, 0.5]], dtype=float)})
    z = np.clip(res.x, -1.0, 1.0)
    return pose + z * scale


def match_correlative(source: np.ndarray, target: np.ndarray, guess: np.ndarray,
                      params: MatchParams, source_weights: np.ndarray | None = None,
                      field: LikelihoodField | None = None) -> RegistrationResult:
    """Register ``source`` (N, 2) to ``target`` (M, 2) about ``guess`` = target_T_source (3,).

    ``source_weights`` (N,) >= 0 (default 1); ``field`` may be given to reuse a likelihood field built
    from ``target`` with ``build_likelihood_field(target, params, margin)``.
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
    lattice, lattice_score, evals = _lattice_search(field, src, w, guess, params)
    pose = _refine(field, src, w, lattice, params)
    frac = inlier_fraction(field, src, w, pose)
    score = float(mean_score(field.exact(transform_points(pose, src)), w, field, 0.0)[0])
    if frac < params.min_inlier_fraction:
        r = _fail(REASON_LOW_INLIER_FRACTION, guess, len(src), len(tgt))
        r.pose, r.inlier_fraction, r.score, r.evaluations = pose, frac, score, evals
        return r
    cov, constrained = surface_covariance(field, src, w, pose, params)
    if constrained == 0:
        r = _fail(REASON_UNCONSTRAINED, guess, len(src), len(tgt))
        r.pose, r.inlier_fraction, r.score, r.evaluations = pose, frac, score, evals
        return r
    return RegistrationResult(True, pose, cov, score=score, inlier_fraction=frac, n_source=len(src),
                              n_target=len(tgt), constrained_directions=constrained, evaluations=evals,
                              info={"lattice_pose": lattice, "lattice_score": lattice_score})
