"""Trajectory and map metrics: pure functions on numpy arrays (no files).

Trajectories are (N, 3) [x m, y m, yaw rad] with their stamps (N,) [s]. A reference (truth) is
associated to an estimate by linear interpolation of the reference at the estimate's stamps (estimate
stamps outside the reference's time span are left out).

- ``align_se2``: the rigid 2-D motion (rotation + translation; no scale, no reflection) that best maps
  one point set onto another in least squares (Umeyama / Kabsch in 2-D, closed form). A mirrored path
  cannot be aligned onto the original, unlike evo's default translation-only alignment of a planar path.
- ``ate``/``ate_rmse``: absolute trajectory error, RMSE of position after ``align_se2``.
- ``rpe``: relative pose error over ``delta_m`` of distance travelled along the reference.
- ``relation_error``: Kuemmerle et al. 2009 relations on arrays (files: ``evaluation/relations.py``).
- ``map_prf``: occupied-cell precision / recall / F1 with a tolerance, nearest-occupied distances,
  cross-entropy on observed cells and coverage, for a thresholded grid against a truth raster on the
  same global lattice (cell (i, j) covers [i c, (i + 1) c) x [j c, (j + 1) c); arrays are (ny, nx),
  row = y index, element [0, 0] is global cell ``offset`` (i0, j0)).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy import ndimage

from sonarslam.factors.odometry import path_length
from sonarslam.errors import SonarslamError
from sonarslam.factors.se2 import between, compose, interpolate_poses, wrap_angle


class MetricsError(SonarslamError):
    """Inputs a metric cannot be computed on; the message names the argument and the rule."""


# --- trajectories -------------------------------------------------------------------------------------
def align_se2(est_xy: np.ndarray, ref_xy: np.ndarray) -> np.ndarray:
    """The SE(2) transform T = [tx, ty, theta] minimising sum |R(theta) est_i + t - ref_i|^2.

    Closed form: with centred points e' = est - mean(est), r' = ref - mean(ref),
    theta = atan2(sum cross(e', r'), sum dot(e', r')) and t = mean(ref) - R(theta) mean(est).
    ``compose(T, pose)`` applies it to poses. Rotation only (det R = +1): never a reflection.
    """
    e = np.asarray(est_xy, dtype=float).reshape(-1, 2)
    r = np.asarray(ref_xy, dtype=float).reshape(-1, 2)
    if len(e) != len(r):
        raise MetricsError(f"align_se2: est has {len(e)} points, ref has {len(r)}")
    if len(e) == 0:
        raise MetricsError("align_se2: no points to align")
    me, mr = e.mean(axis=0), r.mean(axis=0)
    ec, rc = e - me, r - mr
    theta = float(np.arctan2(np.sum(ec[:, 0] * rc[:, 1] - ec[:, 1] * rc[:, 0]),
                             np.sum(ec[:, 0] * rc[:, 0] + ec[:, 1] * rc[:, 1])))
    c, s = np.cos(theta), np.sin(theta)
    t = mr - np.array([c * me[0] - s * me[1], s * me[0] + c * me[1]])
    return np.array([t[0], t[1], theta])


def _check_traj(name: str, t: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t, dtype=float).reshape(-1)
    p = np.asarray(p, dtype=float)
    if p.ndim != 2 or p.shape != (len(t), 3):
        raise MetricsError(f"{name}: poses must have shape ({len(t)}, 3) to match the stamps, got {p.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
        raise MetricsError(f"{name}: stamps and poses must be finite")
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        raise MetricsError(f"{name}: stamps must be strictly increasing")
    return t, p


def associate(t_est: np.ndarray, poses_est: np.ndarray, t_ref: np.ndarray, poses_ref: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(stamps, est poses, reference poses interpolated at those stamps) for est stamps inside the
    reference's time span."""
    t_est, poses_est = _check_traj("estimate", t_est, poses_est)
    t_ref, poses_ref = _check_traj("reference", t_ref, poses_ref)
    if len(t_ref) == 0:
        raise MetricsError("reference: no poses")
    inside = (t_est >= t_ref[0]) & (t_est <= t_ref[-1])
    t = t_est[inside]
    return t, poses_est[inside], interpolate_poses(t, t_ref, poses_ref)


