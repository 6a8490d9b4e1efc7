"""The pose graph, built one finished submap at a time: the incremental interface of the graph back-end.

``GraphBuilder(config)`` takes submaps in time order (``add_submap``) and keeps a running estimate of
every anchor (``estimate``); ``solve()`` optimises the whole graph at the end (in batch mode with the loops
matched again at its solution, ``rematch``). The batch back-end
(``graph.run``) and a live mapper drive the same object. Per submap, in order:

1. ``_add_odometry``: a node and an odometry factor from the previous anchor;
2. ``_add_sequential`` (off by default) or ``_add_sparse`` (open areas): a match against the local map of
   the last ``matching.local_map_distance_m`` of path;
3. ``_add_lines``: collinear walls against each of the previous ``lines.neighbours`` submaps;
4. ``_add_loop``: a match against the old submaps near the current estimate;
5. ``_reoptimise``: after a new loop (or every submap in online mode, ISAM2), so that the local maps of
   the submaps to come sit on the corrected estimate; every ``solver.gnc_every_loops`` loops GNC solves it
   again from there.

A match that fails gives no factor; its reason is counted in ``reasons``.
"""
from __future__ import annotations

import dataclasses
import time
from collections import Counter
from typing import Optional

import gtsam
import numpy as np

from sonarslam.factors.calibration import (CalibrationPrior, OdometrySegments, calibrated_increments,
                                           segments_from_increments)
from sonarslam.factors.consistency import select_consistent
from sonarslam.factors.pose_graph import FactorRecord, Isam2Session, PoseGraph
from sonarslam.factors.lines import match_lines
from sonarslam.factors.odometry import OdometryNoise
from sonarslam.factors.registration import to_between_covariance, transform_points

from sonarslam.factors.se2 import between, compose, inverse
from .loops import LoopCandidate, LoopSearch, injected_loops, odometry_chain, reach_entry, untied_path_m
from .matching import (_fuse, best_support, inflated, loop_search_params, match_params, match_submap,
                       odometry_disagreement, reframe)
from .heading import HeadingTracker
from .rematch import rematch_loops
from .submaps import Submap

# The first anchor's yaw sigma [rad] where the heading factors fix the map's yaw: no preference in a turn.
FREE_YAW_SIGMA_RAD = 3.0


def odometry_noise(odo_cfg) -> OdometryNoise:
    return OdometryNoise(odo_cfg.floor_xy_m, odo_cfg.xy_var_m2_per_m, odo_cfg.floor_yaw_rad,
                         odo_cfg.yaw_var_rad2_per_m, odo_cfg.yaw_var_rad2_per_rad)


