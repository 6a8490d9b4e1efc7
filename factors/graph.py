"""A 2-D pose graph in GTSAM: anchors as Pose2 nodes, odometry / registration / loop factors.

Every factor is a ``BetweenFactorPose2`` with a full 3x3 covariance (GTSAM's Pose2 tangent order x, y,
yaw, perturbation on the right: see ``registration.to_between_covariance``). Loop closures and line
factors (``factors.lines``: walls taken to be the same wall) carry a robust kernel, Cauchy by default
(REFERENCE.md: Huber alone does not reject gross false loops), or none when the optimiser is GNC
(graduated non-convexity on those factors, the others known inliers).
Kinds (``KINDS``): prior, odometry, sequential (scan-to-map), line, loop, and sparse (an open-area
submap matched to the submap that holds the same isolated objects; robust in the graph back-end).
A prior holds the first node (GTSAM needs a gauge; without it the system is singular).

Two ways to optimise:
- ``optimize()``: batch Levenberg-Marquardt (or GNC-LM) over the whole graph;
- ``Isam2Session``: incremental, factors and nodes added in time order, one ISAM2 update per node.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Optional

import gtsam
import numpy as np

KINDS = ("prior", "odometry", "sequential", "line", "loop", "sparse")


@dataclass
class FactorRecord:
    kind: str
    i: int                      # earlier node (or the node of a prior)
    j: int                      # later node (== i for a prior)
    measured: np.ndarray        # (3,) relative pose i_T_j
    covariance: np.ndarray      # (3, 3) in GTSAM's tangent space of the measurement
    robust: bool = False
    index: int = -1             # index in the gtsam.NonlinearFactorGraph


@dataclass
class OptimizeResult:
    poses: np.ndarray                   # (K, 3) optimised node poses
    iterations: int
    initial_error: float
    final_error: float
    loop_weights: np.ndarray            # (L,) robust weight of each loop factor at the solution, in [0, 1]
    info: dict = field(default_factory=dict)


def _pose2(p: np.ndarray) -> gtsam.Pose2:
    return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))


def _arr(p: gtsam.Pose2) -> np.ndarray:
    return np.array([p.x(), p.y(), p.theta()])


class PoseGraph:
    """Nodes are integers 0..K-1 (GTSAM keys via ``gtsam.symbol('x', k)``)."""

    def __init__(self, loop_kernel: Literal["cauchy", "gnc", "none"] = "cauchy",
                 loop_kernel_scale: float = 1.0, robust_kinds: tuple[str, ...] = ("loop", "line")) -> None:
        """``robust_kinds``: the factor kinds that carry the robust kernel (weighed by GNC)."""
        if loop_kernel not in ("cauchy", "gnc", "none"):
            raise ValueError(f"loop_kernel must be cauchy, gnc or none, got {loop_kernel!r}")
        if not loop_kernel_scale > 0:
            raise ValueError(f"loop_kernel_scale must be > 0 (whitened units), got {loop_kernel_scale}")
        bad = [k for k in robust_kinds if k not in KINDS or k == "prior"]
        if bad:
            raise ValueError(f"robust_kinds must be factor kinds other than prior {KINDS[1:]}, got {bad}")
        self.robust_kinds = tuple(robust_kinds)
        self.loop_kernel = loop_kernel
        self.loop_kernel_scale = float(loop_kernel_scale)
        self.graph = gtsam.NonlinearFactorGraph()
        self.initial = gtsam.Values()
        self.records: list[FactorRecord] = []
        self.n_nodes = 0

    @staticmethod
    def key(k: int) -> int:
        return gtsam.symbol("x", int(k))

    def add_node(self, initial_pose: np.ndarray) -> int:
        k = self.n_nodes
        self.initial.insert(self.key(k), _pose2(initial_pose))
        self.n_nodes += 1
        return k

    def _noise(self, cov: np.ndarray, robust: bool):
        cov = np.asarray(cov, dtype=float)
        if cov.shape != (3, 3) or not np.all(np.isfinite(cov)):
            raise ValueError(f"factor covariance must be a finite 3x3 matrix, got {cov}")
        if np.linalg.eigvalsh(0.5 * (cov + cov.T)).min() <= 0:
            raise ValueError(f"factor covariance must be positive definite, got eigenvalues "
                             f"{np.linalg.eigvalsh(cov)}")
        base = gtsam.noiseModel.Gaussian.Covariance(0.5 * (cov + cov.T))
        if robust and self.loop_kernel == "cauchy":
            return gtsam.noiseModel.Robust.Create(
                gtsam.noiseModel.mEstimator.Cauchy.Create(self.loop_kernel_scale), base)
        return base

    def make_factor(self, rec: FactorRecord):
        if rec.kind == "prior":
            return gtsam.PriorFactorPose2(self.key(rec.i), _pose2(rec.measured), self._noise(rec.covariance, False))
        return gtsam.BetweenFactorPose2(self.key(rec.i), self.key(rec.j), _pose2(rec.measured),
                                        self._noise(rec.covariance, rec.robust))

    def add(self, kind: str, i: int, j: int, measured: np.ndarray, covariance: np.ndarray) -> FactorRecord:
        """Add a factor; ``kind`` in KINDS. Factors of ``robust_kinds`` get the robust kernel."""
        if kind not in KINDS:
            raise ValueError(f"factor kind must be one of {KINDS}, got {kind!r}")
        for n in (i, j):
            if not 0 <= n < self.n_nodes:
                raise ValueError(f"factor {kind} refers to node {n}, but the graph has {self.n_nodes} nodes")
        rec = FactorRecord(kind, int(i), int(j), np.asarray(measured, dtype=float).copy(),
                           np.asarray(covariance, dtype=float).copy(), robust=(kind in self.robust_kinds))
        rec.index = int(self.graph.size())
        self.graph.add(self.make_factor(rec))
        self.records.append(rec)
        return rec

    def counts(self) -> dict[str, int]:
        return {k: sum(r.kind == k for r in self.records) for k in KINDS}

    def factor_weight(self, rec: FactorRecord, poses: np.ndarray) -> float:
        """Cauchy weight 1 / (1 + r^2 / c^2) of factor ``rec`` at ``poses`` (r: whitened residual)."""
        pi, pj = _pose2(poses[rec.i]), _pose2(poses[rec.j])
        err = gtsam.Pose2.Logmap(_pose2(rec.measured).between(pi.between(pj)))
        r2 = float(err @ np.linalg.solve(rec.covariance, err))
        return 1.0 / (1.0 + r2 / (self.loop_kernel_scale ** 2))

    def loop_weights(self, poses: np.ndarray) -> np.ndarray:
        """Robust weight of each loop factor at ``poses``: Cauchy w = 1 / (1 + (r/c)^2) on the whitened
        residual r (so 0.5 at r = c); for GNC / no kernel, the same expression with c = the kernel scale
        (what a Cauchy kernel would have made of the residual)."""
        return np.array([self.factor_weight(rec, poses) for rec in self.records if rec.kind == "loop"])

    def values_to_array(self, values: gtsam.Values) -> np.ndarray:
        return np.array([_arr(values.atPose2(self.key(k))) for k in range(self.n_nodes)])

    def optimize(self, max_iterations: int = 100, relative_error_tol: float = 1e-6,
                 initial: Optional[np.ndarray] = None) -> OptimizeResult:
        """Batch Levenberg-Marquardt (GNC-LM when the loop kernel is ``gnc``) from the initial values
        given to ``add_node`` or, if given, from ``initial`` (n_nodes, 3)."""
        if self.n_nodes == 0:
            raise ValueError("cannot optimise an empty graph")
        start = self.initial
        if initial is not None:
            initial = np.asarray(initial, dtype=float)
            if initial.shape != (self.n_nodes, 3) or not np.all(np.isfinite(initial)):
                raise ValueError(f"initial must be finite ({self.n_nodes}, 3), got shape {initial.shape}")
            start = gtsam.Values()
            for k in range(self.n_nodes):
                start.insert(self.key(k), _pose2(initial[k]))
        initial_error = float(self.graph.error(start))
        if self.loop_kernel == "gnc":
            lm = gtsam.LevenbergMarquardtParams()
            lm.setMaxIterations(max_iterations)
            lm.setRelativeErrorTol(relative_error_tol)
            params = gtsam.GncLMParams(lm)
            params.setLossType(gtsam.GncLossType.TLS)
            known = [r.index for r in self.records if not r.robust]     # loops and lines are weighed
            params.setKnownInliers(known)
            opt = gtsam.GncLMOptimizer(self.graph, start, params)
            values = opt.optimize()
            iterations = -1         # GNC runs several LM solves; it does not report a total
            gnc_weights = np.asarray(opt.getWeights())
            info = {"gnc_weights_loops": [float(gnc_weights[r.index]) for r in self.records
                                          if r.kind == "loop"]}
        else:
            params = gtsam.LevenbergMarquardtParams()
            params.setMaxIterations(max_iterations)
            params.setRelativeErrorTol(relative_error_tol)
            opt = gtsam.LevenbergMarquardtOptimizer(self.graph, start, params)
            values = opt.optimize()
            iterations = int(opt.iterations())
            info = {}
        poses = self.values_to_array(values)
        return OptimizeResult(poses, iterations, initial_error, float(self.graph.error(values)),
                              self.loop_weights(poses), info)


class Isam2Session:
    """Incremental optimisation: call ``add_node`` / ``add`` in time order, then ``step()`` per node."""

    def __init__(self, graph: PoseGraph, relinearize_threshold: float = 0.01) -> None:
        if graph.loop_kernel == "gnc":
            raise ValueError("GNC is a batch method: use loop_kernel cauchy with ISAM2 (online mode)")
        p = gtsam.ISAM2Params()
        p.setRelinearizeThreshold(relinearize_threshold)
        p.relinearizeSkip = 1
        self.isam = gtsam.ISAM2(p)
        self.pg = graph
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._sent_factors = 0
        self._sent_nodes = 0
        self.updates = 0
        self.estimate: Optional[gtsam.Values] = None

    def step(self, extra_updates: int = 0) -> np.ndarray:
        """Send the factors and nodes added since the last step; returns the current estimate (K, 3)."""
        pg = self.pg
        new_f = gtsam.NonlinearFactorGraph()
        for rec in pg.records[self._sent_factors:]:
            new_f.add(pg.make_factor(rec))
        new_v = gtsam.Values()
        for k in range(self._sent_nodes, pg.n_nodes):
            # New nodes start where the latest estimate and the initial relative pose put them.
            new_v.insert(pg.key(k), pg.initial.atPose2(pg.key(k)))
        self.isam.update(new_f, new_v)
        for _ in range(extra_updates):
            self.isam.update()
        self.updates += 1 + extra_updates
        self._sent_factors = len(pg.records)
        self._sent_nodes = pg.n_nodes
        self.estimate = self.isam.calculateEstimate()
        return pg.values_to_array(self.estimate)