@dataclass(frozen=True)
class AteResult:
    rmse_m: float
    mean_m: float
    max_m: float
    n: int
    alignment: tuple[float, float, float]   # [tx m, ty m, theta rad] applied to the estimate

    def as_dict(self) -> dict:
        return asdict(self)


def ate(t_est: np.ndarray, poses_est: np.ndarray, t_ref: np.ndarray, poses_ref: np.ndarray) -> AteResult:
    """Absolute trajectory error after SE(2) alignment of the estimate's positions onto the reference."""
    _, e, r = associate(t_est, poses_est, t_ref, poses_ref)
    if len(e) < 2:
        raise MetricsError(f"ate: only {len(e)} estimate stamps fall inside the reference's time span "
                           f"(need >= 2)")
    T = align_se2(e[:, :2], r[:, :2])
    err = np.hypot(*(compose(T, e)[:, :2] - r[:, :2]).T)
    return AteResult(float(np.sqrt(np.mean(err ** 2))), float(np.mean(err)), float(np.max(err)), len(err),
                     (float(T[0]), float(T[1]), float(T[2])))


def ate_rmse(t_est: np.ndarray, poses_est: np.ndarray, t_ref: np.ndarray, poses_ref: np.ndarray) -> float:
    """ATE RMSE [m] after SE(2) alignment (see ``ate``)."""
    return ate(t_est, poses_est, t_ref, poses_ref).rmse_m


@dataclass(frozen=True)
class RpeResult:
    trans_rmse_m: float
    trans_mean_m: float
    rot_rmse_rad: float
    rot_mean_rad: float
    n_pairs: int
    delta_m: float

    def as_dict(self) -> dict:
        return asdict(self)


def _pose_pair_errors(ref_a, ref_b, est_a, est_b) -> tuple[np.ndarray, np.ndarray]:
    err = between(between(ref_a, ref_b), between(est_a, est_b))
    return np.hypot(err[:, 0], err[:, 1]), np.abs(wrap_angle(err[:, 2]))


def rpe(t_est: np.ndarray, poses_est: np.ndarray, t_ref: np.ndarray, poses_ref: np.ndarray,
        delta_m: float = 1.0) -> RpeResult:
    """Relative pose error over ``delta_m`` of travelled distance.

    For every associated stamp i, j is the first later stamp at which the reference has travelled at
    least ``delta_m`` further (path length of its positions); the error of the pair is
    (ref_i^-1 ref_j)^-1 (est_i^-1 est_j), its translational norm [m] and absolute rotation [rad].
    No alignment is needed (relative motions are frame-free). A path shorter than ``delta_m`` gives
    ``n_pairs = 0`` and NaN errors.
    """
    if not (np.isfinite(delta_m) and delta_m > 0):
        raise MetricsError(f"rpe: delta_m must be positive, got {delta_m}")
    _, e, r = associate(t_est, poses_est, t_ref, poses_ref)
    if len(e) < 2:
        return RpeResult(float("nan"), float("nan"), float("nan"), float("nan"), 0, float(delta_m))
    dist = path_length(r)
    j = np.searchsorted(dist, dist + delta_m - 1e-12, side="left")
    i = np.flatnonzero(j < len(dist))
    j = j[i]
    if len(i) == 0:
        return RpeResult(float("nan"), float("nan"), float("nan"), float("nan"), 0, float(delta_m))
    tr, rot = _pose_pair_errors(r[i], r[j], e[i], e[j])
    return RpeResult(float(np.sqrt(np.mean(tr ** 2))), float(np.mean(tr)), float(np.sqrt(np.mean(rot ** 2))),
                     float(np.mean(rot)), len(i), float(delta_m))


