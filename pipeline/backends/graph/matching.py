"""Matching a submap against a local map, and the small SE(2) helpers the factors need."""
from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
from scipy.spatial import cKDTree

from sonarslam.factors.covariance import PointBuckets, _nearest_distance_compiled
from sonarslam.factors.registration import MatchParams, RegistrationResult, transform_points
from sonarslam.factors.registration_correlative import match_correlative
from sonarslam.factors.registration_icp import match_icp, match_kiss

from sonarslam.factors.se2 import between
from .local_map import LocalMap, crop_to_common, local_map, own_map
from .submaps import Submap


def match_params(cfg, cell_size_m: float, sequential: bool) -> MatchParams:
    """The front-end parameters for a sequential or a loop match from the graph config."""
    return MatchParams(
        cell_size_m=cell_size_m,
        window_xy_m=cfg.sequential.window_xy_m if sequential else cfg.loops.window_xy_m,
        window_yaw_rad=cfg.sequential.window_yaw_rad if sequential else cfg.loops.window_yaw_rad,
        yaw_step_rad=cfg.matching.yaw_step_rad, field_sigma_m=cfg.matching.field_sigma_m, field_floor=cfg.matching.field_floor,
        score_temperature=cfg.matching.score_temperature, inlier_distance_m=cfg.matching.inlier_distance_m,
        min_source_points=cfg.matching.min_source_points, min_target_points=cfg.matching.min_target_points,
        min_inlier_fraction=cfg.sequential.min_inlier_fraction if sequential else cfg.loops.min_inlier_fraction,
        icp_max_correspondence_m=cfg.matching.icp_max_correspondence_m,
        # loops: window and prior are set per candidate by loop_search_params
        prior_sigma_xy_m=cfg.sequential.prior_sigma_xy_m if sequential else None,
        prior_sigma_yaw_rad=cfg.sequential.prior_sigma_yaw_rad)


def register(cfg, source: np.ndarray, target: np.ndarray, guess: np.ndarray,
             params: MatchParams, gate=None) -> RegistrationResult:
    """Dispatch to the configured front-end (``registration: correlative | icp | kiss``). ``gate(pose)``:
    an acceptance test at the result (a failure reason or None); the correlative matcher asks it before
    its covariance, so a refused match costs less."""
    if cfg.matching.front_end == "correlative":
        return match_correlative(source, target, guess, params, gate=gate)
    if cfg.matching.front_end == "icp":
        r = match_icp(source, target, guess, params, method=cfg.matching.icp_method)
    elif cfg.matching.front_end == "kiss":
        r = match_kiss(source, target, guess, params)
    else:
        raise ValueError(f"graph.registration: unknown front-end {cfg.matching.front_end!r}")
    reason = gate(r.pose) if (gate is not None and r.ok) else None
    if reason is not None:
        r.ok, r.reason = False, reason
    return r


def match_submap(cfg, sm: Submap, targets: list[Submap], target_poses: np.ndarray, guess: np.ndarray,
                 params: MatchParams, cell_size_m: float, crop: bool = True) -> RegistrationResult:
    """Register submap ``sm`` against the local map of ``targets`` (anchors at ``target_poses`` in the
    reference frame) from ``guess`` (sm's anchor in the reference frame). ``crop``: crop both sides to
    their common known area at the guess (``crop_to_common``); only meaningful when the guess is
    within a few cells, so loop matches (guess off by the drift of a lap) are not cropped."""
    lm = local_map(targets, target_poses, cell_size_m)
    if crop:
        src, tgt = crop_to_common(sm, lm, guess, cfg.submaps.occupied_logodds, cell_size_m,
                                  cfg.matching.carve_free_logodds, cfg.matching.carve_margin_cells)
    else:
        src, tgt = sm.points, lm.points(cfg.submaps.occupied_logodds)
        if len(src) and len(tgt):
            # The acceptance test is made on the overlap at the result (below), not on all points: a
            # revisit from another side sees things the old submaps never saw.
            overlap: dict = {}

            def gate(pose: np.ndarray):
                frac, n_over = overlap_inliers(lm, transform_points(pose, src), tgt, params.inlier_distance_m)
                overlap.update(frac=frac, n=n_over)
                if n_over < params.min_source_points:
                    return "low_overlap"
                return "low_inlier_fraction" if frac < params.min_inlier_fraction else None

            r = register(cfg, src, tgt, guess, dataclasses.replace(params, min_inlier_fraction=0.0), gate=gate)
            if overlap:
                r.inlier_fraction = overlap["frac"]
                r.info["overlap_points"] = overlap["n"]
            return r
    if len(src) < cfg.matching.min_overlap_fraction * max(len(sm.points), 1):
        return RegistrationResult(False, guess.copy(), np.full((3, 3), np.nan), reason="low_overlap",
                                  n_source=len(src), n_target=len(tgt))
    return register(cfg, src, tgt, guess, params)


