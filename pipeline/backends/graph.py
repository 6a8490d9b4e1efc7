"""The ``graph`` back-end: short-term sonar submaps as registration factors in a GTSAM pose graph.

Steps (``run``):

1. ``build_submaps``: cut the readings into submaps, in time order. A submap closes when it holds
   ``submap_maturity_readings`` used readings (the thesis back-end's count rule) or when the odometry
   has travelled ``submap_max_distance_m`` or turned ``submap_max_rotation_rad`` since its first
   reading. Its anchor is the odometry pose at its first reading; its readings are placed by odometry
   relative to the anchor and fused (the thesis' inverse sonar model, through ``pipeline.readings``)
   into a small log-odds grid in the anchor frame, whose cells at or above ``submap_occupied_logodds``
   are the submap's points.
2. ``build_graph``: one Pose2 node per anchor; a prior on the first; an odometry factor between
   consecutive anchors; a *sequential* registration factor from matching each submap against the union
   of its previous ``sequential_submaps`` submaps; *loop* factors (robust kernel) from matching it
   against older submaps near its current estimate. A registration that fails gives no factor and its
   reason is counted. Online mode (``online: true``) runs ISAM2 after every submap, so loop candidates
   are searched around the optimised estimate, as a robot would.
3. Optimise: Levenberg-Marquardt (or GNC) over the whole graph; in online mode the last ISAM2 estimate.
4. ``correct_poses``: every odometry pose (and every reading's pose) corrected by its two surrounding
   anchors: the anchor's optimised pose composed with the odometry since that anchor, blended between
   the earlier and later anchor by time; the final grid by ``pipeline.readings.render_grid``.
"""
from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass
from typing import Optional

import gtsam
import numpy as np
from scipy import ndimage

from sonarslam.factors.graph import Isam2Session, PoseGraph
from sonarslam.factors.odometry import OdometryNoise, path_increments
from sonarslam.factors.registration import MatchParams, RegistrationResult, to_between_covariance, transform_points
from sonarslam.factors.registration_correlative import match_correlative
from sonarslam.factors.registration_icp import match_icp, match_kiss

from ..readings import ReadingProjector, new_grid, render_grid
from ..recording import Recording, between, compose, interpolate_poses, wrap_angle
from .base import BackendResult, ProgressFn, progress_or_null


KNOWN_DILATION_CELLS = 2


@dataclass
class Submap:
    """One short-term map: readings [start, stop) of the recording, anchored at ``anchor_odom``."""

    index: int
    start: int
    stop: int
    t_anchor: float
    anchor_odom: np.ndarray       # (3,) odometry pose at the first reading
    points: np.ndarray            # (P, 2) occupied cell centres in the anchor frame [m]
    known: np.ndarray             # (ny, nx) bool: cells the submap has evidence on, dilated by 2 cells
    known_origin: np.ndarray      # (2,) [m] lower-left corner of known[0, 0] in the anchor frame
    n_used: int                   # used readings
    distance_m: float             # odometry path length since the previous anchor
    rotation_rad: float           # summed |heading change| since the previous anchor


def match_params(cfg, cell_size_m: float, sequential: bool) -> MatchParams:
    """The front-end parameters for a sequential or a loop match from the graph config."""
    return MatchParams(
        cell_size_m=cell_size_m,
        window_xy_m=cfg.sequential_window_xy_m if sequential else cfg.loop_window_xy_m,
        window_yaw_rad=cfg.sequential_window_yaw_rad if sequential else cfg.loop_window_yaw_rad,
        yaw_step_rad=cfg.yaw_step_rad, field_sigma_m=cfg.field_sigma_m, field_floor=cfg.field_floor,
        score_temperature=cfg.score_temperature, inlier_distance_m=cfg.inlier_distance_m,
        min_source_points=cfg.min_source_points, min_target_points=cfg.min_target_points,
        min_inlier_fraction=cfg.min_inlier_fraction if sequential else cfg.loop_min_inlier_fraction,
        icp_max_correspondence_m=cfg.icp_max_correspondence_m)