@dataclass(frozen=True)
class RelationResult:
    trans_mean_m: float
    trans_std_m: float
    rot_mean_deg: float
    rot_std_deg: float
    n: int

    def as_dict(self) -> dict:
        return asdict(self)


def relation_error(t_est: np.ndarray, poses_est: np.ndarray, rel_t1: np.ndarray, rel_t2: np.ndarray,
                   rel_motion: np.ndarray) -> RelationResult:
    """Kuemmerle et al. 2009 relation error on arrays: mean +- std of the translational [m] and absolute
    rotational [deg] error of (est(t1)^-1 est(t2)) against each reference relation ``rel_motion``
    (K, 3) [x, y, yaw] (pose of t2 in the frame of t1). Poses are interpolated at the relation stamps;
    relations with a stamp outside the estimate's span are left out (``n`` counts the used ones).
    ``evaluation/relations.py`` reads relation files and keeps the per-relation errors; this is the
    array-level form (the two are cross-checked in tests/test_relations.py).
    """
    t_est, poses_est = _check_traj("estimate", t_est, poses_est)
    t1 = np.asarray(rel_t1, dtype=float).reshape(-1)
    t2 = np.asarray(rel_t2, dtype=float).reshape(-1)
    d = np.asarray(rel_motion, dtype=float).reshape(-1, 3)
    if not (len(t1) == len(t2) == len(d)):
        raise MetricsError(f"relation_error: {len(t1)} t1, {len(t2)} t2 and {len(d)} motions must match")
    ok = (t1 >= t_est[0]) & (t1 <= t_est[-1]) & (t2 >= t_est[0]) & (t2 <= t_est[-1])
    if not np.any(ok):
        raise MetricsError("relation_error: no relation falls inside the estimate's time span")
    a = interpolate_poses(t1[ok], t_est, poses_est)
    b = interpolate_poses(t2[ok], t_est, poses_est)
    err = between(d[ok], between(a, b))
    tr = np.hypot(err[:, 0], err[:, 1])
    rot = np.degrees(np.abs(wrap_angle(err[:, 2])))
    return RelationResult(float(tr.mean()), float(tr.std()), float(rot.mean()), float(rot.std()), int(ok.sum()))


# --- maps ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MapMetrics:
    precision: float
    recall: float
    f1: float
    n_pred_occupied: int
    n_truth_occupied: int
    tolerance_cells: int
    # mean Euclidean distance (cell centres) from each predicted occupied cell to the nearest truth-occupied
    # cell, and from each truth-occupied cell to the nearest predicted one; in cells and (if cell_size_m
    # was given) metres
    mean_nearest_occupied_cells: float
    mean_nearest_predicted_cells: float
    mean_nearest_occupied_m: float | None
    mean_nearest_predicted_m: float | None
    # mean binary cross-entropy [nats] of the probability grid on observed cells (None without one)
    cross_entropy: float | None
    n_observed: int | None
    # fraction of truth-occupied cells with an observed map cell (occupied or free) within the tolerance
    coverage: float

    def as_dict(self) -> dict:
        return asdict(self)


def _canvas(arrays: list[tuple[np.ndarray, tuple[int, int]]], fill: list) -> tuple[list[np.ndarray], tuple[int, int]]:
    """Place arrays with global offsets on one common canvas covering all of them."""
    i0 = min(int(o[0]) for _, o in arrays)
    j0 = min(int(o[1]) for _, o in arrays)
    i1 = max(int(o[0]) + a.shape[1] for a, o in arrays)
    j1 = max(int(o[1]) + a.shape[0] for a, o in arrays)
    out = []
    for (a, o), f in zip(arrays, fill):
        c = np.full((j1 - j0, i1 - i0), f, dtype=a.dtype)
        di, dj = int(o[0]) - i0, int(o[1]) - j0
        c[dj:dj + a.shape[0], di:di + a.shape[1]] = a
        out.append(c)
    return out, (i0, j0)


