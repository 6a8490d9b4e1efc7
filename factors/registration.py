"""What every registration front-end returns, and the parameters they share.

A front-end aligns a *source* point set (the occupied cells of one submap, in that submap's anchor
frame) to a *target* point set (one or several submaps, in the target anchor frame). The result is the
pose of the source frame in the target frame, ``target_T_source = (x m, y m, yaw rad)``, such that
``p_target = R(yaw) @ p_source + (x, y)``, with a 3x3 covariance over (x, y, yaw) perturbations of
that pose expressed in the *target* frame (``covariance_target``). ``factors.pose_graph`` turns this into a
``BetweenFactorPose2`` (whose tangent space is the source frame; see ``to_between_covariance``).

A registration that cannot be trusted returns ``ok=False`` and a ``reason`` from ``REASONS``; the
back-end counts reasons, and adds no factor.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from sonarslam.errors import SonarslamError

# Why a registration gave no factor (counted per reason by the back-end).
REASON_TOO_FEW_SOURCE_POINTS = "too_few_source_points"     # the submap saw too little structure
REASON_TOO_FEW_TARGET_POINTS = "too_few_target_points"     # nothing to match against
REASON_LOW_INLIER_FRACTION = "low_inlier_fraction"         # best pose explains too few source points
REASON_UNCONSTRAINED = "unconstrained"                     # the score surface is flat in x and y
REASON_FAILED = "front_end_failed"                         # the optimiser of an ICP front-end diverged
REASONS = (REASON_TOO_FEW_SOURCE_POINTS, REASON_TOO_FEW_TARGET_POINTS, REASON_LOW_INLIER_FRACTION,
           REASON_UNCONSTRAINED, REASON_FAILED)


class RegistrationError(SonarslamError):
    """Bad input to a registration function (shapes, non-finite values, bad parameters)."""


@dataclass(frozen=True)
class MatchParams:
    """Parameters shared by all front-ends (the graph config maps onto these)."""

    cell_size_m: float = 0.035
    # Search window around the initial guess: +-window_xy_m in x and y, +-window_yaw_rad in yaw.
    window_xy_m: float = 0.25
    window_yaw_rad: float = 0.10
    yaw_step_rad: float = 0.0087266   # 0.5 deg: at 2 m range a 0.5 deg step moves a point by 17 mm < 1 cell
    # Likelihood field: a source point at distance d from the nearest target point scores
    # log(floor + (1 - floor) * exp(-d^2 / (2 sigma^2))).
    field_sigma_m: float = 0.05
    field_floor: float = 0.05
    # Multiplier on the summed log-likelihood before exponentiating the score surface for the
    # covariance (1 = points independent; < 1 because neighbouring cells of one sonar arc are not).
    score_temperature: float = 0.25
    # A source point is an inlier if it lies within inlier_distance_m of a target point.
    inlier_distance_m: float = 0.07
    min_source_points: int = 25
    min_target_points: int = 25
    min_inlier_fraction: float = 0.45
    # A candidate pose is scored only if this fraction of the source weight has a target point within
    # 4 field sigmas (see covariance.mean_score).
    min_support_fraction: float = 0.5
    # True: score = mean log-likelihood of all source points (min_support_fraction unused); False: mean
    # over the supported points only (covariance.mean_score).
    score_all_points: bool = True
    # Half-width of the local lattice on which the score surface is sampled for the covariance.
    covariance_half_width_cells: int = 6
    covariance_half_width_yaw_steps: int = 6
    # A direction whose variance reaches this fraction of the variance of a uniform distribution over
    # the covariance window is unconstrained: its variance is replaced by unconstrained_sigma_m ** 2.
    unconstrained_ratio: float = 0.6
    unconstrained_sigma_m: float = 1.0
    unconstrained_sigma_rad: float = 0.5
    # Gaussian prior about the guess on the search (prior_penalty in registration_correlative); None = a
    # flat prior (the score alone). Sigmas of the order of the window: it breaks ties along flat
    # directions towards the guess and barely moves a well-constrained optimum.
    prior_sigma_xy_m: float | None = None
    prior_sigma_yaw_rad: float = 0.1
    # Windows wider than coarse_cells cells are searched coarse to fine: first on a lattice of
    # coarse_cells cells and coarse_yaw_step_rad over a max-pooled field, then finely about the best.
    coarse_cells: int = 4
    coarse_yaw_step_rad: float = 0.0349066          # 2 deg
    # ICP front-ends: correspondences farther than this are ignored.
    icp_max_correspondence_m: float = 0.15
    icp_max_iterations: int = 50

    def __post_init__(self) -> None:
        for name in ("cell_size_m", "yaw_step_rad", "field_sigma_m", "score_temperature",
                     "inlier_distance_m", "unconstrained_sigma_m", "unconstrained_sigma_rad",
                     "icp_max_correspondence_m"):
            if not getattr(self, name) > 0:
                raise RegistrationError(f"MatchParams.{name} must be > 0, got {getattr(self, name)}")
        for name in ("window_xy_m", "window_yaw_rad"):
            if not getattr(self, name) >= 0:
                raise RegistrationError(f"MatchParams.{name} must be >= 0, got {getattr(self, name)}")
        if not 0 < self.field_floor < 1:
            raise RegistrationError(f"MatchParams.field_floor must be in (0, 1), got {self.field_floor}")
        if not 0 <= self.min_inlier_fraction <= 1:
            raise RegistrationError("MatchParams.min_inlier_fraction must be in [0, 1], "
                                    f"got {self.min_inlier_fraction}")
        if not 0 < self.unconstrained_ratio <= 1:
            raise RegistrationError("MatchParams.unconstrained_ratio must be in (0, 1], "
                                    f"got {self.unconstrained_ratio}")


@dataclass
class RegistrationResult:
    ok: bool
    pose: np.ndarray                       # (3,) target_T_source [x m, y m, yaw rad]
    covariance_target: np.ndarray          # (3, 3) over (x, y, yaw) perturbations in the target frame
    score: float = float("nan")            # summed weighted log-likelihood at the pose
    inlier_fraction: float = 0.0
    n_source: int = 0
    n_target: int = 0
    reason: Optional[str] = None           # one of REASONS when ok is False
    constrained_directions: int = 0        # translational directions the surface constrains (0..2)
    yaw_constrained: bool = True           # False: the surface is flat in yaw (its variance set to the cap)
    evaluations: int = 0                   # candidate poses scored
    info: dict = field(default_factory=dict)


def check_points(name: str, pts: np.ndarray) -> np.ndarray:
    pts = np.asarray(pts, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise RegistrationError(f"{name} must be an (N, 2) array of x, y [m], got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise RegistrationError(f"{name} contains non-finite coordinates")
    return pts


def check_pose(name: str, pose: np.ndarray) -> np.ndarray:
    pose = np.asarray(pose, dtype=float).reshape(-1)
    if pose.shape != (3,) or not np.all(np.isfinite(pose)):
        raise RegistrationError(f"{name} must be a finite (3,) pose [x, y, yaw], got {pose}")
    return pose


def transform_points(pose: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """p' = R(yaw) p + t for (N, 2) points and a (3,) pose."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    out = np.empty_like(pts)
    if _transform_compiled is not None and isinstance(pts, np.ndarray) and pts.dtype == np.float64 \
            and pts.ndim == 2 and pts.shape[1] == 2:
        # the same products, difference and sums per point (numba does not fuse them into FMAs): the
        # numpy lines below to the last bit, without their four temporaries (13 us -> ~1 us for 600
        # points; the loop matcher's refinement transforms its source at every step)
        _transform_compiled(float(c), float(s), float(pose[0]), float(pose[1]), pts, out)
        return out
    out[:, 0] = c * pts[:, 0] - s * pts[:, 1] + pose[0]
    out[:, 1] = s * pts[:, 0] + c * pts[:, 1] + pose[1]
    return out


