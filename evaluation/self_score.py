"""A score of a map that needs no ground truth: the mean map entropy of an occupancy grid.

Razlaw, Droeschel, Holz and Behnke, "Evaluation of registration methods for sparse 3D laser scans"
(ECMR 2015), score a registration without ground truth by the *mean map entropy*: poses that disagree
smear a wall over several cells, and each smeared cell is less certain. On an occupancy grid the entropy
of a cell of occupancy probability p is  H(p) = -p ln p - (1 - p) ln(1 - p)  [nats], 0 for a certain cell,
ln 2 for an unknown one; ``mean_map_entropy`` averages it over the cells with evidence. ``tune`` divides
a run's figure by the same figure of the log's odometry map, as it does with the errors, and reports how
well the ratio ranks the trials against the true error (Spearman's rho over the trials).
"""
from __future__ import annotations

import numpy as np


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
