"""Loop closure front-end: the newest few metres of submaps searched against every finished submap in reach.

For each new submap k (``LoopSearch.candidates``):

1. Query: the occupied points of the submaps of the last ``loops.query_distance_m`` of path, in k's
   anchor frame (a single 2.5 m sonar submap holds too little structure to be told from a look-alike).
2. Window: the uncertainty of k relative to the candidate, as the odometry covariance propagated along
   the chain of anchors since the last tie-down (the candidate itself, or the latest node whose loop the
   optimiser kept), ``loops.window_sigmas`` sigmas, clipped to ``loops.min_window_*`` /
   ``loops.max_window_*``. Nothing per log: the window follows the odometry noise model.
3. Targets: every submap at least ``loops.min_separation_m`` of path older whose estimate lies within the
   window plus ``loops.search_radius_m`` of k's; each one's points, with those of its neighbours within
   ``loops.target_span_m`` of path, go into a max-filtered multi-resolution grid stack built once per
   submap (``factors.branch_bound``), searched by branch and bound at ``loops.grid_cell_m``; a lattice
   optimum below ``loops.min_score`` is no candidate.
4. The best-scoring target's optimum is refined by the correlative matcher at the map's cell size
   (score-surface covariance) and accepted if ``loops.min_inlier_fraction`` of the query points that land
   on the target's known area lie within ``matching.inlier_distance_m`` of its points.

Which candidates enter the graph is decided in the builder (consistency with the odometry chain and with
the other loops).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Optional

import numpy as np
from scipy.spatial import cKDTree

from sonarslam.factors.branch_bound import GridStack, build_grid_stack, match_branch_bound, refine_match
from sonarslam.factors.consistency import OdometryChain
from sonarslam.factors.odometry import OdometryNoise
from sonarslam.factors.registration import MatchParams, to_between_covariance, transform_points

from sonarslam.factors.se2 import between
from .local_map import local_map
from .matching import inflated, overlap_inliers
from .submaps import Submap


@dataclass
class LoopCandidate:
    i: int                    # the old submap (target)
    k: int                    # the new submap (query)
    z: np.ndarray             # (3,) i_T_k measured
    cov: np.ndarray           # (3, 3) its covariance (GTSAM's tangent space of the measurement)
    score: float              # branch-and-bound lattice score in [0, 1]
    inlier_fraction: float
    window: tuple[float, float]   # (xy m, yaw rad) searched


def odometry_chain(submaps: list[Submap], noise: OdometryNoise) -> OdometryChain:
    """The anchors as the odometry places them, each step with ``noise.covariance(distance, rotation)``:
    relative poses and their propagated covariance between any two anchors (``factors.consistency``)."""
    return OdometryChain.from_noise(np.array([s.anchor_odom for s in submaps]), noise,
                                    np.array([s.distance_m for s in submaps]),
                                    np.array([s.rotation_rad for s in submaps]))


def search_window(cov_k: np.ndarray, loops_cfg) -> tuple[float, float]:
    """(xy, yaw) half-widths: ``window_sigmas`` times the largest translation sigma (rotated into the
    target frame; the largest eigenvalue does not depend on the frame) and the yaw sigma, clipped."""
    lc = loops_cfg
    s_xy = float(np.sqrt(max(np.linalg.eigvalsh(cov_k[:2, :2]).max(), 0.0)))
    s_yaw = float(np.sqrt(max(cov_k[2, 2], 0.0)))
    wxy = float(np.clip(lc.window_sigmas * s_xy, lc.min_window_xy_m, lc.max_window_xy_m))
    wyaw = float(np.clip(lc.window_sigmas * s_yaw, lc.min_window_yaw_rad, lc.max_window_yaw_rad))
    return wxy, wyaw


class LoopSearch:
    """Loop candidates for new submaps; grid stacks cached per old submap."""

    def __init__(self, graph_cfg, cell_size_m: float, noise: OdometryNoise, match_params: MatchParams) -> None:
        self.cfg = graph_cfg
        self.lc = graph_cfg.loops
        self.c = float(cell_size_m)
        self.noise = noise
        self.params = match_params
        self._stacks: dict[int, tuple[GridStack, np.ndarray]] = {}
        self.queries = 0          # branch-and-bound searches (one per target)
        self.evaluations = 0      # lattice nodes scored in all
        self.tried = 0            # submaps for which at least one target was searched
        self.reach: list[dict] = []   # per query: the targets searched (builder.reach_entry)

    def _target(self, submaps: list[Submap], est: np.ndarray, j: int) -> tuple[Optional[GridStack], np.ndarray]:
        """The grid stack and the points of submap j with its neighbours within target_span_m, in j's frame."""
        if j not in self._stacks:
            sj = submaps[j]
            near = [q for q in range(len(submaps)) if q != j
                    and submaps[q].end_path_m >= sj.path_m - self.lc.target_span_m
                    and submaps[q].path_m <= sj.end_path_m + self.lc.target_span_m]
            idx = [j] + near
            lm = local_map([submaps[q] for q in idx], between(est[j], est[idx]), self.c)
            pts = lm.points(self.cfg.submaps.occupied_logodds)
            stack = (build_grid_stack(pts, self.lc.grid_cell_m, depth=self.lc.bnb_depth,
                                      max_filter_cells=self.lc.max_filter_cells) if len(pts) else None)
            self._stacks[j] = (stack, pts)
        return self._stacks[j]

    def query_points(self, submaps: list[Submap], est: np.ndarray, k: int) -> np.ndarray:
        """The occupied points of the submaps of the last query_distance_m of path, in k's frame."""
        start = submaps[k].end_path_m - self.lc.query_distance_m
        idx = [q for q in range(k + 1) if submaps[q].end_path_m >= start]
        lm = local_map([submaps[q] for q in idx], between(est[k], est[idx]), self.c)
        return lm.points(self.cfg.submaps.occupied_logodds)

    def candidates(self, submaps: list[Submap], est: np.ndarray, k: int, last_tie: int,
                   reasons) -> list[LoopCandidate]:
        """The best loop candidate of submap k (a list of at most ``max_per_submap``), the failures counted."""
        lc = self.lc
        sk = submaps[k]
        older = [j for j in range(k) if submaps[j].end_path_m <= sk.path_m - lc.min_separation_m]
        if not older:
            return []
        src = self.query_points(submaps, est, k)
        if len(src) < self.params.min_source_points:
            reasons["loop_too_few_query_points"] += 1
            return []
        chain = odometry_chain(submaps[: k + 1], self.noise)
        if lc.target == "local_map":
            return self._candidates_local_map(submaps, est, k, last_tie, older, src, chain, reasons)
        found = []
        searched = False
        reach: list[tuple[int, float, float]] = []
        for j in older:
            wxy, wyaw = search_window(chain.relative(max(j, last_tie), k)[1], lc)
            if np.hypot(*(est[j, :2] - est[k, :2])) > wxy + lc.search_radius_m:
                continue
            stack, tgt = self._target(submaps, est, j)
            if stack is None or len(tgt) < self.params.min_target_points:
                continue
            guess = between(est[j], est[k])
            searched = True
            reach.append((j, wxy, wyaw))
            stats: dict = {}
            m = match_branch_bound(stack, src, guess, wxy, wxy, wyaw, min_score=lc.min_score, stats=stats)
            self.queries += 1
            self.evaluations += int(stats.get("evaluations", 0))
            if m is not None:
                found.append((m.score, j, m, tgt, (wxy, wyaw)))
        self.tried += int(searched)
        if reach:
            tj = [q for q, _, _ in reach]
            self.reach.append(reach_entry(k, tj, between(est[tj], est[k]), [w for _, w, _ in reach],
                                          [w for _, _, w in reach]))
        if not found:
            if searched:
                reasons["loop_no_match"] += 1
            return []
        found.sort(key=lambda f: (-f[0], f[1]))
        out = []
        for score, j, m, tgt, win in found[: max(lc.max_per_submap, 0)]:
            r = refine_match(m, src, tgt, dataclasses.replace(self.params, min_inlier_fraction=0.0))
            if not r.ok:
                reasons[f"loop_{r.reason}"] += 1
                continue
            frac = _overlap_inliers(transform_points(r.pose, src), tgt, self.params.inlier_distance_m)
            if frac < lc.min_inlier_fraction:
                reasons["loop_low_inlier_fraction"] += 1
                continue
            cov = to_between_covariance(r.pose, inflated(r.covariance_target, lc.extra_sigma_xy_m,
                                                         lc.extra_sigma_yaw_rad))
            out.append(LoopCandidate(j, k, r.pose.copy(), cov, float(score), frac, win))
        return out


    def _candidates_local_map(self, submaps, est, k, last_tie, older, src, chain, reasons) -> list[LoopCandidate]:
        """One search of the query against the local map of every old submap in reach (in the frame of the
        nearest one), built for this query: a revisit sees what several old passes saw together."""
        lc = self.lc
        older = np.asarray(older)
        d = np.hypot(est[older, 0] - est[k, 0], est[older, 1] - est[k, 1])
        j = int(older[np.argmin(d)])
        wxy, wyaw = search_window(chain.relative(max(j, last_tie), k)[1], lc)
        near = older[d <= wxy + lc.search_radius_m]
        if not len(near):
            return []
        lm = local_map([submaps[q] for q in near], between(est[j], est[near]), self.c)
        tgt = lm.points(self.cfg.submaps.occupied_logodds)
        if len(tgt) < self.params.min_target_points:
            return []
        self.tried += 1
        self.reach.append(reach_entry(k, near, between(est[near], est[k]), wxy, wyaw))
        stack = build_grid_stack(tgt, lc.grid_cell_m, depth=lc.bnb_depth, max_filter_cells=lc.max_filter_cells)
        stats: dict = {}
        m = match_branch_bound(stack, src, between(est[j], est[k]), wxy, wxy, wyaw, min_score=lc.min_score,
                               stats=stats)
        self.queries += 1
        self.evaluations += int(stats.get("evaluations", 0))
        if m is None:
            reasons["loop_no_match"] += 1
            return []
        r = refine_match(m, src, tgt, dataclasses.replace(self.params, min_inlier_fraction=0.0))
        if not r.ok:
            reasons[f"loop_{r.reason}"] += 1
            return []
        frac, n_over = overlap_inliers(lm, transform_points(r.pose, src), tgt, self.params.inlier_distance_m)
        if n_over < self.params.min_source_points or frac < lc.min_inlier_fraction:
            reasons["loop_low_inlier_fraction"] += 1
            return []
        cov_m = to_between_covariance(r.pose, inflated(r.covariance_target, lc.extra_sigma_xy_m, lc.extra_sigma_yaw_rad))
        return [LoopCandidate(j, k, r.pose.copy(), cov_m, float(m.score), frac, (wxy, wyaw))]