class GraphBuilder:
    """Nodes and factors for submaps added in time order; in online mode ISAM2 runs as it goes.

    ``n_expected``: the number of submaps a batch run will add (only ``loops.debug_injected`` needs it).
    """

    def __init__(self, config, n_expected: Optional[int] = None, initial_calibration: Optional[np.ndarray] = None,
                 initial_calibration_sigma: Optional[float] = None) -> None:
        self.cfg = cfg = config.graph
        self.c = float(config.grid.cell_size_m)
        self.noise = odometry_noise(cfg.odometry)
        self.seq_params = match_params(cfg, self.c, sequential=True)
        self.sparse_params = dataclasses.replace(self.seq_params, min_inlier_fraction=cfg.sparse.min_inlier_fraction)
        self.loop_params = match_params(cfg, self.c, sequential=False)
        robust = (("loop", "line", "sparse") + (("sequential",) if cfg.sequential.robust else ())
                  + (("heading",) if cfg.heading.robust else ()))
        self.graph = PoseGraph(cfg.loops.kernel, cfg.loops.kernel_scale, robust)
        oc = cfg.odometry
        self.calibration_prior = (CalibrationPrior(oc.calibration_drift_sigma_rad_per_m,
                                                   oc.calibration_distance_scale_sigma,
                                                   oc.calibration_rotation_scale_sigma) if oc.calibration else None)
        # the running calibration estimate (drift, distance, rotation) from its start, zero or given
        self.c_init = np.zeros(3) if initial_calibration is None else np.asarray(initial_calibration, float)
        self.c_hat, self.calibration_search = self.c_init.copy(), None   # and build_graph's wall search
        if self.calibration_prior is not None:
            self.graph.enable_calibration(self.calibration_prior, initial=self.c_hat)
        self.isam = Isam2Session(self.graph) if cfg.solver.online else None
        # The wall frames, on or off: ``auto`` is resolved by graph.run into two runs; a builder given it
        # (the live mapper, online mode) runs without them.
        self.walls = cfg.heading.enabled is True
        self.submaps: list[Submap] = []
        self._est: list[np.ndarray] = []
        self.inject = injected_loops(cfg.loops, n_expected) if n_expected else {}
        self.reasons: Counter = Counter()
        self.loops_tried = self.loops_added = self.loops_injected = 0
        self.loop_records: list[FactorRecord] = []
        self.injected_records: list[FactorRecord] = []
        self.timings = {"sequential": 0.0, "loop": 0.0, "reoptimize": 0.0}
        self._last_good_loop_path = -np.inf      # path length at the last loop the optimiser kept
        self._last_tie = 0                       # the latest node whose loop the optimiser kept
        self._ties: list[tuple[int, int]] = []   # (i, k) of every loop the optimiser kept when it was added
        self.loop_search = LoopSearch(cfg, self.c, self.noise, self.loop_params)
        self.candidates: list[LoopCandidate] = []          # every loop the front-end found (bnb search)
        # What each loop query could reach (summary.json ``loop_reach``, scored by evaluation/loops.py):
        # the old submaps searched, the running estimate of the query relative to each, the window.
        self.reach: list[dict] = []
        self._cand_rec: dict[int, FactorRecord] = {}        # candidate index -> its factor, once in the graph
        self.loops_pruned, self.gnc_solves, self._gnc_at = 0, 0, -1   # gnc_solves: by gnc_every_loops
        self.rematch_stats: Counter = Counter()             # the final re-match's outcomes (rematch.py)
        self.rematch_time_s = 0.0                           # and the time of its matches
        # the heading filter's drift sigma: what is left of the drift after the start, or the prior's
        sd = initial_calibration_sigma or (oc.calibration_drift_sigma_rad_per_m if oc.calibration else None)
        self.heading = HeadingTracker(cfg.heading, sd, float(self.c_hat[0]))

    # --- the interface ---------------------------------------------------------------------------
    @property
    def estimate(self) -> np.ndarray:
        """(K, 3) the running (front-end or ISAM2) estimate of every anchor so far."""
        return np.array(self._est).reshape(-1, 3)

    def add_submap(self, sm: Submap, segment: Optional[OdometrySegments] = None) -> None:
        """Add the next finished submap: its node, its factors, and a re-optimisation where due.
        ``segment``: the odometry samples from the previous anchor to this one
        (``factors.calibration.segments_from_odometry``, a batch of one); without it the calibration
        treats the step as an arc (``segments_from_increments``)."""
        k = len(self.submaps)
        self.submaps.append(sm)
        if k == 0:
            self._add_first(sm)
            if self.walls and self.cfg.heading.factors:
                self.heading.first(self._est[0], sm)
            return
        z_odo, cov_odo = self._add_odometry(k, sm, segment)
        t0 = time.perf_counter()
        z_step = z_odo
        js = self._local_window(k)
        if self.cfg.sequential.enabled:
            z_step = self._add_sequential(k, sm, js, z_odo, cov_odo)
        elif self.cfg.sparse.enabled and (sm.sparse or any(self.submaps[j].sparse for j in js)):
            self._add_sparse(k, sm, js, z_odo)
        if self.cfg.lines.enabled:
            z_step = self._add_lines(k, sm, z_step, cov_odo)
        self._est[k] = compose(self._est[k - 1], z_step)
        if self.walls and self.cfg.heading.factors:
            self._add_heading(k, sm, cov_odo)
        self.timings["sequential"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        new_loop, real_loop = self._add_loop(k, sm)
        for i, z, cov in self.inject.get(k, []):
            self.injected_records.append(self.graph.add("loop", i, k, z, cov))
            self.loops_injected += 1
            new_loop = True
        self.timings["loop"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        self._reoptimise(new_loop or (self.calibration_prior is not None
                                      and k % self.cfg.odometry.calibration_every_submaps == 0))
        if real_loop is not None and self.graph.factor_weight(real_loop, self.estimate) >= self.cfg.loops.accept_weight:
            self._last_good_loop_path = sm.path_m
            self._last_tie = k
            self._ties.append((real_loop.i, real_loop.j))
        self.timings["reoptimize"] += time.perf_counter() - t0

    # --- the steps ---------------------------------------------------------------------------------
    @property
    def free_yaw(self) -> bool:
        """Whether the map's yaw is the heading factors' to fix (``heading.free_building_frame``)."""
        return bool(self.walls and self.cfg.heading.factors and self.cfg.heading.free_building_frame
                    and self.isam is None)

    def _add_first(self, sm: Submap) -> None:
        s = self.cfg.solver
        self._est.append(sm.anchor_odom.copy())
        self.graph.add_node(self._est[0])
        # The heading factors all measure against one building frame taken from the first wall frame, whose
        # own error would bend the map between the first anchor (held by this prior) and the others; with
        # the prior's yaw left free the frame is their consensus (``on_start`` turns the result back).
        yaw_sigma = FREE_YAW_SIGMA_RAD if self.free_yaw else s.prior_sigma_yaw_rad
        self.graph.add("prior", 0, 0, self._est[0],
                       np.diag([s.prior_sigma_xy_m ** 2, s.prior_sigma_xy_m ** 2, yaw_sigma ** 2]))
        if self.isam is not None:
            self._est[0] = self.isam.step()[0]

    def _add_odometry(self, k: int, sm: Submap, segment: Optional[OdometrySegments]
                      ) -> tuple[np.ndarray, np.ndarray]:
        """The node and its odometry factor (calibrated when ``odometry.calibration``); returns the step the
        odometry predicts under the current calibration estimate, and its covariance."""
        z_raw = between(self.submaps[k - 1].anchor_odom, sm.anchor_odom)
        cov_odo = self.noise.covariance(sm.distance_m, sm.rotation_rad)
        if self.calibration_prior is None:
            z_odo = z_raw
        else:
            if segment is None:
                segment = segments_from_increments(z_raw[None], np.array([sm.distance_m]),
                                                   np.array([sm.rotation_rad]))
            z_odo = calibrated_increments(segment, self.c_hat)[0]
        self._est.append(compose(self._est[k - 1], z_odo))
        self.graph.add_node(self._est[k])
        if self.calibration_prior is None:
            self.graph.add("odometry", k - 1, k, z_odo, cov_odo)
        else:
            self.graph.add_calibrated_odometry(k - 1, k, segment, cov_odo)
        return z_odo, cov_odo

    def _local_window(self, k: int) -> list[int]:
        """The submaps of the last ``matching.local_map_distance_m`` of path before k (at least k-1)."""
        start = self.submaps[k].path_m - self.cfg.matching.local_map_distance_m
        return [j for j in range(k) if self.submaps[j].end_path_m >= start] or [k - 1]

    def _path_covariance(self, i: int, k: int) -> np.ndarray:
        """The odometry covariance of the path from anchor i to anchor k."""
        sm = self.submaps
        return self.noise.covariance(sm[k].path_m - sm[i].path_m, sum(sm[q].rotation_rad for q in range(i + 1, k + 1)))

    def _add_sequential(self, k: int, sm: Submap, js: list[int], z_odo: np.ndarray, cov_odo: np.ndarray
                        ) -> np.ndarray:
        """Scan-to-map against the local window; returns the running step estimate."""
        seq = self.cfg.sequential
        est = self.estimate
        r = match_submap(self.cfg, sm, [self.submaps[j] for j in js], between(est[k - 1], est[js]), z_odo,
                         self.seq_params, self.c, crop=seq.crop)
        if r.ok:
            cov = to_between_covariance(r.pose, inflated(r.covariance_target, seq.extra_sigma_xy_m,
                                                         seq.extra_sigma_yaw_rad))
            if seq.gate_chi2 is not None and odometry_disagreement(z_odo, cov_odo, r.pose, cov) > seq.gate_chi2:
                r.ok, r.reason = False, "disagrees_with_odometry"
        if not r.ok:
            self.reasons[f"sequential_{r.reason}"] += 1
            return z_odo
        self.graph.add("sequential", k - 1, k, r.pose, cov)
        return _fuse(z_odo, cov_odo, r.pose, cov)

    def _add_sparse(self, k: int, sm: Submap, js: list[int], z_odo: np.ndarray) -> None:
        """Open area: match against the local window uncropped (the overlap test is made at the result),
        and tie the result to the submap that holds the matched objects (most inliers), not to k-1: at a
        corner k-1 is the turn, which saw nothing."""
        cfg, est = self.cfg, self.estimate
        sub = [self.submaps[j] for j in js]
        ref_poses = between(est[k - 1], est[js])
        r = match_submap(cfg, sm, sub, ref_poses, z_odo, self.sparse_params, self.c, crop=False)
        if r.ok:
            j = js[best_support(sub, ref_poses, transform_points(r.pose, sm.points), cfg.submaps.occupied_logodds,
                                cfg.matching.inlier_distance_m, self.c)]
            z_jk, cov_j = reframe(ref_poses[js.index(j)], r.pose, r.covariance_target)
            cov = to_between_covariance(z_jk, inflated(cov_j, cfg.sequential.extra_sigma_xy_m,
                                                       cfg.sequential.extra_sigma_yaw_rad))
            z_pred = compose(between(est[j], est[k - 1]), z_odo)
            if cfg.sparse.gate_chi2 is not None and \
                    odometry_disagreement(z_pred, self._path_covariance(j, k), z_jk, cov) > cfg.sparse.gate_chi2:
                r.ok, r.reason = False, "disagrees_with_odometry"
        if r.ok:
            self.graph.add("sparse", j, k, z_jk, cov)
        else:
            self.reasons[f"sparse_{r.reason}"] += 1

    def _add_lines(self, k: int, sm: Submap, z_step: np.ndarray, cov_odo: np.ndarray) -> np.ndarray:
        """Collinear walls of this submap and each of the previous ``lines.neighbours``."""
        lc, gate = self.cfg.lines, self.cfg.sequential.gate_chi2
        est = self.estimate
        for dk in range(1, min(lc.neighbours, k) + 1):
            i = k - dk
            # odometry-predicted a_T_b from the estimate of i and the step since k-1
            z_pred = compose(between(est[i], est[k - 1]), z_step)
            m = match_lines(self.submaps[i].lines, sm.lines, z_pred, lc.max_angle_rad, lc.max_offset_m,
                            lc.max_gap_m, sigma_scale=lc.sigma_scale)
            if not m.ok:
                self.reasons[f"line_{m.reason}"] += 1
                continue
            cov = to_between_covariance(m.pose, m.covariance)
            if gate is not None and odometry_disagreement(z_pred, self._path_covariance(i, k), m.pose, cov) > gate:
                self.reasons["line_disagrees_with_odometry"] += 1
                continue
            self.graph.add("line", i, k, m.pose, cov)
            if dk == 1:
                z_step = _fuse(z_step, cov_odo, m.pose, cov)
        return z_step

    def _add_heading(self, k: int, sm: Submap, cov_odo: np.ndarray) -> None:
        """Anchor k's heading from its wall frame (``heading.HeadingTracker``): the running estimate's
        heading predicted and corrected, and a heading factor where the frame passes the gate."""
        drift = self.c_hat[0] if self.calibration_prior is not None else None
        self._est[k], factor, reason = self.heading.step(self._est[k], sm, cov_odo, drift)
        if reason:
            self.reasons[reason] += 1
        if factor is not None:
            self.graph.add("heading", k, k, *factor)

    def _add_loop(self, k: int, sm: Submap) -> tuple[bool, Optional[FactorRecord]]:
        """Loop factors for submap k from the configured search (``loops.search``)."""
        lc = self.cfg.loops
        if not lc.enabled or lc.max_per_submap <= 0:
            return False, None
        if lc.search == "local_map":
            return self._add_loop_local_map(k, sm)
        est = self.estimate
        cands = self.loop_search.candidates(self.submaps, est, k, self._last_tie, self.reasons)
        chain = odometry_chain(self.submaps, self.noise) if cands and lc.odometry_gate_chi2 is not None else None
        for cand in cands:
            if chain is not None:
                cov_chain = chain.relative(max(cand.i, self._last_tie), k)[1]
                if odometry_disagreement(between(est[cand.i], est[k]), cov_chain, cand.z, cand.cov) > lc.odometry_gate_chi2:
                    self.reasons["loop_disagrees_with_odometry"] += 1
                    continue
            self.candidates.append(cand)
        if not cands:
            return False, None
        # Only loops of the largest mutually consistent set enter the graph (and only once that set holds
        # loops.min_consistent): a corridor's look-alike place cannot agree with the true loops around it.
        return self._admit_consistent()

    def consistent_set(self) -> list[int]:
        """Indices into ``candidates`` of the largest pairwise-consistent set (PCM, factors.consistency);
        empty while it is smaller than ``loops.min_consistent``."""
        lc = self.cfg.loops
        if len(self.candidates) < max(lc.min_consistent, 1):
            return []
        cs = self.candidates
        sel = select_consistent(np.array([c.i for c in cs]), np.array([c.k for c in cs]),
                                np.array([c.z for c in cs]), np.array([c.cov for c in cs]),
                                odometry_chain(self.submaps, self.noise), chi2_threshold=lc.consistency_chi2)
        idx = [int(q) for q in sel.indices]
        return idx if len(idx) >= lc.min_consistent else []

    def _add_loop_local_map(self, k: int, sm: Submap) -> tuple[bool, Optional[FactorRecord]]:
        """First generation: a match against a local map of the old submaps near the current estimate."""
        lc = self.cfg.loops
        est = self.estimate
        end_path = np.array([s.end_path_m for s in self.submaps[:k]])
        older = np.flatnonzero(end_path <= sm.path_m - lc.min_separation_m)
        if not len(older):
            return False, None
        d = np.hypot(est[older, 0] - est[k, 0], est[older, 1] - est[k, 1])
        near = older[d <= lc.search_radius_m]
        if not len(near):
            return False, None
        j = int(near[np.argmin(d[d <= lc.search_radius_m])])
        self.loops_tried += 1
        if lc.drift_path == "graph":
            drift_path = untied_path_m([q.path_m for q in self.submaps], self._ties, j, k)
        else:
            drift_path = sm.path_m - max(self.submaps[j].path_m, self._last_good_loop_path)
        params = loop_search_params(self.cfg, self.loop_params, drift_path)
        self.reach.append(reach_entry(k, near, between(est[near], est[k]), params.window_xy_m,
                                      params.window_yaw_rad))
        r = match_submap(self.cfg, sm, [self.submaps[q] for q in near], between(est[j], est[near]),
                         between(est[j], est[k]), params, self.c, crop=False)
        if not r.ok or (lc.refuse_unconstrained_yaw and not r.yaw_constrained):   # too compact to fix a heading
            self.reasons[f"loop_{r.reason if not r.ok else 'unconstrained_yaw'}"] += 1
            return False, None
        cov = to_between_covariance(r.pose, inflated(r.covariance_target, lc.extra_sigma_xy_m, lc.extra_sigma_yaw_rad))
        if (self.walls and self.cfg.heading.loop_check
                and not self.heading.walls_agree(self.submaps, self._est, j, k, r.pose[2])):
            self.reasons["loop_walls_disagree"] += 1
            return False, None
        if lc.consistency:
            # through the same pairwise-consistency selection as the bnb search
            self.candidates.append(LoopCandidate(j, k, r.pose.copy(), cov, float("nan"), float(r.inlier_fraction),
                                                 (float("nan"), float("nan"))))
            return self._admit_consistent()
        rec = self.graph.add("loop", j, k, r.pose, cov)
        self.loop_records.append(rec)
        self.loops_added += 1
        return True, rec

    def _admit_consistent(self) -> tuple[bool, Optional[FactorRecord]]:
        """Add to the graph the candidates of the current largest consistent set not in it yet."""
        rec = None
        for q in self.consistent_set():
            if q not in self._cand_rec:
                c = self.candidates[q]
                rec = self._cand_rec[q] = self.graph.add("loop", c.i, c.k, c.z, c.cov)
                self.loop_records.append(rec)
                self.loops_added += 1
        return rec is not None, rec

    def _reoptimise(self, new_loop: bool) -> None:
        if self.isam is not None:
            self._est = list(self.isam.step())
            cal = self.isam.calibration
            if cal is not None:
                self.c_hat = np.asarray(cal, dtype=float)
        elif new_loop:
            self._solve_running(self.graph)
            n, every = self.loops_added, self.cfg.solver.gnc_every_loops
            if every is not None and self.graph.loop_kernel != "gnc" and n > 0 and n % every == 0 and self._gnc_at != n:
                # and every gnc_every_loops loops GNC from there, over a copy of the graph (which stays Cauchy)
                self._gnc_at, self.gnc_solves = n, self.gnc_solves + 1
                self._solve_running(self.graph.copy("gnc", self.estimate, self.c_hat)[0])

    def _solve_running(self, pg: PoseGraph) -> None:
        """The running estimate (and calibration, where supported) from a batch solve of ``pg``."""
        s = self.cfg.solver
        res = pg.optimize(s.max_iterations, s.relative_error_tol, initial=self.estimate,
                          initial_calibration=self.c_hat if self.calibration_prior is not None else None)
        self._est = list(res.poses)
        if res.calibration is not None and self.support() >= self.cfg.odometry.calibration_min_factors:
            self.c_hat = np.asarray(res.calibration, dtype=float)

    # --- the end of a run ------------------------------------------------------------------------------
    def solve(self) -> "Solution":
        """The optimised anchors: LM (or GNC) over the whole graph from the running estimate, or in online
        mode the last ISAM2 estimate."""
        pg, s = self.graph, self.cfg.solver
        if self.isam is None:
            # Batch: the loops in the graph become exactly the final consistent set, under the final kernel.
            keep = set(self.consistent_set()) if self.candidates else set(self._cand_rec)
            self._rebuild_loops(keep, s.final_kernel or self.cfg.loops.kernel)
            pg = self.graph
        if self.isam is not None:
            poses = self.estimate
            return Solution(poses, self.isam.updates, float(pg.graph.error(pg.initial)),
                            float(pg.graph.error(self.isam.estimate)), pg.loop_weights(poses), self.isam.calibration)
        cal0 = self.c_hat if self.calibration_prior is not None else None
        res = pg.optimize(s.max_iterations, s.relative_error_tol, initial=self.estimate, initial_calibration=cal0)
        if self.candidates and self.cfg.loops.prune_chi2 is not None:
            # A last check at the solution: a loop whose residual is beyond prune_chi2 is dropped and the
            # graph solved again (sparse-gslam's final pass).
            keep = {q for q, rec in self._cand_rec.items() if _chi2(rec, res.poses) <= self.cfg.loops.prune_chi2}
            if len(keep) < len(self._cand_rec):
                self.loops_pruned += len(self._cand_rec) - len(keep)
                self._rebuild_loops(keep)
                res = self.graph.optimize(s.max_iterations, s.relative_error_tol, initial=res.poses,
                                          initial_calibration=res.calibration)
        for _ in range(self.cfg.loops.rematch_passes if self.loop_records else 0):
            # every loop matched again at the solution, between local maps it placed (rematch.py)
            res = self._rematch_loops(res)
        if res.calibration is not None and self.support() < self.cfg.odometry.calibration_min_factors:
            # Too little to estimate a global variable from: held at its start (zero or the wall search's).
            poses, iterations, final_error = self.graph.optimize_calibration_fixed(
                self.c_init, res.poses, s.max_iterations, s.relative_error_tol)
            self.c_hat = self.c_init.copy()
            return Solution(poses, iterations, res.initial_error, final_error, self.graph.loop_weights(poses),
                            self.c_init.copy() if np.any(self.c_init) else None)
        if res.calibration is not None:
            self.c_hat = np.asarray(res.calibration, dtype=float)
        return Solution(res.poses, res.iterations, res.initial_error, res.final_error, res.loop_weights,
                        None if res.calibration is None else np.asarray(res.calibration, dtype=float))

    def _rematch_loops(self, res):
        """``rematch.rematch_loops`` at the solution ``res``, the loops replaced in the graph, solved again."""
        s = self.cfg.solver
        t0 = time.perf_counter()
        new = rematch_loops(self.submaps, res.poses, self.loop_records, self.cfg, self.c, self.loop_params,
                            self.rematch_stats)
        self.rematch_time_s += time.perf_counter() - t0
        if not new:
            return res
        pg, moved = self.graph.copy(None, res.poses, res.calibration, keep=lambda r: id(r) not in new)
        replaced = {}
        for rec in self.loop_records:
            if id(rec) in new:
                replaced[id(rec)] = pg.add("loop", rec.i, rec.j, new[id(rec)], rec.covariance)
            else:
                replaced[id(rec)] = moved[id(rec)]
        self._cand_rec = {q: replaced[id(r)] for q, r in self._cand_rec.items()}
        self.loop_records = [replaced[id(r)] for r in self.loop_records]
        self.injected_records = [moved[id(r)] for r in self.injected_records]
        self.graph = pg
        return pg.optimize(s.max_iterations, s.relative_error_tol, initial=res.poses,
                           initial_calibration=res.calibration)

    def support(self) -> int:
        """Non-odometry factors in the graph (what the calibration is estimated from)."""
        return sum(v for k, v in self.graph.counts().items() if k not in ("prior", "odometry"))

    def calibration_covariance(self, solution: "Solution") -> Optional[np.ndarray]:
        """(3, 3) marginal covariance of the calibration at ``solution`` (None without calibration)."""
        if solution.calibration is None:
            return None
        pg = self.graph
        values = gtsam.Values()
        for k, p in enumerate(solution.poses):
            values.insert(pg.key(k), gtsam.Pose2(*p))
        values.insert(pg.calibration_key(), np.asarray(solution.calibration, dtype=float))
        try:
            return np.asarray(gtsam.Marginals(pg.graph, values).marginalCovariance(pg.calibration_key()))
        except RuntimeError:             # an indeterminate system: nothing can be said
            return None

    def _rebuild_loops(self, keep: set[int], kernel: Optional[str] = None) -> None:
        """The graph again with the loop candidates ``keep`` as its searched loops (injected ones and those
        of the local_map search stay), with the loop kernel ``kernel`` (default: the graph's)."""
        old = self.graph
        kernel = kernel or old.loop_kernel
        if keep == set(self._cand_rec) and kernel == old.loop_kernel:
            return
        cand_of = {id(r): q for q, r in self._cand_rec.items()}      # a candidate's factor -> its index
        pg, moved = old.copy(kernel, self.estimate, self.c_hat,
                             keep=lambda r: id(r) not in cand_of or cand_of[id(r)] in keep)
        new_rec = {cand_of[i]: nr for i, nr in moved.items() if i in cand_of}
        for q in sorted(keep - set(new_rec)):
            c = self.candidates[q]
            new_rec[q] = pg.add("loop", c.i, c.k, c.z, c.cov)
        self._cand_rec = new_rec
        self.injected_records = [moved[id(r)] for r in self.injected_records]
        self.loop_records = ([moved[id(r)] for r in self.loop_records if id(r) not in cand_of]
                             + [new_rec[q] for q in sorted(new_rec)])
        self.graph = pg

    def details(self, solution: "Solution") -> dict:
        """The back-end's entries of summary.json: graph size, loop closures, registration failures."""
        pg, lc = self.graph, self.cfg.loops
        accepted = int(np.sum(solution.loop_weights >= lc.accept_weight))
        n_loops = self.loops_added + self.loops_injected
        t = [s.t_anchor for s in self.submaps]
        weight = dict(zip((id(r) for r in pg.records if r.kind == "loop"), map(float, solution.loop_weights)))
        loops = [{"i": int(rec.i), "j": int(rec.j), "t_i": float(t[rec.i]), "t_j": float(t[rec.j]),
                  "measured": [float(v) for v in rec.measured], "weight": weight[id(rec)],
                  "accepted": bool(weight[id(rec)] >= lc.accept_weight)} for rec in self.loop_records]
        return {
            "nodes": int(pg.n_nodes),
            "factors": pg.counts(),
            "loop_closures_tried": int(self.loops_tried + self.loop_search.tried),
            "loop_closures_injected": int(self.loops_injected),
            "loop_closures_accepted": accepted,
            # rejected = matches that failed a test (no factor) + factors the robust kernel switched off
            "loop_closures_rejected": int(self.loops_tried + self.loop_search.tried - self.loops_added
                                          + (n_loops - accepted)),
            "loop_candidates": len(self.candidates),
            "loop_closures_pruned": int(self.loops_pruned),
            "loop_rematch": {**dict(sorted(self.rematch_stats.items())), "time_s": self.rematch_time_s},
            "gnc_solves": int(self.gnc_solves),
            "loop_search": {"target_searches": self.loop_search.queries,
                            "nodes_scored": self.loop_search.evaluations, "time_s": self.timings["loop"]},
            "loop_closures_downweighted": int(n_loops - accepted),
            "loop_weights": [float(w) for w in solution.loop_weights],
            "injected_loop_weights": [weight[id(r)] for r in self.injected_records],
            "loops": loops,
            "loop_reach": sorted(self.reach + self.loop_search.reach, key=lambda e: e["k"]),
            "optimizer_iterations": int(solution.iterations),
            "initial_error": solution.initial_error,
            "final_error": solution.final_error,
            "registration_rejected": dict(sorted(self.reasons.items())),
        }

    def on_start(self, poses: np.ndarray) -> np.ndarray:
        """``poses`` (K, 3) turned and moved rigidly so the first anchor is where its prior holds it (the
        odometry's start): a run whose yaw the heading factors fixed (``free_yaw``) has its map turned by the
        building frame's error; the relative poses stay as solved. Otherwise ``poses`` as they are."""
        poses = np.asarray(poses, dtype=float)
        if not self.free_yaw or not len(poses):
            return poses
        prior = next(r for r in self.graph.records if r.kind == "prior")
        return compose(compose(prior.measured, inverse(poses[0])), poses)

    def edges(self) -> list:
        """Every between factor for the g2o export (loops the kernel switched off too, so a reader can
        re-optimise with its own kernel), information = covariance^-1."""
        cal = self.c_hat if self.calibration_prior is not None else None
        return [(r.i, r.j, tuple(float(v) for v in self.graph.measured_at(r, cal)), np.linalg.inv(r.covariance))
                for r in self.graph.records if r.kind not in ("prior", "heading")]


def _chi2(rec: FactorRecord, poses: np.ndarray) -> float:
    """Squared whitened residual of a between factor at ``poses``."""
    z = between(poses[rec.i], poses[rec.j])
    e = np.asarray(gtsam.Pose2.Logmap(gtsam.Pose2(*rec.measured).between(gtsam.Pose2(*z))))
    return float(e @ np.linalg.solve(rec.covariance, e))


@dataclasses.dataclass
class Solution:
    poses: np.ndarray            # (K, 3) optimised anchors
    iterations: int
    initial_error: float
    final_error: float
    loop_weights: np.ndarray     # robust weight of every loop factor (injected ones too) at the solution
    calibration: Optional[np.ndarray] = None   # (3,) drift [rad/m], distance scale, rotation scale
