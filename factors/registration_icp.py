"""ICP front-ends on submap points: Open3D point-to-point / generalised ICP, and KISS-ICP.

Both take the same inputs and return the same ``RegistrationResult`` as the correlative matcher. The
2-D points are padded with z = 0; the 4x4 result is projected back to SE(2) (yaw from the rotation's
first column). ICP gives a pose but not a usable covariance for sparse sonar points (its Hessian is
isotropic for point-to-point), so the covariance is taken from the same likelihood-field score surface
as the correlative matcher, sampled about the ICP pose: every front-end's factor means the same thing.

Open3D and KISS-ICP are the optional extra ``sonarslam[icp]`` (Open3D alone is about 1 GB with what it
pulls in); both are imported when a match runs, and :func:`require_front_end` says which to install.
"""
from __future__ import annotations

from typing import Literal

import numpy as np

from sonarslam.errors import MissingExtraError, require_extra

from .covariance import build_likelihood_field, inlier_fraction, mean_score, surface_covariance
from .registration import (REASON_FAILED, REASON_LOW_INLIER_FRACTION, REASON_TOO_FEW_SOURCE_POINTS,
                           REASON_TOO_FEW_TARGET_POINTS, REASON_UNCONSTRAINED, MatchParams,
                           RegistrationResult, check_points, check_pose, transform_points)


# front-end -> the module it needs (both in the ``icp`` extra)
FRONT_END_MODULES = {"icp": "open3d", "kiss": "kiss_icp"}


def require_front_end(front_end: str) -> None:
    """Raise ``MissingExtraError`` (naming ``pip install 'sonarslam[icp]'``) if ``front_end`` (icp, kiss)
    cannot run here; a no-op for other front-ends."""
    if front_end in FRONT_END_MODULES:
        require_extra(FRONT_END_MODULES[front_end], "icp", f"the {front_end!r} registration front-end "
                      f"(graph.matching.front_end: {front_end})")


def _import_open3d():
    require_front_end("icp")
    try:
        import open3d
    except ImportError as e:     # installed, but a shared library it loads is missing
        hint = " (on Debian: apt-get install libusb-1.0-0)" if "libusb" in str(e) else ""
        raise MissingExtraError(f"open3d is installed but cannot be imported: {e}{hint}") from None
    return open3d


def pose_to_matrix(pose: np.ndarray) -> np.ndarray:
    """(3,) SE(2) pose -> 4x4 homogeneous transform in the z = 0 plane."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    m = np.eye(4)
    m[:2, :2] = [[c, -s], [s, c]]
    m[0, 3], m[1, 3] = pose[0], pose[1]
    return m


def matrix_to_pose(m: np.ndarray) -> np.ndarray:
    """4x4 transform -> (3,) SE(2) pose: translation x, y and the yaw of the rotation's x axis."""
    return np.array([m[0, 3], m[1, 3], np.arctan2(m[1, 0], m[0, 0])])


def _pad3(pts: np.ndarray) -> np.ndarray:
    return np.c_[pts, np.zeros(len(pts))]


def _finish(src: np.ndarray, tgt: np.ndarray, w: np.ndarray, pose: np.ndarray, guess: np.ndarray,
            params: MatchParams, info: dict) -> RegistrationResult:
    """Shared acceptance tests and covariance for the ICP front-ends."""
    if not np.all(np.isfinite(pose)):
        return RegistrationResult(False, guess.copy(), np.full((3, 3), np.nan), reason=REASON_FAILED,
                                  n_source=len(src), n_target=len(tgt), info=info)
    d = pose - guess
    d[2] = (d[2] + np.pi) % (2 * np.pi) - np.pi
    field = build_likelihood_field(tgt, params, params.window_xy_m)
    frac = inlier_fraction(field, src, w, pose)
    score = float(mean_score(field.exact(transform_points(pose, src)), w, field, 0.0)[0])
    fail = None
    if np.hypot(d[0], d[1]) > 2.0 * params.window_xy_m or abs(d[2]) > 2.0 * params.window_yaw_rad:
        fail = REASON_FAILED                       # ICP ran far outside the search window: diverged
    elif frac < params.min_inlier_fraction:
        fail = REASON_LOW_INLIER_FRACTION
    if fail is None:
        cov, constrained, yaw_constrained = surface_covariance(field, src, w, pose, params)
        if constrained == 0:
            fail = REASON_UNCONSTRAINED
        else:
            return RegistrationResult(True, pose, cov, score=score, inlier_fraction=frac,
                                      n_source=len(src), n_target=len(tgt),
                                      constrained_directions=constrained,
                                      yaw_constrained=yaw_constrained, info=info)
    return RegistrationResult(False, pose, np.full((3, 3), np.nan), score=score, inlier_fraction=frac,
                              n_source=len(src), n_target=len(tgt), reason=fail, info=info)