def register(cfg, source: np.ndarray, target: np.ndarray, guess: np.ndarray,
             params: MatchParams) -> RegistrationResult:
    """Dispatch to the configured front-end (``registration: correlative | icp | kiss``)."""
    if cfg.registration == "correlative":
        return match_correlative(source, target, guess, params)
    if cfg.registration == "icp":
        return match_icp(source, target, guess, params, method=cfg.icp_method)
    if cfg.registration == "kiss":
        return match_kiss(source, target, guess, params)
    raise ValueError(f"graph.registration: unknown front-end {cfg.registration!r}")


def build_submaps(recording: Recording, config, progress: Optional[ProgressFn] = None) -> list[Submap]:
    """Cut ``recording`` into submaps (see the module docstring). Readings are all assigned to a submap;
    a recording without readings gives no submap."""
    cfg = config.graph
    m = recording.n_readings
    if m == 0:
        return []
    proj = ReadingProjector(recording, config)
    used = proj.used
    odom_r = recording.reading_poses()
    cum_d, cum_r = path_increments(recording.odom_pose)
    dist_r = np.interp(recording.range_t, recording.odom_t, cum_d)
    rot_r = np.interp(recording.range_t, recording.odom_t, cum_r)
    cum_used = np.r_[0, np.cumsum(used)]          # used readings in [0, k)
    c = float(config.grid.cell_size_m)
    submaps: list[Submap] = []
    s = 0
    prev_d = dist_r[0]
    prev_r = rot_r[0]
    report = progress_or_null(progress)
    while s < m:
        # First index at which each rule is met; the submap is [s, e).
        e_count = int(np.searchsorted(cum_used, cum_used[s] + cfg.submap_maturity_readings, side="left"))
        e_dist = int(np.searchsorted(dist_r, dist_r[s] + cfg.submap_max_distance_m, side="left"))
        e_rot = int(np.searchsorted(rot_r, rot_r[s] + cfg.submap_max_rotation_rad, side="left"))
        e = max(s + 1, min(e_count, e_dist, e_rot, m))
        idx = np.arange(s, e)
        anchor = odom_r[s]
        rel = between(anchor, odom_r[idx])
        grid = new_grid(config)
        proj.integrate(grid, idx, rel)
        # Free-space evidence (only) of the readings just before and after carves the arcs that move
        # with the robot: the region-1 arc of a side sonar's last readings curls into the corridor at
        # the front of the submap and nothing inside the submap sees past it; left in, those cells
        # follow the robot and pull every match towards zero motion.
        n_carve = int(round(cfg.submap_carve_fraction * (e - s)))
        if n_carve > 0:
            cidx = np.r_[np.arange(max(0, s - n_carve), s), np.arange(e, min(m, e + n_carve))]
            if len(cidx):
                _, ci, cj, cdl = proj.cells(cidx, between(anchor, odom_r[cidx]))
                neg = cdl < 0
                if np.any(neg):
                    # only where the submap's own readings left evidence: carving, not extending
                    vals = grid.values_at(ci[neg], cj[neg])
                    inside = vals != 0
                    grid.add(ci[neg][inside], cj[neg][inside], cdl[neg][inside])
        if grid.empty:
            pts = np.zeros((0, 2))
            known = np.zeros((1, 1), dtype=bool)
            korigin = np.zeros(2)
        else:
            jj, ii = np.nonzero(grid.logodds >= cfg.submap_occupied_logodds)
            i0, j0 = grid.offset
            pts = np.c_[(ii + i0 + 0.5) * c, (jj + j0 + 0.5) * c]
            # Dilated by KNOWN_DILATION_CELLS so that the cells just behind a wall (never observed,
            # region 3) count as known: a point pushed through a wall must be penalised, not ignored.
            known = ndimage.binary_dilation(np.pad(grid.known(), KNOWN_DILATION_CELLS),
                                            iterations=KNOWN_DILATION_CELLS)
            korigin = np.array([(i0 - KNOWN_DILATION_CELLS) * c, (j0 - KNOWN_DILATION_CELLS) * c])
        submaps.append(Submap(len(submaps), s, e, float(recording.range_t[s]), anchor.copy(), pts, known, korigin,
                              int(cum_used[e] - cum_used[s]), float(dist_r[s] - prev_d),
                              float(rot_r[s] - prev_r)))
        prev_d, prev_r = dist_r[s], rot_r[s]
        s = e
        report(s, m, "submaps")
    return submaps


