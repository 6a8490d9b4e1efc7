"""A 2-D pose graph in GTSAM: anchors as Pose2 nodes, odometry / registration / loop factors.

Every factor is a ``BetweenFactorPose2`` with a full 3x3 covariance (GTSAM's Pose2 tangent order x, y,
yaw, perturbation on the right: see ``registration.to_between_covariance``). Loop closures and line
factors (``factors.lines``: walls taken to be the same wall) carry a robust kernel, Cauchy by default
(REFERENCE.md: Huber alone does not reject gross false loops), or none when the optimiser is GNC
(graduated non-convexity on those factors, the others known inliers).
Kinds (``KINDS``): prior, odometry, sequential (scan-to-map), line, loop, and sparse (an open-area
submap matched to the submap that holds the same isolated objects; robust in the graph back-end).
A prior holds the first node (GTSAM needs a gauge; without it the system is singular).

Odometry calibration (``factors.calibration``, optional): ``enable_calibration`` adds one calibration
Vector c = (heading drift [rad/m], distance scale, rotation scale) with its weak prior, and
``add_calibrated_odometry`` an odometry factor (kind ``odometry``) whose measurement is the segment's
odometry under c, so that c is estimated jointly with the poses (``OptimizeResult.calibration``).
Without ``enable_calibration`` nothing changes.

Two ways to optimise:
- ``optimize()``: batch Levenberg-Marquardt (or GNC-LM) over the whole graph;
- ``Isam2Session``: incremental, factors and nodes added in time order, one ISAM2 update per node.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Literal, Optional, Union

import gtsam
import numpy as np

from .calibration import (CALIBRATION_DIM, CalibrationPrior, OdometrySegments, calibrated_increments,
                          calibrated_odometry_factor, calibration_key, calibration_prior_factor,
                          concatenate_segments, fit_calibration_relative)
from .consistency import adjoint
from .se2 import between, inverse

KINDS = ("prior", "odometry", "sequential", "line", "loop", "sparse", "heading")


@dataclass
class FactorRecord:
    kind: str
    i: int                      # earlier node (or the node of a prior)
    j: int                      # later node (== i for a prior)
    measured: np.ndarray        # (3,) relative pose i_T_j
    covariance: np.ndarray      # (3, 3) in GTSAM's tangent space of the measurement
    robust: bool = False
    index: int = -1             # index in the gtsam.NonlinearFactorGraph
    segment: Optional[OdometrySegments] = None   # calibrated odometry: the segment (batch of one)


@dataclass
class OptimizeResult:
    """``initial_error``, ``final_error`` and ``loop_weights`` may be given as functions of no argument:
    they are then evaluated on first access (``optimize`` does so: the back-end's re-optimisations after
    every new loop read only the poses and the calibration, and the two costs alone were ~10 % of
    them; the functions evaluate the graph as it was when the result was made, so the numbers do not
    depend on when they are read)."""
    poses: np.ndarray                   # (K, 3) optimised node poses
    iterations: int
    _initial_error: Union[float, Callable[[], float]]
    _final_error: Union[float, Callable[[], float]]
    _loop_weights: Union[np.ndarray, Callable[[], np.ndarray]]   # (L,) robust weight of each loop factor
    info: dict = field(default_factory=dict)
    calibration: Optional[np.ndarray] = None   # (3,) optimised c when calibration is enabled

    @property
    def initial_error(self) -> float:
        if callable(self._initial_error):
            self._initial_error = self._initial_error()
        return self._initial_error

    @property
    def final_error(self) -> float:
        if callable(self._final_error):
            self._final_error = self._final_error()
        return self._final_error

    @property
    def loop_weights(self) -> np.ndarray:
        """(L,) robust weight of each loop factor at the solution, in [0, 1]: GNC's weight where GNC solved,
        else the Cauchy weight of its residual (``PoseGraph.loop_weights``)."""
        if callable(self._loop_weights):
            self._loop_weights = self._loop_weights()
        return self._loop_weights


def _gnc_params(lm: gtsam.LevenbergMarquardtParams, known_inliers: list[int]) -> gtsam.GncLMParams:
    """GNC with the truncated-least-squares loss over ``lm``; the factors ``known_inliers`` (indices into the
    graph GNC solves) are not weighed. The inlier threshold is GTSAM's default, 0.5 chi2(0.99, dof)."""
    params = gtsam.GncLMParams(lm)
    params.setLossType(gtsam.GncLossType.TLS)
    params.setKnownInliers(known_inliers)
    return params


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
        self._noise_models: dict[int, tuple] = {}   # id(record) -> (record, its noise model)
        self._factors: dict[int, tuple] = {}        # id(record) -> (record, its factor), uncalibrated ones
        self.records: list[FactorRecord] = []
        self.n_nodes = 0
        self.calibration_prior: Optional[CalibrationPrior] = None
        self.calibration_prior_index = -1       # index of the calibration prior in ``graph``

    @property
    def calibrated(self) -> bool:
        return self.calibration_prior is not None

    @staticmethod
    def calibration_key() -> int:
        return calibration_key(0)

    def enable_calibration(self, prior: CalibrationPrior = CalibrationPrior(),
                           initial: Optional[np.ndarray] = None) -> int:
        """Add the calibration variable (initial value ``initial`` (3,), default zero) and its zero-mean
        prior ``prior``; returns its key. Once per graph."""
        if self.calibrated:
            raise ValueError("calibration is already enabled on this graph")
        c0 = np.zeros(CALIBRATION_DIM) if initial is None else np.asarray(initial, dtype=float).reshape(-1)
        if c0.shape != (CALIBRATION_DIM,) or not np.all(np.isfinite(c0)):
            raise ValueError(f"initial calibration must be {CALIBRATION_DIM} finite numbers, got {c0}")
        self.calibration_prior = prior
        self.initial.insert(self.calibration_key(), c0)
        self.calibration_prior_index = int(self.graph.size())
        self.graph.add(self.calibration_prior_factor())
        return self.calibration_key()

    def calibration_prior_factor(self):
        return calibration_prior_factor(self.calibration_key(), self.calibration_prior)

    def add_calibrated_odometry(self, i: int, j: int, segment: OdometrySegments,
                                covariance: np.ndarray, _noise_model=None) -> FactorRecord:
        """An ``odometry`` factor between nodes i and j whose measurement is ``segment`` (a batch of one,
        ``segments[k]``) under the calibration variable; ``measured`` holds the raw increment.
        (``_noise_model``: ``copy``'s, the source record's model where it is the same.)"""
        if not self.calibrated:
            raise ValueError("add_calibrated_odometry needs enable_calibration() first")
        if len(segment) != 1:
            raise ValueError(f"add_calibrated_odometry takes one segment, got {len(segment)}")
        for n in (i, j):
            if not 0 <= n < self.n_nodes:
                raise ValueError(f"factor odometry refers to node {n}, but the graph has {self.n_nodes} nodes")
        rec = FactorRecord("odometry", int(i), int(j), segment.z[0].copy(),
                           np.asarray(covariance, dtype=float).copy(), robust=("odometry" in self.robust_kinds),
                           segment=segment)
        rec.index = int(self.graph.size())
        if _noise_model is not None:
            self._noise_models[id(rec)] = (rec, _noise_model)
        self.graph.add(self.make_factor(rec))
        self.records.append(rec)
        return rec

    def measured_at(self, rec: FactorRecord, calibration: Optional[np.ndarray]) -> np.ndarray:
        """The relative pose (3,) factor ``rec`` measures: for a calibrated odometry factor, its segment
        under ``calibration`` (yaw wrapped), else ``rec.measured`` (e.g. for a g2o export)."""
        if rec.segment is None or calibration is None:
            return rec.measured.copy()
        z = calibrated_increments(rec.segment, calibration)[0]
        z[2] = (z[2] + np.pi) % (2 * np.pi) - np.pi
        return z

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

    def _record_noise(self, rec: FactorRecord):
        """``_noise`` of a record, made once per record: a fixed-calibration graph is rebuilt at every
        re-optimisation round, and the noise models (immutable in GTSAM) do not change with it."""
        hit = self._noise_models.get(id(rec))
        if hit is None or hit[0] is not rec:
            hit = self._noise_models[id(rec)] = (rec, self._noise(rec.covariance, rec.robust))
        return hit[1]

    def make_factor(self, rec: FactorRecord):
        if rec.segment is not None:
            return calibrated_odometry_factor(self.key(rec.i), self.key(rec.j), self.calibration_key(),
                                              rec.segment, rec.covariance,
                                              noise_model=self._record_noise(rec))
        if rec.kind in ("prior", "heading"):
            return gtsam.PriorFactorPose2(self.key(rec.i), _pose2(rec.measured), self._record_noise(rec))
        return gtsam.BetweenFactorPose2(self.key(rec.i), self.key(rec.j), _pose2(rec.measured),
                                        self._record_noise(rec))

    def add(self, kind: str, i: int, j: int, measured: np.ndarray, covariance: np.ndarray,
            _noise_model=None) -> FactorRecord:
        """Add a factor; ``kind`` in KINDS. Factors of ``robust_kinds`` get the robust kernel.
        (``_noise_model``: ``copy``'s, the source record's model where it is the same.)"""
        if kind not in KINDS:
            raise ValueError(f"factor kind must be one of {KINDS}, got {kind!r}")
        for n in (i, j):
            if not 0 <= n < self.n_nodes:
                raise ValueError(f"factor {kind} refers to node {n}, but the graph has {self.n_nodes} nodes")
        rec = FactorRecord(kind, int(i), int(j), np.asarray(measured, dtype=float).copy(),
                           np.asarray(covariance, dtype=float).copy(), robust=(kind in self.robust_kinds))
        rec.index = int(self.graph.size())
        if _noise_model is not None:
            self._noise_models[id(rec)] = (rec, _noise_model)
        self.graph.add(self.make_factor(rec))
        self.records.append(rec)
        return rec

    def copy(self, loop_kernel: Optional[str] = None, poses: Optional[np.ndarray] = None,
             calibration: Optional[np.ndarray] = None, keep: Optional[Callable[[FactorRecord], bool]] = None
             ) -> tuple["PoseGraph", dict[int, FactorRecord]]:
        """A new graph with this one's nodes (starting at ``poses`` (n_nodes, 3), default their initial values;
        the calibration at ``calibration``, default its initial value) and the factors for which ``keep`` holds
        (default all, in order), under ``loop_kernel`` (default this one's). Returns it and {id(record of
        this graph): its record in the new one}."""
        pg = PoseGraph(loop_kernel or self.loop_kernel, self.loop_kernel_scale, self.robust_kinds)
        if self.calibrated:
            c0 = self.initial.atVector(self.calibration_key()) if calibration is None else calibration
            pg.enable_calibration(self.calibration_prior, initial=c0)
        poses = self.values_to_array(self.initial) if poses is None else np.asarray(poses, dtype=float)
        for p in poses[: self.n_nodes]:
            pg.add_node(p)
        moved: dict[int, FactorRecord] = {}
        same_kernel = (pg.loop_kernel == "cauchy") == (self.loop_kernel == "cauchy")
        for r in self.records:
            if keep is None or keep(r):
                # a noise model depends on the covariance and, for a robust factor, on the kernel: where
                # those are this graph's, its model (immutable) serves the copy too
                model = self._record_noise(r) if (same_kernel or not r.robust) else None
                moved[id(r)] = (pg.add_calibrated_odometry(r.i, r.j, r.segment, r.covariance, _noise_model=model)
                                if r.segment is not None
                                else pg.add(r.kind, r.i, r.j, r.measured, r.covariance, _noise_model=model))
        return pg, moved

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
        return self._weights([rec for rec in self.records if rec.kind == "loop"], poses)

    def values_to_array(self, values: gtsam.Values) -> np.ndarray:
        """(n_nodes, 3) node poses [x, y, theta] of ``values``: GTSAM's extractPose2 (the same x(), y(),
        theta() in key order, i.e. node order, in one call: 0.04 ms for 300 nodes against 1.4 ms) when
        ``values`` holds the nodes and at most the calibration, else node by node."""
        extra = 1 if (self.calibrated and values.exists(self.calibration_key())) else 0
        if self.n_nodes and values.size() == self.n_nodes + extra and self._node_keys_only_but_calibration(values):
            arr = np.asarray(gtsam.utilities.extractPose2(values), dtype=float)
            if arr.shape == (self.n_nodes, 3):
                return arr
        return np.array([_arr(values.atPose2(self.key(k))) for k in range(self.n_nodes)])

    def _node_keys_only_but_calibration(self, values: gtsam.Values) -> bool:
        lo, hi = self.key(0), self.key(self.n_nodes - 1)
        cal = self.calibration_key() if self.calibrated else None
        return all(lo <= k <= hi or k == cal for k in values.keys())

    def calibration_from(self, values: gtsam.Values) -> Optional[np.ndarray]:
        """The calibration (3,) in ``values``, or None when calibration is not enabled."""
        return np.asarray(values.atVector(self.calibration_key()), dtype=float).copy() if self.calibrated else None

    def optimize(self, max_iterations: int = 100, relative_error_tol: float = 1e-6,
                 initial: Optional[np.ndarray] = None,
                 initial_calibration: Optional[np.ndarray] = None,
                 calibration_solver: Literal["joint", "alternating", "reduced"] = "reduced",
                 max_calibration_rounds: int = 20, calibration_tol: float = 1e-3) -> OptimizeResult:
        """Batch Levenberg-Marquardt (GNC-LM when the loop kernel is ``gnc``) from the initial values
        given to ``add_node`` or, if given, from ``initial`` (n_nodes, 3) (and ``initial_calibration``
        (3,) when calibration is enabled; default: the value given to ``enable_calibration``).

        With calibration, ``calibration_solver``: ``joint`` optimises poses and calibration together
        (calibrated odometry factors, Python callbacks); ``alternating`` repeats an LM over the poses with
        the calibration fixed (plain C++ between factors) and ``fit_calibration_relative`` from the solved
        poses (held fixed), until the calibration moves less than ``calibration_tol`` prior sigmas or
        ``max_calibration_rounds``: the same optimum, cheaper per round, but linear convergence (poses and
        calibration are strongly coupled); ``reduced``: the same pose solve, then one Gauss-Newton step of
        the joint graph linearised at the solved poses, of which the calibration part is kept (at a pose
        optimum it is the Newton step of the cost reduced to the calibration, the poses' response
        included; a step that raises the cost is halved), rounds as ``alternating``. The default: on the
        300-node benchmark a warm re-optimisation costs 1.5x the plain graph's, against 9x for ``joint``
        (benchmarks/bench_calibration.py). Ignored by GNC (see ``_gnc_calibrated``)."""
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
            if self.calibrated:
                start.insert(self.calibration_key(), self.initial.atVector(self.calibration_key()))
        if initial_calibration is not None:
            if not self.calibrated:
                raise ValueError("initial_calibration given but calibration is not enabled")
            start = gtsam.Values(start)
            start.update(self.calibration_key(), np.asarray(initial_calibration, dtype=float).reshape(-1))
        initial_error = self._error_later(start if start is not self.initial else gtsam.Values(start))
        if calibration_solver not in ("joint", "alternating", "reduced"):
            raise ValueError(f"calibration_solver must be joint, alternating or reduced, got {calibration_solver!r}")
        if self.loop_kernel == "gnc" and self.calibrated:
            values, info = self._gnc_calibrated(start, max_iterations, relative_error_tol, max_calibration_rounds,
                                                calibration_tol)
            iterations = -1
        elif self.calibrated and calibration_solver != "joint":
            values, iterations, info = self._alternating(start, max_iterations, relative_error_tol,
                                                         max_calibration_rounds, calibration_tol,
                                                         reduced=(calibration_solver == "reduced"))
        elif self.loop_kernel == "gnc":
            lm = gtsam.LevenbergMarquardtParams()
            lm.setMaxIterations(max_iterations)
            lm.setRelativeErrorTol(relative_error_tol)
            known = [r.index for r in self.records if not r.robust]     # loops and lines are weighed
            opt = gtsam.GncLMOptimizer(self.graph, start, _gnc_params(lm, known))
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
        loops = [rec for rec in self.records if rec.kind == "loop"]
        at = poses.copy()
        gnc = info.get("gnc_weights_loops")       # GNC's own decision where it ran, else the Cauchy weight
        weights = np.asarray(gnc, dtype=float) if gnc is not None else (lambda: self._weights(loops, at))
        return OptimizeResult(poses, iterations, initial_error, self._error_later(values), weights, info,
                              self.calibration_from(values))

    def _error_later(self, values: gtsam.Values) -> Callable[[], float]:
        """``float(graph.error(values))`` of the graph as it is now, evaluated when called (factors added
        in between are left out: the first ones are summed in the same order, so the same number)."""
        graph, n = self.graph, int(self.graph.size())

        def error() -> float:
            if int(graph.size()) == n:
                return float(graph.error(values))
            sub = gtsam.NonlinearFactorGraph()
            for k in range(n):
                sub.add(graph.at(k))
            return float(sub.error(values))
        return error

    def _weights(self, loops: list, poses: np.ndarray) -> np.ndarray:
        return np.array([self.factor_weight(rec, poses) for rec in loops])

    def optimize_growing(self, first_nodes: int = 20, growth: float = 2.0, **optimize_kwargs) -> OptimizeResult:
        """``optimize`` from a start that a drifting odometry cannot spoil: solve the graph of the first
        ``first_nodes`` nodes (the factors among them), then of ``growth`` times as many, and so on, each
        stage started from the last one's poses and calibration with the new nodes chained by their
        odometry factors (under that calibration), the last stage the whole graph. Costs at most about
        1 / (1 - 1 / growth) times the last stage.

        Why: a cold solve from raw odometry that drifts 3 deg/m falls into a local minimum once the
        drift between revisits is large (benchmarks/bench_calibration.py: from 61 nodes on, ATE 5.1-5.7 m);
        the first nodes' loops fix the calibration while the drift is still small, and the chaining
        carries it to the next nodes. ``optimize_kwargs`` go to every stage's ``optimize`` (not
        ``initial`` / ``initial_calibration``, which the stages set). ``info["growing_stages"]``: the node
        count of each stage; ``info["growing_iterations"]``: LM iterations over all stages (``iterations``
        is the last stage's)."""
        if first_nodes < 2 or growth <= 1.0:
            raise ValueError(f"first_nodes must be >= 2 and growth > 1, got {first_nodes}, {growth}")
        for k in ("initial", "initial_calibration"):
            if k in optimize_kwargs:
                raise ValueError(f"optimize_growing sets {k} itself")
        if self.n_nodes == 0:
            raise ValueError("cannot optimise an empty graph")
        init = self.values_to_array(self.initial)
        c = self.calibration_from(self.initial)
        chain = {r.j: r for r in self.records if r.kind == "odometry" and r.j == r.i + 1}
        est = init[:1].copy()
        stages: list[int] = []
        iterations = 0
        n = min(int(first_nodes), self.n_nodes)
        while True:
            # extend the estimate to n nodes along the odometry (calibrated by the current c)
            for k in range(len(est), n):
                rec = chain.get(k)
                step = (self.measured_at(rec, c) if rec is not None
                        else _arr(_pose2(init[k - 1]).between(_pose2(init[k]))))
                est = np.vstack([est, _arr(_pose2(est[k - 1]).compose(_pose2(step)))])
            if n == self.n_nodes:
                res = self.optimize(initial=est, initial_calibration=c, **optimize_kwargs)
                stages.append(n)
                res.info["growing_stages"] = stages
                res.info["growing_iterations"] = iterations + max(res.iterations, 0)
                return res
            sub = self._subgraph(n)
            r = sub.optimize(initial=est, initial_calibration=c, **optimize_kwargs)
            stages.append(n)
            iterations += max(r.iterations, 0)
            est, c = r.poses, r.calibration
            n = min(self.n_nodes, max(n + 1, int(np.ceil(n * growth))))

    def _subgraph(self, n: int) -> "PoseGraph":
        """A graph of nodes 0..n-1 and the factors among them (same kernel, kinds and calibration prior)."""
        sub = PoseGraph(self.loop_kernel, self.loop_kernel_scale, self.robust_kinds)
        init = self.values_to_array(self.initial)
        for k in range(n):
            sub.add_node(init[k])
        if self.calibrated:
            sub.enable_calibration(self.calibration_prior, self.calibration_from(self.initial))
        for rec in self.records:
            if max(rec.i, rec.j) < n:
                if rec.segment is not None:
                    sub.add_calibrated_odometry(rec.i, rec.j, rec.segment, rec.covariance)
                else:
                    sub.add(rec.kind, rec.i, rec.j, rec.measured, rec.covariance)
        return sub

    def optimize_calibration_fixed(self, c: np.ndarray, initial: np.ndarray, max_iterations: int = 100,
                                   relative_error_tol: float = 1e-6) -> tuple[np.ndarray, int, float]:
        """Levenberg-Marquardt (GNC-LM with the GNC kernel) over the poses alone from ``initial``
        (n_nodes, 3), the calibration held at ``c`` (3,): (poses, iterations (-1 for GNC), final error of
        that graph)."""
        fixed = self._fixed_calibration_graph(np.asarray(c, dtype=float))
        start = gtsam.Values()
        for k, p in enumerate(np.asarray(initial, dtype=float)):
            start.insert(self.key(k), _pose2(p))
        lm = gtsam.LevenbergMarquardtParams()
        lm.setMaxIterations(max_iterations)
        lm.setRelativeErrorTol(relative_error_tol)
        if self.loop_kernel == "gnc":
            known = [n for n, r in enumerate(self.records) if not r.robust]
            values = gtsam.GncLMOptimizer(fixed, start, _gnc_params(lm, known)).optimize()
            return self.values_to_array(values), -1, float(fixed.error(values))
        opt = gtsam.LevenbergMarquardtOptimizer(fixed, start, lm)
        values = opt.optimize()
        return self.values_to_array(values), int(opt.iterations()), float(fixed.error(values))

    def _fixed_calibration_graph(self, c: np.ndarray, segments: Optional[OdometrySegments] = None
                                 ) -> gtsam.NonlinearFactorGraph:
        """The factors of ``records`` (same order) with every calibrated odometry factor replaced by a
        BetweenFactorPose2 of its segment under calibration ``c``. ``segments``: the calibrated records'
        segments concatenated in record order, if the caller has them (``_alternating`` does).

        The measurements of all calibrated records come from one ``calibrated_increments`` call over the
        concatenated segments: row for row the same numbers as ``measured_at`` of each record (the same
        elementwise products and one row sum each; tests/test_pose_graph.py checks it bit for bit), for
        one call instead of one per record (a K = 1 call cost about 30 us of numpy overhead, times ~300
        records, times every round of every re-optimisation)."""
        cal = [rec for rec in self.records if rec.segment is not None]
        z = None
        if cal and c is not None:
            segs = segments if segments is not None else concatenate_segments([r.segment for r in cal])
            z = calibrated_increments(segs, c)
            z[:, 2] = (z[:, 2] + np.pi) % (2 * np.pi) - np.pi
        fixed = gtsam.NonlinearFactorGraph()
        n = 0
        for rec in self.records:
            if rec.segment is not None:
                m = rec.measured if z is None else z[n]
                n += 1
                fixed.add(gtsam.BetweenFactorPose2(self.key(rec.i), self.key(rec.j),
                                                   gtsam.Pose2(float(m[0]), float(m[1]), float(m[2])),
                                                   self._record_noise(rec)))
            else:
                fixed.add(self._record_factor(rec))
        return fixed

    def _record_factor(self, rec: FactorRecord):
        """``make_factor`` of a record without a calibrated segment, made once per record (GTSAM factors
        are immutable; the fixed-calibration graph shares them)."""
        hit = self._factors.get(id(rec))
        if hit is None or hit[0] is not rec:
            hit = self._factors[id(rec)] = (rec, self.make_factor(rec))
        return hit[1]

    def _poses_only(self, values: gtsam.Values) -> gtsam.Values:
        """The node poses of ``values``: a copy without the calibration variable when that leaves exactly
        the nodes (one C++ copy instead of a Python loop over them), else the nodes copied one by one."""
        out = gtsam.Values(values)
        if self.calibrated and out.exists(self.calibration_key()):
            out.erase(self.calibration_key())
        if out.size() == self.n_nodes and self._node_keys_only(out):
            return out
        out = gtsam.Values()
        for k in range(self.n_nodes):
            out.insert(self.key(k), values.atPose2(self.key(k)))
        return out

    def _node_keys_only(self, values: gtsam.Values) -> bool:
        """Whether every key of ``values`` is a node key x0..x(n-1) (with ``size() == n_nodes``: all of them)."""
        lo, hi = self.key(0), self.key(self.n_nodes - 1)
        return all(lo <= k <= hi for k in values.keys())

    def _alternating(self, start: gtsam.Values, max_iterations: int, relative_error_tol: float,
                     max_rounds: int, tol: float, reduced: bool) -> tuple[gtsam.Values, int, dict]:
        lm = gtsam.LevenbergMarquardtParams()
        lm.setMaxIterations(max_iterations)
        lm.setRelativeErrorTol(relative_error_tol)
        cal_rows = [n for n, r in enumerate(self.records) if r.segment is not None]   # rows of ``fixed`` too
        cal_recs = [self.records[n] for n in cal_rows]
        segs = concatenate_segments([r.segment for r in cal_recs]) if cal_recs else None
        covs = np.array([r.covariance for r in cal_recs])
        sig = self.calibration_prior.sigmas()
        c = np.asarray(start.atVector(self.calibration_key()), dtype=float)
        poses = self._poses_only(start)
        iterations, rounds, moved, backtracks = 0, 0, np.inf, 0
        # The cost of the joint graph is read only to compare a reduced round with the last accepted one:
        # it is evaluated when a later round asks for it (``joint_acc``: where it was accepted), so a call
        # that ends after its first round, or the alternating solver, never evaluates it.
        c_acc, f_acc, poses_acc, joint_acc = None, np.inf, None, None
        while rounds < max(1, max_rounds):
            fixed = self._fixed_calibration_graph(c, segs)
            opt = gtsam.LevenbergMarquardtOptimizer(fixed, poses, lm)
            poses = opt.optimize()
            iterations += int(opt.iterations())
            rounds += 1
            if segs is None:
                break
            joint = (fixed, poses, c)
            f = None
            if reduced and c_acc is not None:
                if f_acc is None:
                    f_acc = self._joint_error(*joint_acc)
                f = self._joint_error(*joint)
            if f is not None and f > f_acc * (1.0 + 1e-9):
                # The Gauss-Newton step raised the cost (poses re-solved): halve it from the last accepted c.
                backtracks += 1
                c = c_acc + 0.5 * (c - c_acc)
                poses = poses_acc
                moved = float(np.max(np.abs(c - c_acc) / sig))
                if moved < tol:
                    c = c_acc
                    break
                continue
            c_acc, f_acc, poses_acc, joint_acc = c, f, poses, joint
            if reduced:
                c_new = c + self._reduced_calibration_step(fixed, poses, c, segs, cal_rows)
            else:
                arr = self.values_to_array(poses)
                rel = np.array([_arr(_pose2(arr[r.i]).between(_pose2(arr[r.j]))) for r in cal_recs])
                c_new, _ = fit_calibration_relative(rel, segs, covs, self.calibration_prior, c0=c)
            moved = float(np.max(np.abs(c_new - c) / sig))
            c = c_new
            if moved < tol:
                break
        # (the poses are those solved at the calibration before the last fit, which moved < tol sigmas)
        values = gtsam.Values(poses)
        values.insert(self.calibration_key(), c)
        return values, iterations, {"calibration_rounds": rounds, "calibration_last_step_sigmas": moved,
                                    "calibration_backtracks": backtracks}

    def _joint_error(self, fixed: gtsam.NonlinearFactorGraph, poses: gtsam.Values, c: np.ndarray) -> float:
        """The joint graph's cost at (``poses``, ``c``) from ``fixed``, the graph of this calibration
        (``_fixed_calibration_graph(c)``): a calibrated factor's error at c is its between factor's, so the
        same sum without the Python callbacks, plus the calibration prior's."""
        cv = gtsam.Values()
        cv.insert(self.calibration_key(), np.asarray(c, dtype=float))
        return float(fixed.error(poses)) + float(self.calibration_prior_factor().error(cv))

    def _reduced_calibration_step(self, fixed: gtsam.NonlinearFactorGraph, poses: gtsam.Values, c: np.ndarray,
                                  segs: OdometrySegments, cal_rows: list[int]) -> np.ndarray:
        """The calibration part (3,) of the Gauss-Newton step of the joint graph linearised at (``poses``,
        ``c``): ``graph.linearize(joint).optimize()``'s, without the calibrated factors' Python callbacks.

        ``fixed`` (the graph of calibration ``c``, calibrated records at ``cal_rows``) is linearised in C++;
        a calibrated factor's pose columns and right-hand side are its between factor's, and its
        calibration columns follow from them: the error Log(Z^-1 X_i^-1 X_j) has d/dZ = -H_j Ad(E^-1)
        (E the error pose, H_j the whitened d/dX_j, Pose2.between's d/dX_j being the identity), times
        dZ/dc as a right perturbation (``calibrated_increments``' Jacobian rotated into Z's frame), all
        segments at once. tests/test_pose_graph_lazy_cost.py checks it against the callbacks' step."""
        lin = fixed.linearize(poses)
        arr = self.values_to_array(poses)
        recs = [self.records[n] for n in cal_rows]
        zc, J = calibrated_increments(segs, c, jacobian=True)
        ii = np.array([r.i for r in recs])
        jj = np.array([r.j for r in recs])
        E = between(zc, between(arr[ii], arr[jj]))              # Z^-1 X_i^-1 X_j
        Ei = inverse(E)
        ad = adjoint(Ei)                                         # Pose2.AdjointMap of E^-1
        cph, sph = np.cos(zc[:, 2]), np.sin(zc[:, 2])
        jz = np.empty_like(J)
        jz[:, 0, :] = cph[:, None] * J[:, 0, :] + sph[:, None] * J[:, 1, :]
        jz[:, 1, :] = -sph[:, None] * J[:, 0, :] + cph[:, None] * J[:, 1, :]
        jz[:, 2, :] = J[:, 2, :]
        adjz = np.einsum("kab,kbc->kac", ad, jz)
        unit = gtsam.noiseModel.Unit.Create(3)
        kc = self.calibration_key()
        out = gtsam.GaussianFactorGraph()
        cal_at = dict(zip(cal_rows, range(len(cal_rows))))
        for n in range(int(lin.size())):
            f = lin.at(n)
            m = cal_at.get(n)
            if m is None:
                out.push_back(f)
                continue
            A, b = f.jacobian()
            ki, kj = f.keys()
            a_i, a_j = A[:, :3], A[:, 3:]
            out.push_back(gtsam.JacobianFactor(ki, np.ascontiguousarray(a_i), kj, np.ascontiguousarray(a_j),
                                               kc, -a_j @ adjz[m], b, unit))
        cv = gtsam.Values()
        cv.insert(kc, np.asarray(c, dtype=float))
        out.push_back(self.calibration_prior_factor().linearize(cv))
        return np.asarray(out.optimize().at(kc), dtype=float)

    def _gnc_calibrated(self, start: gtsam.Values, max_iterations: int, relative_error_tol: float,
                        rounds_cal: int, tol_cal: float, rounds: int = 2) -> tuple[gtsam.Values, dict]:
        """GNC with calibration. GTSAM's GNC clones factors and a Python CustomFactor cannot be cloned, so:
        (0) the graph with a Cauchy kernel (scale ``loop_kernel_scale``) on the robust factors, poses and
        calibration solved by the reduced solver (``_alternating``), estimates the calibration (held at its
        initial value, GNC would see every loop of a drifting odometry as an outlier: measured, 3 deg/m on
        the test course rejects all of them); then ``rounds`` times: GNC-TLS over the graph with the
        calibration held fixed (calibrated odometry as plain between factors of their segments under it),
        and the reduced solver over the factors GNC kept (robust ones of weight >= 0.5), which re-estimates
        the calibration (the reduced solver instead of a joint Levenberg-Marquardt, which evaluates the
        calibrated factors' Python callbacks at every iteration: docs/experiments.md, 2026-12-22 night).
        ``rounds_cal``, ``tol_cal``: the reduced solver's rounds and tolerance (``optimize``'s
        ``max_calibration_rounds``, ``calibration_tol``)."""
        lm = gtsam.LevenbergMarquardtParams()
        lm.setMaxIterations(max_iterations)
        lm.setRelativeErrorTol(relative_error_tol)
        cauchy, _ = self.copy("cauchy")
        values, _, _ = cauchy._alternating(start, max_iterations, relative_error_tol, rounds_cal, tol_cal, reduced=True)
        known = [n for n, r in enumerate(self.records) if not r.robust]
        weights = np.ones(len(self.records))
        for _ in range(rounds):
            c = values.atVector(self.calibration_key())
            fixed = self._fixed_calibration_graph(c)
            poses = self._poses_only(values)
            opt = gtsam.GncLMOptimizer(fixed, poses, _gnc_params(lm, known))
            solved = opt.optimize()
            weights = np.asarray(opt.getWeights())
            kept, _ = self.copy("none", keep=lambda r, w=dict(zip(map(id, self.records), weights)):
                                not r.robust or w[id(r)] >= 0.5)
            solved.insert(self.calibration_key(), c)
            values, _, _ = kept._alternating(solved, max_iterations, relative_error_tol, rounds_cal, tol_cal,
                                             reduced=True)
        info = {"gnc_weights_loops": [float(weights[n]) for n, r in enumerate(self.records) if r.kind == "loop"],
                "gnc_calibration_rounds": rounds}
        return values, info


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
        self._sent_calibration = False

    def step(self, extra_updates: int = 0) -> np.ndarray:
        """Send the factors and nodes added since the last step; returns the current estimate (K, 3)."""
        pg = self.pg
        new_f = gtsam.NonlinearFactorGraph()
        new_v = gtsam.Values()
        if pg.calibrated and not self._sent_calibration:
            new_f.add(pg.calibration_prior_factor())
            new_v.insert(pg.calibration_key(), pg.initial.atVector(pg.calibration_key()))
            self._sent_calibration = True
        for rec in pg.records[self._sent_factors:]:
            new_f.add(pg.make_factor(rec))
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

    @property
    def calibration(self) -> Optional[np.ndarray]:
        """The current calibration estimate (3,), or None (not enabled, or no step yet)."""
        return None if self.estimate is None else self.pg.calibration_from(self.estimate)
