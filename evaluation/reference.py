"""A reference trajectory solved from a Kuemmerle relation file: diagnostics only, never an input to mapping.

The relations (``evaluation.relations``) give the relative pose between pairs of stamps. Every stamp that
appears in the file becomes a GTSAM ``Pose2`` node, every relation a ``BetweenFactorPose2`` with a small
isotropic sigma (``sigma_xy_m``, ``sigma_yaw_rad``; the relations are taken as equally good, so the
sigmas only set the scale), and Levenberg-Marquardt solves the graph from a spanning-tree initial guess.

Connected components: the relations need not connect every stamp (aces.relations has 13 components,
intel 4, fr079 1). Two ways, chosen by whether the log's odometry is given:

- with odometry: consecutive stamps (in time) that fall in different components are linked by the
  odometry between them (a *bridge*, covariance ``OdometryNoise()``'s default model), so the whole
  reference is one frame; the bridges are counted and their odometry path reported, since across a bridge
  the reference is only as good as that stretch of odometry. Between two nodes the reference follows the
  odometry (the motion from the earlier and from the later node, blended by time), so a query far from a
  relation stamp is still placed well;
- without: every component gets its own gauge (a prior on its earliest stamp) and only poses within one
  component can be compared (``comparable``); between nodes the reference is interpolated linearly.

Coverage: a query stamp is covered when it lies between two consecutive nodes that are linked (same
component, or bridged) and at most ``max_gap_s`` apart; other queries get NaN poses.

Frames: the relations' frame is the one the log's laser poses were corrected in; the Freiburg bags put the
laser at the base (intel, aces) or 4 cm ahead of it (fr079), which this module ignores.

Out-of-order odometry samples (intel's /odom has ~2600) are dropped before the odometry is used
(``despiked``: the graph back-end's ``graph.odometry.despike`` rule, ``despike_odometry``).

Time: a log's odometry may be stamped early or late against its laser (fr079's by 0.14 s, aces' by 0.08 s),
and a reference placed through it is then degrees off in turns. With ``align_time`` (the default) the
odometry's stamps are first moved by the offset under which its yaw over the short turning relations agrees
best with theirs (``odometry_time_offset``; fr079's placement p90 4.1 -> 1.7 deg).
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from typing import Optional

import gtsam
import numpy as np

from sonarslam.factors.odometry import OdometryNoise, path_increments
from sonarslam.pipeline.backends.graph.odometry_prep import despike_odometry
from sonarslam.factors.se2 import between, compose, interpolate_poses, inverse, wrap_angle

from .relations import Relations, relation_errors
from sonarslam.errors import SonarslamError


class ReferenceError(SonarslamError):
    """Relations or odometry a reference cannot be solved from, or a query it cannot answer."""


def despiked(odom_t: np.ndarray, odom_pose: np.ndarray, tol_m: float = 0.01, tol_rad: float = 0.02,
             rounds: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """The odometry without the samples that leave the path and come back (out of order in time).

    A sample is dropped when the path via it exceeds the direct path between its kept neighbours by more
    than ``tol_m``, or its heading change by more than ``tol_rad``; never two neighbours in one round; the
    first and last samples are kept. The same rule as the graph back-end's ``odometry_despike``.
    """
    t = np.asarray(odom_t, dtype=float)
    poses = np.asarray(odom_pose, dtype=float)
    keep = despike_odometry(poses, tol_m, tol_rad, rounds)
    return t[keep], poses[keep]


def _components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,) component label per node, labels 0, 1, ... in the time order of each component's first node."""
    parent = np.arange(n)

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for i, j in zip(a, b):
        ri, rj = find(int(i)), find(int(j))
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)
    roots = np.array([find(i) for i in range(n)])
    _, first, inv = np.unique(roots, return_index=True, return_inverse=True)
    order = np.argsort(np.argsort(first))     # nodes are sorted by time: rank components by first node
    return order[inv]


