"""The held-out readings' likelihood of a trajectory: a score of a run that needs no ground truth.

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
walls too often for a miss to say much).

Used by the graph back-end to choose between its heading models (``graph.heading.enabled: auto``) and by
``sonarslam tune --objective self`` (``evaluation.self_score``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sonarslam.factors.se2 import compose

from .render import ReadingProjector, render_grid

OCC_LOGODDS = 0.4          # a cell with log-odds above this (p > 0.6) is an obstacle for the prediction
SIGMA_M = 0.10             # [m] spread of a hit around the predicted range: range noise plus pose error
Z_HIT = 0.7                # weight of the hit part; the rest is uniform over [0, r_max]
RAYS = 5                   # rays over the cone, both edges included
BLOCK_S = 20.0             # [s] length of a time block (even blocks predicted from odd ones and back)
MAX_SCORED = 4000          # readings scored per fold at most (an even subsample of the held-out echoes)


@dataclass(frozen=True)
class HeldOut:
    mean_ll: float          # mean log-likelihood [nats] per scored reading (NaN if none)
    scored: int             # readings scored
    unknown: int            # held-out echoes left out: the other blocks' map knew nothing along them
    index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64), repr=False)  # scored readings
    ll: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)        # ... their log-likelihoods
    block: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64), repr=False)  # ... time blocks


@dataclass(frozen=True)
class Paired:
    """The held-out likelihood of run b against run a over the readings both score (``paired_difference``)."""
    mean: float             # mean of b - a [nats per reading] over the blocks' means
    se: float               # its standard error over the blocks (NaN with fewer than two blocks)
    z: float                # mean / se (NaN where se is NaN or zero)
    blocks: int             # time blocks with a reading both score
    readings: int           # readings both score

    def as_dict(self) -> dict:
        return {"mean_nats": self.mean, "se_nats": self.se, "z": self.z, "blocks": self.blocks,
                "readings": self.readings}


def paired_difference(a: HeldOut, b: HeldOut) -> Paired:
    """How much better b predicts the held-out readings than a, with its standard error. Paired: only the
    readings both runs score, so a run is not judged on readings the other left out. Readings of one time
    block share the block's pose errors and map, so they are not independent: the difference is averaged
    per block first and the error taken over the blocks' means (a batch-means estimate)."""
    common, ia, ib = np.intersect1d(a.index, b.index, assume_unique=True, return_indices=True)
    if not len(common):
        return Paired(float("nan"), float("nan"), float("nan"), 0, 0)
    d = b.ll[ib] - a.ll[ia]
    blocks, inv = np.unique(a.block[ia], return_inverse=True)
    means = np.bincount(inv, weights=d) / np.bincount(inv)
    mean = float(means.mean())
    se = float(means.std(ddof=1) / np.sqrt(len(means))) if len(means) > 1 else float("nan")
    z = mean / se if np.isfinite(se) and se > 0 else float("nan")
    return Paired(mean, se, float(z), int(len(blocks)), int(len(common)))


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
    if rec.n_readings == 0:
        return HeldOut(float("nan"), 0, 0)
    robot = rec.reading_poses(np.asarray(t, dtype=float), np.asarray(poses, dtype=float))
    proj = ReadingProjector(rec, config)
    block = np.floor((rec.range_t - rec.range_t[0]) / block_s).astype(np.int64)
    fold = (block % 2).astype(bool)
    echo = proj.used & np.isfinite(rec.range_m)
    lls, scored, unknown = [], [], 0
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
        scored.append(idx[known])
    ll = np.concatenate(lls) if lls else np.zeros(0)
    index = np.concatenate(scored) if scored else np.zeros(0, dtype=np.int64)
    order = np.argsort(index, kind="stable")
    return HeldOut(float(ll.mean()) if len(ll) else float("nan"), int(len(ll)), unknown,
                   index[order], ll[order], block[index[order]])