def _precheck(source, target, guess, params, source_weights):
    src = check_points("source", source)
    tgt = check_points("target", target)
    guess = check_pose("guess", guess)
    w = np.ones(len(src)) if source_weights is None else np.asarray(source_weights, dtype=float)
    reason = None
    if len(src) < params.min_source_points:
        reason = REASON_TOO_FEW_SOURCE_POINTS
    elif len(tgt) < params.min_target_points:
        reason = REASON_TOO_FEW_TARGET_POINTS
    return src, tgt, guess, w, reason


def match_icp(source: np.ndarray, target: np.ndarray, guess: np.ndarray, params: MatchParams,
              source_weights: np.ndarray | None = None,
              method: Literal["point_to_point", "gicp"] = "point_to_point") -> RegistrationResult:
    """Open3D ICP of ``source`` onto ``target`` from ``guess`` (target_T_source)."""
    o3d = _import_open3d()  # imported here: open3d is heavy and only this front-end needs it

    src, tgt, guess, w, reason = _precheck(source, target, guess, params, source_weights)
    if reason is not None:
        return RegistrationResult(False, guess.copy(), np.full((3, 3), np.nan), reason=reason,
                                  n_source=len(src), n_target=len(tgt))
    reg = o3d.pipelines.registration
    ps = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(_pad3(src)))
    pt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(_pad3(tgt)))
    crit = reg.ICPConvergenceCriteria(relative_fitness=1e-7, relative_rmse=1e-7,
                                      max_iteration=params.icp_max_iterations)
    if method == "gicp":
        # No estimate_covariances() here: on z = 0 points it gives a zero z variance and GICP returns
        # NaN; Open3D's own per-point covariances (computed inside, regularised) work on the plane.
        res = reg.registration_generalized_icp(ps, pt, params.icp_max_correspondence_m, pose_to_matrix(guess),
                                               reg.TransformationEstimationForGeneralizedICP(), crit)
    elif method == "point_to_point":
        res = reg.registration_icp(ps, pt, params.icp_max_correspondence_m, pose_to_matrix(guess),
                                   reg.TransformationEstimationPointToPoint(), crit)
    else:
        raise ValueError(f"unknown ICP method {method!r}: point_to_point or gicp")
    pose = matrix_to_pose(np.asarray(res.transformation))
    return _finish(src, tgt, w, pose, guess, params,
                   {"fitness": float(res.fitness), "inlier_rmse": float(res.inlier_rmse), "method": method})


def match_kiss(source: np.ndarray, target: np.ndarray, guess: np.ndarray, params: MatchParams,
               source_weights: np.ndarray | None = None) -> RegistrationResult:
    """KISS-ICP ``Registration.align_points_to_map`` of ``source`` onto a voxel map of ``target``.

    Voxel size = one grid cell and max range set explicitly (REFERENCE.md: KISS-ICP's defaults are for
    100 m lidar); one thread, so results do not depend on scheduling.
    """
    require_front_end("kiss")
    from kiss_icp.mapping import VoxelHashMap
    from kiss_icp.registration import Registration

    src, tgt, guess, w, reason = _precheck(source, target, guess, params, source_weights)
    if reason is not None:
        return RegistrationResult(False, guess.copy(), np.full((3, 3), np.nan), reason=reason,
                                  n_source=len(src), n_target=len(tgt))
    extent = float(np.max(np.linalg.norm(np.r_[src, tgt] - guess[:2], axis=1))) + 1.0
    vmap = VoxelHashMap(voxel_size=params.cell_size_m, max_distance=extent, max_points_per_voxel=5)
    vmap.add_points(_pad3(tgt))
    reg = Registration(max_num_iterations=params.icp_max_iterations, convergence_criterion=1e-5,
                       max_num_threads=1)
    # kernel: scale of KISS-ICP's Geman-McClure weight; a third of the correspondence distance, as
    # KISS-ICP's own adaptive threshold uses sigma / 3.
    m = reg.align_points_to_map(_pad3(src), vmap, pose_to_matrix(guess),
                                max_correspondance_distance=params.icp_max_correspondence_m,
                                kernel=params.icp_max_correspondence_m / 3.0)
    pose = matrix_to_pose(np.asarray(m))
    return _finish(src, tgt, w, pose, guess, params, {"method": "kiss"})