def _transform(c: float, s: float, tx: float, ty: float, pts: np.ndarray, out: np.ndarray) -> None:
    for n in range(pts.shape[0]):
        x = pts[n, 0]
        y = pts[n, 1]
        out[n, 0] = c * x - s * y + tx
        out[n, 1] = s * x + c * y + ty


try:                                   # compiled where numba is installed
    import numba as _numba
    _transform_compiled = _numba.njit(cache=True, nogil=True)(_transform)
except ImportError:                    # pragma: no cover - exercised where numba is absent
    _transform_compiled = None


def to_between_covariance(pose: np.ndarray, covariance_target: np.ndarray) -> np.ndarray:
    """Covariance in GTSAM's Pose2 tangent space at ``pose`` (perturbation on the right, source frame).

    GTSAM's BetweenFactorPose2 error is Logmap(z^-1 Xj^-1 Xi): Xj^-1 Xi = z (+) Exp(xi) with xi in the
    frame of the source. To first order z (+) Exp(xi) = (t + R xi_t, yaw + xi_yaw), so a translation
    perturbation d_t in the target frame is xi_t = R^T d_t: Sigma_xi = J Sigma J^T, J = diag(R^T, 1).
    """
    c, s = np.cos(pose[2]), np.sin(pose[2])
    j = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    out = j @ covariance_target @ j.T
    return 0.5 * (out + out.T)
