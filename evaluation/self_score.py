"""Scores of a run that need no ground truth: the mean map entropy, and the held-out readings' likelihood.

``mean_map_entropy(logodds)``. Razlaw, Droeschel, Holz and Behnke, "Evaluation of registration methods for
sparse 3D laser scans" (ECMR 2015), score a registration without ground truth by the *mean map entropy*:
poses that disagree smear a wall over several cells, and each smeared cell is less certain. On an
occupancy grid the entropy of a cell of occupancy probability p is  H(p) = -p ln p - (1 - p) ln(1 - p)
[nats], 0 for a certain cell, ln 2 for an unknown one; the mean is over the cells with evidence.

``heldout_log_likelihood(rec, t, poses, config)``: cross-validation of the map against the sensor model,
defined in ``pipeline.heldout`` (the graph back-end uses it to choose its heading model) and re-exported here.
``tune`` reports, per log, the run's mean log-likelihood minus the odometry's (nats per scored reading;
negated, so lower is better), and Spearman's rho of its mean over the logs with the true objective over the
trials.
"""
from __future__ import annotations

import numpy as np

from sonarslam.pipeline.heldout import (BLOCK_S, MAX_SCORED, OCC_LOGODDS, RAYS, SIGMA_M, Z_HIT, HeldOut,
                                         beam_log_likelihood, heldout_log_likelihood, predicted_ranges)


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


__all__ = ["BLOCK_S", "MAX_SCORED", "OCC_LOGODDS", "RAYS", "SIGMA_M", "Z_HIT", "HeldOut", "beam_log_likelihood",
           "heldout_log_likelihood", "mean_map_entropy", "predicted_ranges"]
