"""Scoring one mapping result: the one function behind ``sonarslam evaluate`` and the suite runner.

``score_result(rec, t, poses, ...)`` measures a trajectory (and a thresholded map on the global lattice)
against what the recording ``rec`` knows: its ground truth (ATE after SE(2) alignment, RPE over each of
``rpe_deltas_m``, the position error over distance travelled), a Kuemmerle relation file (the relation
error, and its translation over the odometry's distance) and, for simulated recordings that carry their
world, the map against the world's raster (precision / recall / F1 with a tolerance, nearest-wall
distances, cross-entropy, coverage). ``Scores.flat()`` is the suite's row of numbers
(``evaluation.suite_metrics``); ``evaluation.evaluate`` writes the same results as metrics.json.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from sonarslam.factors.odometry import path_length
from sonarslam.pipeline.recording import Recording
from sonarslam.factors.se2 import compose

from . import metrics
from .relations import RelationErrors, Relations, RelationsError, relation_errors

POSITION_ERROR_KIND = "position error after SE(2) alignment [m]"
RELATION_ERROR_KIND = "relation error, translation [m]"


@dataclass(frozen=True)
class MapEstimate:
    """A thresholded map on the global lattice: ``occupied`` (H, W) of 1 / 0 / -1 (occupied / free /
    unknown) whose cell [0, 0] is lattice cell ``offset``; ``probability`` (H, W) optional."""
    occupied: np.ndarray
    offset: tuple[int, int]
    cell_size_m: float
    probability: Optional[np.ndarray] = None


@dataclass
class Scores:
    ate: Optional[metrics.AteResult] = None
    rpe: dict[float, metrics.RpeResult] = field(default_factory=dict)      # by delta [m]
    relations: Optional[RelationErrors] = None
    map: Optional[metrics.MapMetrics] = None
    # error over distance: (distance travelled [m], error [m]), and what the error is
    err_dist: Optional[tuple[np.ndarray, np.ndarray]] = None
    err_kind: str = ""
    notes: list[str] = field(default_factory=list)     # what could not be scored, and why

    def flat(self) -> dict[str, Any]:
        """The scores as the suite's flat metric keys (``evaluation.suite_metrics.METRICS``)."""
        m: dict[str, Any] = {}
        if self.ate is not None:
            m["ate_rmse_m"], m["ate_max_m"] = self.ate.rmse_m, self.ate.max_m
        for d, r in self.rpe.items():
            m[f"rpe_{d:.0f}m_trans_m"] = r.trans_rmse_m
            m[f"rpe_{d:.0f}m_rot_deg"] = math.degrees(r.rot_rmse_rad)
        if self.relations is not None:
            s = self.relations.summary()
            m.update({"rel_trans_mean_m": s["trans_mean_m"], "rel_trans_std_m": s["trans_std_m"],
                      "rel_rot_mean_deg": s["rot_mean_deg"], "rel_rot_std_deg": s["rot_std_deg"],
                      "rel_n": s["n"], "rel_n_outside": s["n_outside"]})
        if self.map is not None:
            mm = self.map
            m.update({"map_precision": mm.precision, "map_recall": mm.recall, "map_f1": mm.f1,
                      "map_nearest_truth_m": mm.mean_nearest_occupied_m,
                      "map_nearest_map_m": mm.mean_nearest_predicted_m,
                      "map_cross_entropy": mm.cross_entropy, "map_coverage": mm.coverage})
        return m


def score_result(rec: Recording, t: np.ndarray, poses: np.ndarray, estimate: Optional[MapEstimate] = None,
                 relations: Optional[Relations] = None,
                 raster: Optional[tuple[np.ndarray, tuple[int, int]]] = None,
                 rpe_deltas_m: tuple[float, ...] = (1.0, 5.0), tolerance_cells: int = 1,
                 strict: bool = False) -> Scores:
    """Score the trajectory ``t`` (N,), ``poses`` (N, 3) and the map ``estimate`` against ``rec``.

    Each part is scored where its reference exists: the trajectory where ``rec`` has ground truth, the
    relation error where ``relations`` is given, the map where ``estimate`` is given and the world's
    ``raster`` (occupancy, offset) is given or ``rec`` carries its world. ``strict``: a part that cannot
    be scored raises (MetricsError / RelationsError); otherwise it becomes a line of ``Scores.notes``.
    """
    sc = Scores()
    if rec.truth_t is not None:
        try:
            _score_trajectory(sc, rec, t, poses, rpe_deltas_m)
        except metrics.MetricsError as ex:
            if strict:
                raise
            sc.notes.append(f"trajectory metrics: {ex}")
    if relations is not None:
        try:
            _score_relations(sc, rec, t, poses, relations)
        except RelationsError as ex:
            if strict:
                raise
            sc.notes.append(f"relation error: {ex}")
    if estimate is not None:
        if raster is None and "world" in rec.metadata:
            from sonarslam.evaluation.sim.world import World
            raster = World.from_metadata(rec.metadata["world"]).raster(estimate.cell_size_m)
        if raster is not None:
            sc.map = metrics.map_prf(estimate.occupied, estimate.offset, raster[0], raster[1],
                                     tolerance_cells=tolerance_cells, cell_size_m=estimate.cell_size_m,
                                     probability=estimate.probability)
    return sc


def _score_trajectory(sc: Scores, rec: Recording, t: np.ndarray, poses: np.ndarray,
                      rpe_deltas_m: tuple[float, ...]) -> None:
    sc.ate = metrics.ate(t, poses, rec.truth_t, rec.truth_pose)
    for d in rpe_deltas_m:
        sc.rpe[d] = metrics.rpe(t, poses, rec.truth_t, rec.truth_pose, delta_m=d)
    _, e, ref = metrics.associate(t, poses, rec.truth_t, rec.truth_pose)
    err = np.hypot(*(compose(np.array(sc.ate.alignment), e)[:, :2] - ref[:, :2]).T)
    sc.err_dist, sc.err_kind = (path_length(ref), err), POSITION_ERROR_KIND


def _score_relations(sc: Scores, rec: Recording, t: np.ndarray, poses: np.ndarray, relations: Relations) -> None:
    re_ = relation_errors(relations, t, poses)
    sc.relations = re_
    if re_.n:
        dist = np.interp(relations.t1[re_.index], rec.odom_t, path_length(rec.odom_pose))
        o = np.argsort(dist, kind="stable")
        sc.err_dist, sc.err_kind = (dist[o], re_.trans_m[o]), RELATION_ERROR_KIND