@dataclass(frozen=True)
class Reference:
    """The solved reference: node stamps (N,) increasing, poses (N, 3), relation component per node."""
    t: np.ndarray
    poses: np.ndarray
    component: np.ndarray
    bridged: bool                       # components chained by odometry bridges (one frame)
    source: str
    max_gap_s: float
    odom_t: Optional[np.ndarray] = None           # the (despiked) odometry used between nodes, if any
    odom_pose: Optional[np.ndarray] = None
    info: dict = field(default_factory=dict)

    @property
    def n_components(self) -> int:
        return int(self.component.max()) + 1 if len(self.component) else 0

    def _segments(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Index k of the node at or before each query (clipped to [0, N-2]) and the coverage mask."""
        k = np.clip(np.searchsorted(self.t, q, side="right") - 1, 0, len(self.t) - 2)
        t0, t1 = self.t[k], self.t[k + 1]
        linked = self.bridged | (self.component[k] == self.component[k + 1])
        ok = (q >= t0) & (q <= t1) & ((t1 - t0) <= self.max_gap_s) & linked
        # a query exactly on a node is covered whatever its neighbours are
        exact = np.isin(q, self.t)
        return k, ok | exact

    def covered(self, t_query: np.ndarray) -> np.ndarray:
        """(K,) bool: the reference can place these stamps (see the module docstring)."""
        q = np.asarray(t_query, dtype=float).reshape(-1)
        return self._segments(q)[1]

    def component_at(self, t_query: np.ndarray) -> np.ndarray:
        """(K,) component of the node nearest in time to each stamp (-1 where not covered)."""
        q = np.asarray(t_query, dtype=float).reshape(-1)
        k, ok = self._segments(q)
        near = np.where(np.abs(q - self.t[k]) <= np.abs(self.t[k + 1] - q), k, k + 1)
        return np.where(ok, self.component[near], -1)

    def poses_at(self, t_query: np.ndarray) -> np.ndarray:
        """(K, 3) reference poses at the stamps; NaN rows where not covered."""
        q = np.asarray(t_query, dtype=float).reshape(-1)
        k, ok = self._segments(q)
        out = np.full((len(q), 3), np.nan)
        if not ok.any():
            return out
        qk, kk = q[ok], k[ok]
        a, b = self.poses[kk], self.poses[kk + 1]
        ta, tb = self.t[kk], self.t[kk + 1]
        w = np.clip((qk - ta) / np.maximum(tb - ta, 1e-12), 0.0, 1.0)
        if self.odom_t is None:
            yaw = a[:, 2] + w * wrap_angle(b[:, 2] - a[:, 2])
            p = np.c_[a[:, :2] + w[:, None] * (b[:, :2] - a[:, :2]), wrap_angle(yaw)]
        else:
            oq = interpolate_poses(qk, self.odom_t, self.odom_pose)
            fa = compose(a, between(interpolate_poses(ta, self.odom_t, self.odom_pose), oq))
            fb = compose(b, between(interpolate_poses(tb, self.odom_t, self.odom_pose), oq))
            yaw = fa[:, 2] + w * wrap_angle(fb[:, 2] - fa[:, 2])
            p = np.c_[(1 - w)[:, None] * fa[:, :2] + w[:, None] * fb[:, :2], wrap_angle(yaw)]
        exact = np.searchsorted(self.t, qk)
        on = (exact < len(self.t)) & (self.t[np.minimum(exact, len(self.t) - 1)] == qk)
        p[on] = self.poses[exact[on]]
        out[ok] = p
        return out

    def comparable(self, t_a: np.ndarray, t_b: np.ndarray) -> np.ndarray:
        """(K,) bool: both stamps covered and in one frame (same component, or the reference is bridged)."""
        ca, cb = self.component_at(t_a), self.component_at(t_b)
        return (ca >= 0) & (cb >= 0) & (self.bridged | (ca == cb))

    def relative(self, t_a: np.ndarray, t_b: np.ndarray) -> np.ndarray:
        """(K, 3) the reference pose at t_b in the frame of the one at t_a; NaN where not comparable."""
        ta = np.asarray(t_a, dtype=float).reshape(-1)
        tb = np.asarray(t_b, dtype=float).reshape(-1)
        ok = self.comparable(ta, tb)
        out = np.full((len(ta), 3), np.nan)
        if ok.any():
            out[ok] = between(self.poses_at(ta[ok]), self.poses_at(tb[ok]))
        return out

    def path_at(self, t_query: np.ndarray) -> np.ndarray:
        """(K,) path length [m] along the reference nodes (linked steps only) up to each stamp."""
        q = np.asarray(t_query, dtype=float).reshape(-1)
        return np.interp(q, self.t, self._cum_path())

    def _cum_path(self) -> np.ndarray:
        step = np.hypot(*np.diff(self.poses[:, :2], axis=0).T)
        linked = self.bridged | (self.component[1:] == self.component[:-1])
        return np.r_[0.0, np.cumsum(np.where(linked, step, 0.0))]

    @property
    def path_length_m(self) -> float:
        return float(self._cum_path()[-1])


TIME_RELATION_MAX_S = 3.0      # relations used to time the odometry: at most this long ...
TIME_RELATION_MIN_TURN_RAD = 0.15   # ... and turning at least this much
TIME_MIN_RELATIONS = 20


def odometry_time_offset(rel: Relations, odom_t: np.ndarray, odom_pose: np.ndarray, max_s: float = 0.5,
                         step_s: float = 0.01) -> tuple[float, dict]:
    """The offset d [s] to add to the odometry's stamps so that its yaw change over each short turning
    relation (under ``TIME_RELATION_MAX_S``, turning at least ``TIME_RELATION_MIN_TURN_RAD``) matches the
    relation's: the d on a ``step_s`` grid over +-``max_s`` with the smallest median absolute difference
    (the odometry read at t1 - d and t2 - d). 0 with fewer than ``TIME_MIN_RELATIONS`` such relations."""
    ot, op = np.asarray(odom_t, dtype=float), np.asarray(odom_pose, dtype=float)
    m = ((rel.t2 - rel.t1 <= TIME_RELATION_MAX_S) & (np.abs(rel.motion[:, 2]) >= TIME_RELATION_MIN_TURN_RAD)
         & (rel.t1 - max_s >= ot[0]) & (rel.t2 + max_s <= ot[-1]))
    n = int(m.sum())
    if n < TIME_MIN_RELATIONS:
        return 0.0, {"offset_s": 0.0, "relations": n,
                     "reason": f"fewer than {TIME_MIN_RELATIONS} short turning relations"}
    k = int(round(max_s / step_s))
    grid = step_s * np.arange(-k, k + 1)
    yaw = np.unwrap(op[:, 2])
    t1, t2, want = rel.t1[m], rel.t2[m], rel.motion[m, 2]
    err = np.array([np.median(np.abs(wrap_angle(np.interp(t2 - d, ot, yaw) - np.interp(t1 - d, ot, yaw) - want)))
                    for d in grid])
    best = int(np.argmin(err))
    d = float(round(grid[best], 6))
    return d, {"offset_s": d, "relations": n, "yaw_median_deg_at_zero": float(np.degrees(err[k])),
               "yaw_median_deg_at_offset": float(np.degrees(err[best]))}


def solve_reference(rel: Relations, odom_t: Optional[np.ndarray] = None, odom_pose: Optional[np.ndarray] = None,
                    sigma_xy_m: float = 0.01, sigma_yaw_rad: float = 0.01, max_gap_s: float = 10.0,
                    despike: bool = True, align_time: bool = True) -> Reference:
    """Solve the pose graph of a relation file (see the module docstring); odometry (stamps (M,), poses
    (M, 3)) is optional and, when given, bridges the components and guides the interpolation."""
    t0 = time.perf_counter()
    if not (sigma_xy_m > 0 and sigma_yaw_rad > 0 and max_gap_s > 0):
        raise ReferenceError(f"{rel.source}: sigma_xy_m, sigma_yaw_rad and max_gap_s must be > 0")
    stamps, inv = np.unique(np.r_[rel.t1, rel.t2], return_inverse=True)
    n, k = len(stamps), len(rel)
    a, b = inv[:k], inv[k:]
    comp = _components(n, a, b)
    n_comp = int(comp.max()) + 1
    ot = op = None
    edges = [(int(i), int(j), rel.motion[r]) for r, (i, j) in enumerate(zip(a, b))]
    bridges: list[tuple[int, int, np.ndarray, float, float]] = []
    if odom_t is not None:
        ot, op, bridges, timing = _odometry_bridges(rel, stamps, comp, odom_t, odom_pose, despike, align_time)
    noise = OdometryNoise()
    graph = gtsam.NonlinearFactorGraph()
    rel_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_xy_m, sigma_xy_m, sigma_yaw_rad]))
    for i, j, m in edges:
        graph.add(gtsam.BetweenFactorPose2(i, j, gtsam.Pose2(*m), rel_noise))
    for i, j, m, d, r in bridges:
        graph.add(gtsam.BetweenFactorPose2(i, j, gtsam.Pose2(*m),
                                           gtsam.noiseModel.Gaussian.Covariance(noise.covariance(d, r))))
    roots = [0] if bridges or n_comp == 1 else [int(np.flatnonzero(comp == c)[0]) for c in range(n_comp)]
    prior_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-4, 1e-4, 1e-5]))
    for r in roots:
        graph.add(gtsam.PriorFactorPose2(r, gtsam.Pose2(0.0, 0.0, 0.0), prior_noise))
    init = _initial_guess(n, roots, edges + bridges)
    values = gtsam.Values()
    for i in range(n):
        values.insert(i, gtsam.Pose2(*init[i]))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(100)
    params.setRelativeErrorTol(1e-10)
    params.setAbsoluteErrorTol(1e-10)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    initial_error = float(graph.error(values))
    result = opt.optimize()
    poses = np.array([[result.atPose2(i).x(), result.atPose2(i).y(), result.atPose2(i).theta()]
                      for i in range(n)])
    solve_s = time.perf_counter() - t0
    sizes = np.bincount(comp)
    info = {
        "nodes": n, "relations": k, "components": n_comp,
        "component_sizes": sorted((int(s) for s in sizes), reverse=True),
        "bridges": len(bridges),
        "bridge_odometry_path_m": float(sum(d for *_, d, _ in bridges)),
        "bridge_max_gap_s": float(max((stamps[j] - stamps[i] for i, j, *_ in bridges), default=0.0)),
        "iterations": int(opt.iterations()),
        "initial_error": initial_error, "final_error": float(graph.error(result)),
        "solve_s": solve_s,
    }
    if odom_t is not None:
        info["odometry_time_offset"] = timing
    return Reference(stamps, poses, comp, bool(bridges) or n_comp == 1, rel.source, float(max_gap_s), ot, op,
                     info)


def _odometry_bridges(rel: Relations, stamps: np.ndarray, comp: np.ndarray, odom_t: np.ndarray,
                      odom_pose: np.ndarray, despike: bool, align_time: bool = True
                      ) -> tuple[np.ndarray, np.ndarray, list, dict]:
    """The odometry (checked, despiked if asked, its stamps moved by ``odometry_time_offset`` if asked), one
    bridge per pair of consecutive stamps in different components: (i, j, odometry motion, path length [m],
    summed |rotation| [rad]), and the offset's figures."""
    ot, op = np.asarray(odom_t, dtype=float).reshape(-1), np.asarray(odom_pose, dtype=float)
    if op.shape != (len(ot), 3) or len(ot) < 2:
        raise ReferenceError(f"{rel.source}: odometry must be (M,) stamps and (M, 3) poses, M >= 2; got "
                             f"{ot.shape} and {op.shape}")
    if np.any(np.diff(ot) <= 0):
        raise ReferenceError(f"{rel.source}: odometry stamps must strictly increase")
    if stamps[0] < ot[0] or stamps[-1] > ot[-1]:
        raise ReferenceError(f"{rel.source}: relation stamps [{stamps[0]:.3f}, {stamps[-1]:.3f}] are not "
                             f"inside the odometry's span [{ot[0]:.3f}, {ot[-1]:.3f}]")
    if despike:
        ot, op = despiked(ot, op)
    timing = {"offset_s": 0.0, "aligned": False}
    if align_time:
        d, timing = odometry_time_offset(rel, ot, op)
        timing["aligned"] = True
        ot = ot + d
    cum_d, cum_r = path_increments(op)
    at = interpolate_poses(stamps, ot, op)
    d_at, r_at = np.interp(stamps, ot, cum_d), np.interp(stamps, ot, cum_r)
    bridges = [(int(i), int(i + 1), between(at[i], at[i + 1]), float(d_at[i + 1] - d_at[i]),
                float(r_at[i + 1] - r_at[i])) for i in np.flatnonzero(comp[1:] != comp[:-1])]
    return ot, op, bridges, timing


def _initial_guess(n: int, roots: list[int], edges: list[tuple]) -> np.ndarray:
    """(n, 3) poses: breadth-first over the edges (i, j, motion, ...) from each root (at the origin)."""
    adj: list[list[tuple[int, np.ndarray]]] = [[] for _ in range(n)]
    for i, j, m, *_ in edges:
        adj[i].append((j, np.asarray(m, float)))
        adj[j].append((i, inverse(np.asarray(m, float))))
    init = np.full((n, 3), np.nan)
    for r in roots:
        init[r] = 0.0
        queue = deque([r])
        while queue:
            u = queue.popleft()
            for v, m in adj[u]:
                if np.isnan(init[v, 0]):
                    init[v] = compose(init[u], m)
                    queue.append(v)
    return init


def placement_check(ref: Reference) -> Optional[dict]:
    """How well the reference places a stamp between its nodes (where the anchors of a run fall): every
    other interior node left out and placed from the rest, as ``poses_at`` places any query (through the
    odometry when the reference has it, else on a straight line), against its solved pose. The gaps are
    doubled, so the figures are pessimistic. None with fewer than 3 nodes."""
    n = len(ref.t)
    if n < 3:
        return None
    out = np.zeros(n, dtype=bool)
    out[1:-1:2] = True
    rest = Reference(ref.t[~out], ref.poses[~out], ref.component[~out], ref.bridged, ref.source,
                     2.0 * ref.max_gap_s, ref.odom_t, ref.odom_pose)
    placed = rest.poses_at(ref.t[out])
    ok = np.isfinite(placed).all(axis=1)
    if not ok.any():
        return None
    d = between(ref.poses[out][ok], placed[ok])
    yaw = np.degrees(np.abs(wrap_angle(d[:, 2])))
    xy = np.hypot(d[:, 0], d[:, 1])
    gap = (ref.t[np.flatnonzero(out) + 1] - ref.t[np.flatnonzero(out) - 1])[ok]
    return {"through": "odometry" if ref.odom_t is not None else "straight lines", "nodes": int(ok.sum()),
            "gap_median_s": float(np.median(gap)), "yaw_median_deg": float(np.median(yaw)),
            "yaw_p90_deg": float(np.percentile(yaw, 90)), "xy_median_m": float(np.median(xy)),
            "xy_p90_m": float(np.percentile(xy, 90))}


def reference_summary(ref: Reference, rel: Relations) -> dict:
    """The figures that say how good the reference is: its own relation error (every relation stamp is a
    node, so the lookup is exact even across components), how well it places a stamp between its nodes
    (``placement_check``), path, solve time, components and bridges."""
    own = relation_errors(rel, ref.t, ref.poses).summary()
    return {**ref.info, "self_relation_error": own, "placement": placement_check(ref),
            "path_m": ref.path_length_m, "bridged": ref.bridged, "source": ref.source}


__all__ = ["Reference", "ReferenceError", "despiked", "odometry_time_offset", "placement_check", "reference_summary",
           "solve_reference"]