def overlap_inliers(lm: LocalMap, pts: np.ndarray, tgt: np.ndarray, inlier_m: float) -> tuple[float, int]:
    """(fraction of ``pts`` within ``inlier_m`` of ``tgt`` among those on ``lm``'s known area, how many are
    on it): a match is judged on the overlap, not on all points (a revisit from another side sees things
    the old submaps never saw)."""
    over = lm.known_at(pts)
    n_over = int(over.sum())
    if not n_over:
        return 0.0, 0
    bound = inlier_m + 1e-9
    if _nearest_distance_compiled is not None and len(tgt):
        # the KD-tree's distances bit for bit (inf beyond the bound), from buckets a little wider than it:
        # for one query set of a few hundred points the bucket sort costs less than the tree's build
        d = PointBuckets(tgt, 1.25 * bound).nearest_distance(pts[over], bound)
    else:
        d, _ = cKDTree(tgt).query(pts[over], k=1, distance_upper_bound=bound)
    return float(np.mean(d <= inlier_m)), n_over


def best_support(targets: list[Submap], poses: np.ndarray, pts: np.ndarray, threshold: float,
                 inlier_m: float, cell_size_m: float) -> int:
    """Index into ``targets`` of the submap (anchors ``poses`` in the reference frame) whose occupied
    cells (at or above ``threshold``) lie within ``inlier_m`` of the most of ``pts`` (reference frame);
    ties to the latest."""
    best, arg = -1, len(targets) - 1
    for q in range(len(targets) - 1, -1, -1):
        tp = own_map(targets[q], cell_size_m).points(threshold)
        if not len(tp) or not len(pts):
            continue
        d, _ = cKDTree(transform_points(poses[q], tp)).query(pts, k=1, distance_upper_bound=inlier_m + 1e-9)
        n = int(np.sum(d <= inlier_m))
        if n > best:
            best, arg = n, q
    return arg


def reframe(ref_T_j: np.ndarray, ref_T_k: np.ndarray, cov_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``j_T_k`` and its covariance over (x, y, yaw) perturbations in frame j, from ``ref_T_k`` measured
    with ``cov_ref`` (perturbations in the reference frame) and a fixed ``ref_T_j``: the translation
    perturbations rotate by R(yaw_j)^T, the yaw perturbation is unchanged."""
    z = between(ref_T_j, ref_T_k)
    cth, sth = np.cos(ref_T_j[2]), np.sin(ref_T_j[2])
    jm = np.array([[cth, sth, 0.0], [-sth, cth, 0.0], [0.0, 0.0, 1.0]])
    cov = jm @ cov_ref @ jm.T
    return z, 0.5 * (cov + cov.T)


def odometry_disagreement(z_odo: np.ndarray, cov_odo: np.ndarray, z_reg: np.ndarray, cov_reg: np.ndarray
                          ) -> float:
    """Squared Mahalanobis distance between two measurements of one relative pose (chi-square, 3 dof)."""
    e = gtsam.Pose2.Logmap(gtsam.Pose2(*z_odo).between(gtsam.Pose2(*z_reg)))
    return float(e @ np.linalg.solve(cov_odo + cov_reg, e))


def loop_search_params(cfg, params: MatchParams, drift_path_m: float) -> MatchParams:
    """The loop search window for a candidate whose estimate has drifted over ``drift_path_m`` of path
    since it was last tied down (the older submap, or the last loop the optimiser kept, whichever is
    later): ``loop_drift_xy_per_m`` / ``loop_drift_yaw_per_m`` times that path, within [tracking window,
    loop window]; the search prior's sigmas are half the window. A window no larger than the drift
    keeps the search fast and away from aliases (a corridor ring has many look-alike places)."""
    wxy = float(np.clip(cfg.loops.drift_xy_per_m * drift_path_m, cfg.loops.tracking_window_xy_m, cfg.loops.window_xy_m))
    wyaw = float(np.clip(cfg.loops.drift_yaw_per_m * drift_path_m, cfg.loops.tracking_window_yaw_rad,
                         cfg.loops.window_yaw_rad))
    return dataclasses.replace(params, window_xy_m=wxy, window_yaw_rad=wyaw, prior_sigma_xy_m=0.5 * wxy,
                               prior_sigma_yaw_rad=0.5 * wyaw)


def inflated(cov: np.ndarray, extra_xy_m: float, extra_yaw_rad: float) -> np.ndarray:
    """``cov`` (3, 3) plus diag(extra_xy^2, extra_xy^2, extra_yaw^2): independent extra noise in quadrature."""
    if extra_xy_m == 0 and extra_yaw_rad == 0:
        return cov
    return cov + np.diag([extra_xy_m ** 2, extra_xy_m ** 2, extra_yaw_rad ** 2])


def _fuse(z_odo: np.ndarray, cov_odo: np.ndarray, z_reg: np.ndarray, cov_reg: np.ndarray) -> np.ndarray:
    """Information-weighted blend of two measurements of one relative pose (both covariances in the
    right-perturbation tangent space): the front-end's running estimate between optimisations."""
    a = gtsam.Pose2(*z_odo)
    e = gtsam.Pose2.Logmap(a.between(gtsam.Pose2(*z_reg)))
    lo, lr = np.linalg.inv(cov_odo), np.linalg.inv(cov_reg)
    step = np.linalg.solve(lo + lr, lr @ e)
    p = a.compose(gtsam.Pose2.Expmap(step))
    return np.array([p.x(), p.y(), p.theta()])