def reach_entry(k: int, targets, relative: np.ndarray, window_xy_m, window_yaw_rad) -> dict:
    """One loop query's reach (summary.json ``loop_reach``, scored by evaluation/loops.py): the old submaps
    ``targets`` it searched, the running estimate of anchor k in each one's frame (``relative``, (T, 3),
    rounded to 0.1 mm / 0.1 mrad) and the search window's half-widths (m, rad), one for all targets or one
    per target."""
    def win(w):
        return [round(float(v), 4) for v in w] if np.ndim(w) else round(float(w), 4)
    return {"k": int(k), "targets": [int(q) for q in targets],
            "relative": np.round(np.asarray(relative, dtype=float).reshape(-1, 3), 4).tolist(),
            "window_xy_m": win(window_xy_m), "window_yaw_rad": win(window_yaw_rad)}


def _overlap_inliers(pts: np.ndarray, tgt: np.ndarray, inlier_m: float, reach_m: float = 0.5) -> float:
    """Fraction of ``pts`` within ``inlier_m`` of the target among those within ``reach_m`` of it (the
    overlap: a revisit from another side sees things the target never saw)."""
    d, _ = cKDTree(tgt).query(pts, k=1, distance_upper_bound=reach_m)
    over = np.isfinite(d)
    return float(np.mean(d[over] <= inlier_m)) if over.sum() >= 10 else 0.0


