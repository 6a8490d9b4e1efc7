"""Scores of a run that need no ground truth: the mean map entropy, and the held-out readings' likelihood.

``mean_map_entropy(logodds)``. Razlaw, Droeschel, Holz and Behnke, "Evaluation of registration methods for
sparse 3D laser scans" (ECMR 2015), score a registration without ground truth by the *mean map entropy*:
poses that disagree smear a wall over several cells, and each smeared cell is less certain. On an
occupancy grid the entropy of a cell of occupancy probability p is  H(p) = -p ln p - (1 - p) ln(1 - p)
[nats], 0 for a certain cell, ln 2 for an unknown one; the mean is over the cells with evidence.

``heldout_log_likelihood(rec, t, poses, config)``: cross-validation of the map against the sensor
model. The readings are cut into time blocks of ``block_s``; the map built (``pipeline.render``, the same
sonar model the back-ends use) from the odd blocks at the run's poses predicts the ranges of the even
blocks, and the other way round. A block of readings is thus predicted by the map of the *other* passes
(and of its neighbouring blocks): where the run's poses of two passes disagree, a held-out reading meets a
wall that is not where its own pose says, and its likelihood drops. The likelihood of a range r is the
beam model of Thrun, Burgard and Fox, *Probabilistic Robotics* (2005), ch. 6.3, reduced to two parts:

    p(r) = Z_HIT N(r; r_hat, SIGMA_M^2) + (1 - Z_HIT) / r_max

with r_hat the range of the first occupied cell (log-odds > OCC_LOGODDS) met by any of RAYS rays spread
over the sonar's cone (a sonar answers with its nearest echo in the cone), r_max the sensor's range. A
reading whose cone meets no occupied cell scores the uniform part alone when the map knows the cells along
its axis (it saw free space where the held-out reading saw a wall), and is not scored when the map knows
nothing there (no evidence either way). Readings without an echo are not scored (a sonar misses specular
walls too often for a miss to say much). ``tune`` reports, per log, the run's mean log-likelihood minus the
odometry's (nats per scored reading; negated, so lower is better), and Spearman's rho of its mean over the
logs with the true objective over the trials.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

OCC_LOGODDS = 0.4          # a cell with log-odds above this (p > 0.6) is an obstacle for the prediction
SIGMA_M = 0.10             # [m] spread of a hit around the predicted range: range noise plus pose error
Z_HIT = 0.7                # weight of the hit part; the rest is uniform over [0, r_max]
RAYS = 5                   # rays over the cone, both edges included
BLOCK_S = 20.0             # [s] length of a time block (even blocks predicted from odd ones and back)
MAX_SCORED = 4000          # readings scored per fold at most (an even subsample of the held-out echoes)


def mean_map_entropy(logodds: np.ndarray) -> float:
    """Mean binary entropy [nats] over the cells with evidence (log-odds != 0); NaN for an empty map."""
    l = np.asarray(logodds, dtype=float)
    l = l[l != 0.0]
    if l.size == 0:
        return float("nan")
    p = 1.0 / (1.0 + np.exp(-l))
    q = 1.0 - p
    with np.errstate(divide="ignore", invalid="ignore"):
        h = -(np.where(p > 0, p * np.log(p), 0.0) + np.where(q > 0, q * np.log(q), 0.0))
    return float(h.mean())


@dataclass(frozen=True)
class HeldOut:
    mean_ll: float          # mean log-likelihood [nats] per scored reading (NaN if none)
    scored: int             # readings scored
    unknown: int            # held-out echoes left out: the other blocks' map knew nothing along them


def predicted_ranges(grid, sensor_poses: np.ndarray, beta: np.ndarray, r_max: np.ndarray,
                     rays: int = RAYS) -> tuple[np.ndarray, np.ndarray]:
    """(r_hat, known) per sensor pose: the range of the first cell with log-odds > OCC_LOGODDS on any of
    ``rays`` rays over the cone [-beta, beta] up to ``r_max`` (NaN if none), and whether the map has
    evidence (log-odds != 0) in some cell of the central ray."""
    c = grid.cell_size_m
    n = len(sensor_poses)
    steps = np.arange(1, int(np.ceil(float(np.max(r_max, initial=0.0)) / c)) + 1) * c        # (S,)
    offs = np.linspace(-1.0, 1.0, rays) if rays > 1 else np.zeros(1)
    r_hat = np.full(n, np.inf)
    known = np.zeros(n, dtype=bool)
    for o in offs:
        ang = sensor_poses[:, 2] + o * beta
        x = sensor_poses[:, 0:1] + np.cos(ang)[:, None] * steps[None, :]
        y = sensor_poses[:, 1:2] + np.sin(ang)[:, None] * steps[None, :]
        l = grid.values_at(np.floor(x / c).astype(np.int64), np.floor(y / c).astype(np.int64))   # (n, S)
        inside = steps[None, :] <= r_max[:, None]
        hit = (l > OCC_LOGODDS) & inside
        first = np.where(hit.any(axis=1), steps[np.argmax(hit, axis=1)], np.inf)
        r_hat = np.minimum(r_hat, first)
        if o == 0.0 or rays == 1:
            known |= ((l != 0.0) & inside).any(axis=1)
    return np.where(np.isfinite(r_hat), r_hat, np.nan), known | np.isfinite(r_hat)


def beam_log_likelihood(r: np.ndarray, r_hat: np.ndarray, r_max: np.ndarray) -> np.ndarray:
    """log p(r) of the two-part beam model (module docstring); r_hat NaN: the uniform part alone."""
    uni = (1.0 - Z_HIT) / r_max
    hit = np.where(np.isfinite(r_hat),
                   Z_HIT * np.exp(-0.5 * ((r - np.nan_to_num(r_hat)) / SIGMA_M) ** 2) / (SIGMA_M * np.sqrt(2 * np.pi)),
                   0.0)
    return np.log(hit + uni)


def heldout_log_likelihood(rec, t: np.ndarray, poses: np.ndarray, config, block_s: float = BLOCK_S,
                           max_scored: int = MAX_SCORED) -> HeldOut:
    """The two-fold, block-wise held-out likelihood of ``rec``'s readings at the trajectory (t, poses)
    under ``config``'s sonar model and grid (module docstring)."""
    from sonarslam.factors.se2 import compose
    from sonarslam.pipeline.render import ReadingProjector, render_grid
    if rec.n_readings == 0:
        return HeldOut(float("nan"), 0, 0)
    robot = rec.reading_poses(np.asarray(t, dtype=float), np.asarray(poses, dtype=float))
    proj = ReadingProjector(rec, config)
    fold = (np.floor((rec.range_t - rec.range_t[0]) / block_s).astype(np.int64) % 2).astype(bool)
    echo = proj.used & np.isfinite(rec.range_m)
    lls, unknown = [], 0
    for f in (False, True):
        grid, _ = render_grid(rec, robot, config, mask=fold != f)
        idx = np.flatnonzero(echo & (fold == f))
        if len(idx) > max_scored:
            idx = idx[np.linspace(0, len(idx) - 1, max_scored).round().astype(np.int64)]
        if not len(idx) or grid.empty:
            unknown += len(idx)
            continue
        sp = compose(robot[idx], proj.mount[idx])
        r_max = np.maximum(proj.R[idx], rec.range_m[idx])
        r_hat, known = predicted_ranges(grid, sp, proj.beta[idx], r_max)
        unknown += int((~known).sum())
        lls.append(beam_log_likelihood(rec.range_m[idx][known], r_hat[known], r_max[known]))
    ll = np.concatenate(lls) if lls else np.zeros(0)
    return HeldOut(float(ll.mean()) if len(ll) else float("nan"), int(len(ll)), unknown)