def map_prf(grid: np.ndarray, grid_offset: tuple[int, int], truth: np.ndarray, truth_offset: tuple[int, int],
            tolerance_cells: int = 1, cell_size_m: float | None = None,
            probability: np.ndarray | None = None) -> MapMetrics:
    """Score a thresholded map (int8: 100 occupied, 0 free, -1 unknown) against a truth raster (bool).

    Both arrays are on the same global lattice (same cell size; the caller's responsibility), placed by
    their offsets. A predicted occupied cell is a true positive when a truth-occupied cell lies within
    ``tolerance_cells`` (Chebyshev distance: the (2 tol + 1)^2 square around it); recall counts the
    truth-occupied cells with a predicted occupied cell within the tolerance. F1 = 2 P R / (P + R).
    Empty sets give 0 (no prediction: precision 0; no truth: recall 0).

    ``probability`` (optional, same shape and offset as ``grid``): the occupancy probability per cell;
    the cross-entropy -mean(y log p + (1 - y) log(1 - p)) is taken over observed cells (p != 0.5, i.e.
    log-odds != 0), y = truth-occupied exactly (no tolerance), p clipped to [1e-6, 1 - 1e-6].
    Coverage uses the cells ``grid`` knows (!= -1).
    """
    g = np.asarray(grid)
    tr = np.asarray(truth, dtype=bool)
    if g.ndim != 2 or tr.ndim != 2:
        raise MetricsError(f"map_prf: grid and truth must be 2-D, got {g.shape} and {tr.shape}")
    if int(tolerance_cells) != tolerance_cells or tolerance_cells < 0:
        raise MetricsError(f"map_prf: tolerance_cells must be a non-negative integer, got {tolerance_cells}")
    bad = ~np.isin(g, (-1, 0, 100))
    if np.any(bad):
        j, i = np.argwhere(bad)[0]
        raise MetricsError(f"map_prf: grid[{j}, {i}] = {g[j, i]}: a thresholded grid holds only "
                           f"100 (occupied), 0 (free), -1 (unknown)")
    arrays = [(g.astype(np.int8), grid_offset), (tr, truth_offset)]
    fills: list = [-1, False]
    if probability is not None:
        p = np.asarray(probability, dtype=float)
        if p.shape != g.shape:
            raise MetricsError(f"map_prf: probability has shape {p.shape}, must match grid {g.shape}")
        arrays.append((p, grid_offset))
        fills.append(0.5)
    canv, _ = _canvas(arrays, fills)
    gc, tc = canv[0], canv[1]
    pred = gc == 100
    tol = int(tolerance_cells)
    square = np.ones((2 * tol + 1, 2 * tol + 1), dtype=bool)

    def dilate(m: np.ndarray) -> np.ndarray:
        return ndimage.binary_dilation(m, structure=square) if tol > 0 else m

    n_pred, n_truth = int(pred.sum()), int(tc.sum())
    precision = float((pred & dilate(tc)).sum() / n_pred) if n_pred else 0.0
    recall = float((tc & dilate(pred)).sum() / n_truth) if n_truth else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0

    def mean_nearest(src: np.ndarray, dst: np.ndarray) -> float:
        if not src.any() or not dst.any():
            return float("nan")
        return float(ndimage.distance_transform_edt(~dst)[src].mean())

    d_pred = mean_nearest(pred, tc)
    d_truth = mean_nearest(tc, pred)
    ce = n_obs = None
    if probability is not None:
        pc = canv[2]
        obs = pc != 0.5
        n_obs = int(obs.sum())
        if n_obs:
            q = np.clip(pc[obs], 1e-6, 1 - 1e-6)
            y = tc[obs]
            ce = float(-np.mean(np.where(y, np.log(q), np.log1p(-q))))
        else:
            ce = float("nan")
    coverage = float((tc & dilate(gc != -1)).sum() / n_truth) if n_truth else 0.0
    scale = None if cell_size_m is None else float(cell_size_m)
    return MapMetrics(precision, recall, float(f1), n_pred, n_truth, tol, d_pred, d_truth,
                      None if scale is None else d_pred * scale, None if scale is None else d_truth * scale,
                      ce, n_obs, coverage)