def in_known(sm: Submap, pts: np.ndarray, cell_size_m: float) -> np.ndarray:
    """(N,) bool: which of ``pts`` (N, 2, in ``sm``'s anchor frame) fall on cells ``sm`` knows."""
    u = np.floor((pts - sm.known_origin) / cell_size_m).astype(np.int64)
    ny, nx = sm.known.shape
    ok = (u[:, 0] >= 0) & (u[:, 0] < nx) & (u[:, 1] >= 0) & (u[:, 1] < ny)
    out = np.zeros(len(pts), dtype=bool)
    out[ok] = sm.known[u[ok, 1], u[ok, 0]]
    return out


def common_points(source: Submap, targets: list[Submap], target_poses: np.ndarray, guess: np.ndarray,
                  cell_size_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The source and target points that lie where both sides have evidence, at the guess.

    ``target_poses`` (T, 3): each target submap's anchor in the target frame; ``guess``: the source
    anchor in the target frame. Cropping *both* sides to the common known area makes a featureless
    corridor score the same at every shift along it (what a shift moves onto the other side's points at
    one end it moves off at the other): without it, the sum of log-likelihoods grows with the overlap
    and drags every match backwards, towards the area the older submaps know better.
    """
    src_t = transform_points(guess, source.points)
    keep_s = np.zeros(len(src_t), dtype=bool)
    tgt, keep_t = [], []
    inv_guess = between(guess, np.zeros(3))
    for sm, pose in zip(targets, target_poses):
        keep_s |= in_known(sm, transform_points(between(pose, np.zeros(3)), src_t), cell_size_m)
        pts = transform_points(pose, sm.points)
        tgt.append(pts)
        keep_t.append(in_known(source, transform_points(inv_guess, pts), cell_size_m))
    tgt_all = np.concatenate(tgt) if tgt else np.zeros((0, 2))
    keep_t = np.concatenate(keep_t) if keep_t else np.zeros(0, dtype=bool)
    return source.points[keep_s], tgt_all[keep_t]


def _fuse(z_odo: np.ndarray, cov_odo: np.ndarray, z_reg: np.ndarray, cov_reg: np.ndarray) -> np.ndarray:
    """Information-weighted blend of two measurements of one relative pose (both covariances in the
    right-perturbation tangent space): the front-end's running estimate between optimisations."""
    a = gtsam.Pose2(*z_odo)
    e = gtsam.Pose2.Logmap(a.between(gtsam.Pose2(*z_reg)))
    lo, lr = np.linalg.inv(cov_odo), np.linalg.inv(cov_reg)
    step = np.linalg.solve(lo + lr, lr @ e)
    p = a.compose(gtsam.Pose2.Expmap(step))
    return np.array([p.x(), p.y(), p.theta()])


@dataclass
class GraphBuild:
    graph: PoseGraph
    estimate: np.ndarray              # (K, 3) front-end (or ISAM2) estimate of the anchors
    reasons: Counter                  # registration failures by kind and reason
    loops_tried: int
    loops_added: int
    isam: Optional[Isam2Session]


def build_graph(submaps: list[Submap], config, progress: Optional[ProgressFn] = None) -> GraphBuild:
    """Nodes and factors for ``submaps`` (time order); in online mode also runs ISAM2 as it goes."""
    cfg = config.graph
    c = float(config.grid.cell_size_m)
    noise = OdometryNoise(cfg.odometry_floor_xy_m, cfg.odometry_xy_var_m2_per_m, cfg.odometry_floor_yaw_rad,
                          cfg.odometry_yaw_var_rad2_per_m, cfg.odometry_yaw_var_rad2_per_rad)
    seq_params = match_params(cfg, c, sequential=True)
    loop_params = match_params(cfg, c, sequential=False)
    pg = PoseGraph(cfg.loop_kernel, cfg.loop_kernel_scale)
    isam = Isam2Session(pg) if cfg.online else None
    est = np.zeros((len(submaps), 3))
    reasons: Counter = Counter()
    loops_tried = loops_added = 0
    report = progress_or_null(progress)
    for k, sm in enumerate(submaps):
        if k == 0:
            est[0] = sm.anchor_odom
            pg.add_node(est[0])
            pg.add("prior", 0, 0, est[0], np.diag([cfg.prior_sigma_xy_m ** 2, cfg.prior_sigma_xy_m ** 2,
                                                   cfg.prior_sigma_yaw_rad ** 2]))
            if isam is not None:
                est[:1] = isam.step()
            continue
        z_odo = between(submaps[k - 1].anchor_odom, sm.anchor_odom)
        cov_odo = noise.covariance(sm.distance_m, sm.rotation_rad)
        pg.add_node(compose(est[k - 1], z_odo))
        pg.add("odometry", k - 1, k, z_odo, cov_odo)
        z_step = z_odo
        # --- sequential: against the union of the previous submaps, in the frame of anchor k-1 -----
        if cfg.sequential_submaps > 0:
            lo = max(0, k - cfg.sequential_submaps)
            src, tgt = common_points(sm, submaps[lo:k], between(est[k - 1], est[lo:k]), z_odo, c)
            if len(src) < cfg.min_overlap_fraction * max(len(sm.points), 1):
                # Consecutive sonar submaps tile a wall (each wall spot is seen once, by one sensor):
                # without a real overlap a match can only fit artefacts, so no factor.
                r = RegistrationResult(False, z_odo, np.full((3, 3), np.nan), reason="low_overlap")
            else:
                r = register(cfg, src, tgt, z_odo, seq_params)
            if r.ok:
                cov = to_between_covariance(r.pose, r.covariance_target)
                pg.add("sequential", k - 1, k, r.pose, cov)
                z_step = _fuse(z_odo, cov_odo, r.pose, cov)
            else:
                reasons[f"sequential_{r.reason}"] += 1
        est[k] = compose(est[k - 1], z_step)
        # --- loop closures: older submaps near the current estimate --------------------------------
        if cfg.loop_closures and cfg.loop_max_per_submap > 0 and k >= cfg.loop_min_separation_submaps:
            older = np.arange(0, k - cfg.loop_min_separation_submaps + 1)
            d = np.hypot(est[older, 0] - est[k, 0], est[older, 1] - est[k, 1])
            cand = older[d <= cfg.loop_search_radius_m]
            cand = cand[np.argsort(d[d <= cfg.loop_search_radius_m], kind="stable")]
            added = 0
            for j in cand[: 3 * cfg.loop_max_per_submap]:
                if added >= cfg.loop_max_per_submap:
                    break
                n = cfg.loop_target_neighbours
                js = range(max(0, j - n), min(k - cfg.loop_min_separation_submaps, j + n) + 1)
                guess = between(est[j], est[k])
                src, tgt = common_points(sm, [submaps[q] for q in js], between(est[j], est[list(js)]), guess, c)
                loops_tried += 1
                if len(src) < cfg.min_overlap_fraction * max(len(sm.points), 1):
                    r = RegistrationResult(False, guess, np.full((3, 3), np.nan), reason="low_overlap")
                else:
                    r = register(cfg, src, tgt, guess, loop_params)
                if r.ok:
                    pg.add("loop", int(j), k, r.pose, to_between_covariance(r.pose, r.covariance_target))
                    added += 1
                    loops_added += 1
                else:
                    reasons[f"loop_{r.reason}"] += 1
        if isam is not None:
            est[: k + 1] = isam.step()
        report(k + 1, len(submaps), "graph")
    return GraphBuild(pg, est, reasons, loops_tried, loops_added, isam)


def correct_poses(t_query: np.ndarray, odom_query: np.ndarray, t_anchor: np.ndarray, anchor_odom: np.ndarray,
                  anchor_opt: np.ndarray) -> np.ndarray:
    """Corrected poses (N, 3) at ``t_query`` from their odometry poses ``odom_query`` (N, 3).

    With anchors k <= t < k+1: p1 = opt_k (+) (odom_k^-1 (+) odom(t)), p2 likewise from anchor k+1;
    the pose is p1 + a (p2 - p1) (yaw difference wrapped) with a = (t - t_k) / (t_{k+1} - t_k). Exact at
    the anchors; before the first and after the last anchor, the nearest anchor's prediction alone.
    """
    t_query = np.asarray(t_query, dtype=float)
    k = np.clip(np.searchsorted(t_anchor, t_query, side="right") - 1, 0, len(t_anchor) - 1)
    k2 = np.minimum(k + 1, len(t_anchor) - 1)
    p1 = compose(anchor_opt[k], between(anchor_odom[k], odom_query))
    p2 = compose(anchor_opt[k2], between(anchor_odom[k2], odom_query))
    span = t_anchor[k2] - t_anchor[k]
    a = np.where(span > 0, (t_query - t_anchor[k]) / np.where(span > 0, span, 1.0), 0.0)
    a = np.clip(a, 0.0, 1.0)
    out = np.empty_like(p1)
    out[:, :2] = p1[:, :2] + a[:, None] * (p2[:, :2] - p1[:, :2])
    out[:, 2] = wrap_angle(p1[:, 2] + a * wrap_angle(p2[:, 2] - p1[:, 2]))
    return out


def run(recording: Recording, config, progress: Optional[ProgressFn] = None) -> BackendResult:
    """Graph back-end: submaps, factors, optimisation, corrected trajectory and final grid."""
    cfg = config.graph
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    submaps = build_submaps(recording, config, progress)
    timings["submaps"] = time.perf_counter() - t0
    extra: dict = {"registration": cfg.registration, "online": bool(cfg.online), "submaps": len(submaps)}
    if not submaps:
        # No readings: the odometry is all there is (one node, nothing to optimise).
        poses = recording.odom_pose.copy()
        grid, counts = render_grid(recording, np.zeros((0, 3)), config)
        extra.update({"nodes": 0, "factors": {}, "loop_closures_accepted": 0, "loop_closures_rejected": 0,
                      "optimizer_iterations": 0, "final_error": 0.0, "registration_rejected": {}})
        return BackendResult("graph", recording.odom_t.copy(), poses, grid, counts, timings, extra)
    t1 = time.perf_counter()
    gb = build_graph(submaps, config, progress)
    timings["graph"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    pg = gb.graph
    if gb.isam is not None:
        anchors = gb.estimate
        iterations = gb.isam.updates
        final_error = float(pg.graph.error(gb.isam.estimate))
        initial_error = float(pg.graph.error(pg.initial))
        loop_w = pg.loop_weights(anchors)
    else:
        res = pg.optimize(cfg.max_iterations, cfg.relative_error_tol)
        anchors, iterations = res.poses, res.iterations
        final_error, initial_error, loop_w = res.final_error, res.initial_error, res.loop_weights
    timings["optimize"] = time.perf_counter() - t2
    t3 = time.perf_counter()
    t_anchor = np.array([s.t_anchor for s in submaps])
    anchor_odom = np.array([s.anchor_odom for s in submaps])
    poses = correct_poses(recording.odom_t, recording.odom_pose, t_anchor, anchor_odom, anchors)
    poses_r = correct_poses(recording.range_t, recording.reading_poses(), t_anchor, anchor_odom, anchors)
    timings["correct"] = time.perf_counter() - t3
    t4 = time.perf_counter()
    grid, counts = render_grid(recording, poses_r, config, progress=progress)
    timings["render_map"] = time.perf_counter() - t4
    accepted = int(np.sum(loop_w >= cfg.loop_accept_weight))
    extra.update({
        "nodes": int(pg.n_nodes),
        "factors": pg.counts(),
        "loop_closures_tried": int(gb.loops_tried),
        "loop_closures_accepted": accepted,
        # rejected = matches that failed a test (no factor) + factors the robust kernel switched off
        "loop_closures_rejected": int(gb.loops_tried - gb.loops_added + (gb.loops_added - accepted)),
        "loop_closures_downweighted": int(gb.loops_added - accepted),
        "optimizer_iterations": int(iterations),
        "initial_error": initial_error,
        "final_error": final_error,
        "registration_rejected": dict(sorted(gb.reasons.items())),
        "submap_points_mean": float(np.mean([len(s.points) for s in submaps])),
        "anchor_t": t_anchor.tolist(),
        "anchor_poses": anchors.tolist(),
    })
    return BackendResult("graph", recording.odom_t.copy(), poses, grid, counts, timings, extra)