def injected_loops(loops_cfg, n: int) -> dict[int, list[tuple[int, np.ndarray, np.ndarray]]]:
    """``graph.loops.debug_injected`` as {later node: [(earlier node, measured pose, covariance)]}."""
    out: dict[int, list] = {}
    for q in loops_cfg.debug_injected:
        a = int(round(q.from_fraction * (n - 1)))
        b = int(round(q.to_fraction * (n - 1)))
        if a == b:
            continue
        i, j = min(a, b), max(a, b)
        cov = np.diag([q.sigma_xy_m ** 2, q.sigma_xy_m ** 2, q.sigma_yaw_rad ** 2])
        out.setdefault(j, []).append((i, np.array(q.pose, dtype=float), cov))
    return out


def untied_path_m(path_m, ties: list[tuple[int, int]], j: int, k: int) -> float:
    """The odometry path between anchors ``j`` and ``k`` that no kept loop spans: the shortest way from j to
    k along the chain (a stretch is as long as the path between its ends, ``path_m`` per anchor) and through
    the kept loops ``ties`` (pairs of anchors, length zero). A loop elsewhere does not tie j to k, only one
    whose ends lie on a short way between them. Dijkstra over j, k and the loops' ends."""
    nodes = sorted({j, k, *[n for tie in ties for n in tie]})
    where = {n: q for q, n in enumerate(nodes)}
    path = np.array([path_m[n] for n in nodes], dtype=float)
    dist = np.abs(path[:, None] - path[None, :])
    for a, b in ties:
        dist[where[a], where[b]] = dist[where[b], where[a]] = 0.0
    best = np.full(len(nodes), np.inf)
    best[where[j]] = 0.0
    todo = np.ones(len(nodes), dtype=bool)
    while todo.any():
        q = int(np.flatnonzero(todo)[np.argmin(best[todo])])
        todo[q] = False
        best = np.minimum(best, best[q] + dist[q])
    return float(best[where[k]])
