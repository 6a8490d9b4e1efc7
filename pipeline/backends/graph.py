"""The ``graph`` back-end: short-term sonar submaps as factors in a GTSAM pose graph.

Steps (``run``):

0. ``prepare_odometry`` (off by default, see graph_config): drop odometry samples out of order
   (``odometry_despike``) and remove a heading drift per metre of path, given or estimated from the
   sharpness of long submaps (``odometry_yaw_bias_*``). With ``odometry_yaw_bias_refine_passes`` the drift
   left between the solved graph and the odometry is removed and steps 1-3 run again. The result is still
   reported at every original odometry stamp.
1. ``build_submaps``: cut the readings into submaps, in time order. Submaps use readings up to
   ``submap_max_range_m`` (longer than the final map's model cut, so that a wall is seen from several
   places), one per sensor per ``submap_reading_spacing_m`` / ``_rad`` of motion; readings beyond
   ``submap_occupied_max_range_m`` give free space only. A submap closes when the odometry has
   travelled ``submap_max_distance_m`` or turned ``submap_max_rotation_rad`` since its first reading,
   or at ``submap_maturity_readings`` readings (the thesis' count rule). A submap whose near readings
   give fewer than ``submap_sparse_min_points`` occupied cells (an open area) is rebuilt with its far
   arcs too and marked ``sparse``. Its anchor is the odometry
   pose at its first reading; its readings are placed by odometry relative to the anchor and their
   inverse-sensor-model log-odds summed (no clamp; free evidence weighted by ``submap_free_weight``)
   in a grid in the anchor frame. Cells at or above ``submap_occupied_logodds`` are the submap's
   points; straight walls are fitted to the cells above ``line_occupied_logodds`` (``factors.lines``).
2. ``build_graph``: one Pose2 node per anchor; a prior on the first; an odometry factor between
   consecutive anchors; *line* factors (Cauchy kernel) between a submap and each of its previous
   ``line_neighbours`` whose walls are collinear with its own (yaw and the offset across the walls);
   *loop* factors (Cauchy kernel) from matching the submap against a local map of the old submaps (at
   least ``loop_min_separation_m`` of path ago) near its current estimate, in a window that grows with
   the path since the estimate was last tied down, after which the graph is re-optimised so that later
   loop searches start from the corrected estimate. Optional *sequential* factors (scan-to-map against
   the submaps of the previous ``local_map_distance_m``; off by default: on the built-in rings they
   measured worse than odometry, see graph_config); *sparse* factors (Cauchy kernel) where the submap
   or one of the previous ``local_map_distance_m`` is sparse: an uncropped match against that local
   map, tied to the submap holding most of the matched cells, with the score surface's covariance
   (one isolated object: strong across its face, weak elsewhere). A match that fails gives no factor and its reason
   is counted. Online mode (``online: true``) runs ISAM2 after every submap instead.
3. Optimise: Levenberg-Marquardt (or GNC) over the whole graph from the front-end estimate; in online
   mode the last ISAM2 estimate.
4. ``correct_poses``: every odometry pose (and every reading's pose) corrected by its two surrounding
   anchors: the anchor's optimised pose composed with the odometry since that anchor, blended between
   the earlier and later anchor by time; the final grid by ``pipeline.readings.render_grid`` (one
   reading per sensor per ``render_reading_spacing_m`` / ``_rad`` of motion; the rest counted as
   ``masked_out``).
"""
from __future__ import annotations

import dataclasses
import time
from collections import Counter
from dataclasses import dataclass
from typing import Optional

import gtsam
import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from sonarslam.factors.graph import Isam2Session, PoseGraph
from sonarslam.factors.lines import extract_lines, match_lines
from sonarslam.factors.odometry import OdometryNoise, path_increments
from sonarslam.factors.registration import MatchParams, RegistrationResult, to_between_covariance, transform_points
from sonarslam.factors.registration_correlative import match_correlative
from sonarslam.factors.registration_icp import match_icp, match_kiss
from sonarslam.gridmap import OccupancyGrid
from sonarslam.gridmap.sonar_model import model_cells

from ..readings import ReadingProjector, classify_readings, render_grid
from ..recording import Recording, between, compose, interpolate_poses, wrap_angle
from .base import BackendResult, ProgressFn, progress_or_null


# Known-area masks are dilated by this many cells, so that the cells just behind a wall (never observed,
# region 3) count as known: a point pushed through a wall must be penalised, not ignored.
KNOWN_DILATION_CELLS = 2
# Submap grids sum log-odds without a practical clamp (see the module docstring).
SUBMAP_LOGODDS_CLAMP = 1e6


@dataclass
class Submap:
    """One short-term map: readings [start, stop) of the recording, anchored at ``anchor_odom``."""

    index: int
    start: int
    stop: int
    t_anchor: float
    anchor_odom: np.ndarray       # (3,) odometry pose at the first reading
    path_m: float                 # odometry path length from the start of the run to the anchor
    end_path_m: float             # ... to the submap's last reading
    logodds: np.ndarray           # (ny, nx) float32 summed log-odds in the anchor frame's lattice
    offset: tuple[int, int]       # anchor-frame lattice index (i0, j0) of logodds[0, 0]
    points: np.ndarray            # (P, 2) occupied cell centres in the anchor frame [m]
    n_used: int                   # readings fused
    distance_m: float             # odometry path length since the previous anchor
    rotation_rad: float           # summed |heading change| since the previous anchor
    lines: list = dataclasses.field(default_factory=list)   # factors.lines.Line walls in the anchor frame
    sparse: bool = False          # built with its far arcs too (too few near points: an open area)


@dataclass
class LocalMap:
    """Summed log-odds of some submaps on the lattice of one reference frame."""

    logodds: np.ndarray           # (ny, nx)
    offset: tuple[int, int]       # lattice index (i0, j0) of logodds[0, 0]
    cell_size_m: float
    known: np.ndarray             # (ny, nx) bool, nonzero log-odds dilated by KNOWN_DILATION_CELLS

    def points(self, threshold: float) -> np.ndarray:
        """(P, 2) centres of the cells at or above ``threshold``."""
        jj, ii = np.nonzero(self.logodds >= threshold)
        c = self.cell_size_m
        return np.c_[(ii + self.offset[0] + 0.5) * c, (jj + self.offset[1] + 0.5) * c]

    def known_at(self, pts: np.ndarray) -> np.ndarray:
        """(N,) bool: which of ``pts`` (N, 2, reference frame) fall on known cells."""
        return self.mask_at(self.known, pts)

    def free_at(self, pts: np.ndarray, threshold: float, margin_cells: int) -> np.ndarray:
        """(N,) bool: which of ``pts`` fall deep in free space: on cells at or below ``-threshold``
        whose neighbours within ``margin_cells`` are all so too (so a wall point of the other side that
        is a cell or two off at the guess is not taken for a phantom)."""
        free = self.logodds <= -threshold
        if margin_cells > 0:
            free = ndimage.binary_erosion(free, iterations=margin_cells, border_value=0)
        return self.mask_at(free, pts)

    def mask_at(self, mask: np.ndarray, pts: np.ndarray) -> np.ndarray:
        u = np.floor(pts / self.cell_size_m).astype(np.int64) - np.asarray(self.offset)
        ny, nx = mask.shape
        ok = (u[:, 0] >= 0) & (u[:, 0] < nx) & (u[:, 1] >= 0) & (u[:, 1] < ny)
        out = np.zeros(len(pts), dtype=bool)
        out[ok] = mask[u[ok, 1], u[ok, 0]]
        return out


def local_map(submaps: list[Submap], poses: np.ndarray, cell_size_m: float) -> LocalMap:
    """The summed log-odds of ``submaps`` with anchors at ``poses`` (S, 3) in the reference frame.

    Every nonzero cell centre of a submap is moved into the reference frame and added to the reference
    cell it falls in (nearest-cell resampling: under rotation a few reference cells get two source
    cells and a few none, a one-cell effect that the likelihood field's sigma covers).
    """
    c = cell_size_m
    xs, ls = [], []
    for sm, pose in zip(submaps, poses):
        jj, ii = np.nonzero(sm.logodds)
        if len(ii) == 0:
            continue
        ctr = np.c_[(ii + sm.offset[0] + 0.5) * c, (jj + sm.offset[1] + 0.5) * c]
        xs.append(transform_points(pose, ctr))
        ls.append(sm.logodds[jj, ii].astype(float))
    if not xs:
        return LocalMap(np.zeros((1, 1)), (0, 0), c, np.zeros((1, 1), dtype=bool))
    u = np.floor(np.concatenate(xs) / c).astype(np.int64)
    lo = u.min(axis=0) - KNOWN_DILATION_CELLS
    hi = u.max(axis=0) + KNOWN_DILATION_CELLS
    nx, ny = (hi - lo + 1)
    flat = (u[:, 1] - lo[1]) * nx + (u[:, 0] - lo[0])
    acc = np.bincount(flat, weights=np.concatenate(ls), minlength=nx * ny).reshape(ny, nx)
    seen = np.bincount(flat, minlength=nx * ny).reshape(ny, nx) > 0
    known = ndimage.binary_dilation(seen, iterations=KNOWN_DILATION_CELLS)
    return LocalMap(acc, (int(lo[0]), int(lo[1])), c, known)


def own_map(sm: Submap, cell_size_m: float) -> LocalMap:
    """The submap alone, in its anchor frame."""
    return local_map([sm], np.zeros((1, 3)), cell_size_m)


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
        icp_max_correspondence_m=cfg.icp_max_correspondence_m,
        # loops: window and prior are set per candidate by loop_search_params
        prior_sigma_xy_m=cfg.sequential_prior_sigma_xy_m if sequential else None,
        prior_sigma_yaw_rad=cfg.sequential_prior_sigma_yaw_rad)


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


def submap_config(config):
    """A copy of ``config`` whose sonar model keeps readings up to ``graph.submap_max_range_m``."""
    sub = config.model_copy(deep=True)
    sub.sonar_model.model_max_range_m = config.graph.submap_max_range_m
    return sub


def spaced_readings(recording: Recording, used: np.ndarray, dist_r: np.ndarray, rot_r: np.ndarray,
                    spacing_m: float, spacing_rad: float) -> np.ndarray:
    """(M,) bool: the used readings kept for submaps, per sensor the first one in every bin of
    ``spacing_m`` of path and ``spacing_rad`` of summed rotation (both 0: every used reading)."""
    keep = used.copy()
    if spacing_m <= 0 and spacing_rad <= 0:
        return keep
    for s in np.unique(recording.range_sensor):
        idx = np.flatnonzero(used & (recording.range_sensor == s))
        if len(idx) == 0:
            continue
        kd = np.floor(dist_r[idx] / spacing_m).astype(np.int64) if spacing_m > 0 else np.zeros(len(idx), np.int64)
        kr = np.floor(rot_r[idx] / spacing_rad).astype(np.int64) if spacing_rad > 0 else np.zeros(len(idx), np.int64)
        new = np.r_[True, (np.diff(kd) != 0) | (np.diff(kr) != 0)]
        keep[idx[~new]] = False
    return keep


def despike_odometry(poses: np.ndarray, tol_m: float, tol_rad: float, rounds: int = 20) -> np.ndarray:
    """(N,) bool: the odometry samples to keep. A sample is dropped when the path via it exceeds the direct
    path between its kept neighbours by more than ``tol_m``, or its heading changes by more than ``tol_rad``
    beyond the direct change: a sample that leaves the path and comes back (out of order in time). Never
    two neighbours in one round (a spike is one sample; its neighbours are judged again in the next
    round); the first and last samples are always kept. A genuine reversal of direction loses its one
    turning sample too, so this is for logs whose stamps are known to be jittered (graph_config)."""
    poses = np.asarray(poses, dtype=float)
    keep = np.ones(len(poses), dtype=bool)
    for _ in range(rounds):
        idx = np.flatnonzero(keep)
        if len(idx) < 3:
            break
        a, b, c = poses[idx[:-2]], poses[idx[1:-1]], poses[idx[2:]]
        via = np.hypot(*(b[:, :2] - a[:, :2]).T) + np.hypot(*(c[:, :2] - b[:, :2]).T)
        direct = np.hypot(*(c[:, :2] - a[:, :2]).T)
        via_yaw = np.abs(wrap_angle(b[:, 2] - a[:, 2])) + np.abs(wrap_angle(c[:, 2] - b[:, 2]))
        direct_yaw = np.abs(wrap_angle(c[:, 2] - a[:, 2]))
        bad = (via > direct + tol_m) | (via_yaw > direct_yaw + tol_rad)
        bad &= ~np.r_[False, bad[:-1]]
        if not bad.any():
            break
        keep[idx[1:-1][bad]] = False
    return keep


def correct_yaw_bias(poses: np.ndarray, bias_rad_per_m: float) -> np.ndarray:
    """Odometry (N, 3) with ``bias_rad_per_m`` times the path travelled added to the heading, the positions
    re-integrated: the step from sample k to k+1 (in the world frame) is rotated by bias * s_k, s_k the path
    up to sample k, which is composing the original body-frame steps onto the corrected headings."""
    poses = np.asarray(poses, dtype=float)
    out = poses.copy()
    if bias_rad_per_m == 0.0 or len(poses) < 2:
        return out
    d = np.diff(poses[:, :2], axis=0)
    s = np.r_[0.0, np.cumsum(np.hypot(d[:, 0], d[:, 1]))]
    a = bias_rad_per_m * s[:-1]
    ca, sa = np.cos(a), np.sin(a)
    rot = np.c_[ca * d[:, 0] - sa * d[:, 1], sa * d[:, 0] + ca * d[:, 1]]
    out[1:, :2] = poses[0, :2] + np.cumsum(rot, axis=0)
    out[:, 2] = wrap_angle(poses[:, 2] + bias_rad_per_m * s)
    return out


def map_blur(recording: Recording, config, bias_rad_per_m: float) -> int:
    """Cells of positive log-odds in the long submaps (``odometry_yaw_bias_window_m`` of path each, no
    rotation or count limit) of ``recording`` with its odometry corrected by ``bias_rad_per_m``: the
    fewer, the sharper (a wall seen twice under a wrong heading drift lies in two places)."""
    cal = config.model_copy(deep=True)
    g = cal.graph
    g.submap_max_distance_m = g.odometry_yaw_bias_window_m
    g.submap_max_rotation_rad = 1e9
    g.submap_maturity_readings = 10 ** 9
    g.line_factors = False
    rec = dataclasses.replace(recording, odom_pose=correct_yaw_bias(recording.odom_pose, bias_rad_per_m))
    return int(sum(np.count_nonzero(sm.logodds > 0) for sm in build_submaps(rec, cal)))


def estimate_yaw_bias(recording: Recording, config) -> tuple[float, dict[float, int]]:
    """The heading drift per metre whose long submaps are sharpest (``map_blur``), searched over the first
    ``odometry_yaw_bias_path_m`` of path on a grid of ``odometry_yaw_bias_step_rad_per_m`` within
    +-``odometry_yaw_bias_max_rad_per_m``; the minimum refined by the vertex of the parabola through it
    and its two neighbours (at the grid's edge: the edge). Returns the bias and every candidate's blur.

    The range must stay small against the window: a drift that turns a window's path by much more than
    a right angle folds the path onto itself and piles every reading up, the degenerate sharpest map
    (measured on intel with 20 m windows and +-6 deg/m: the blur falls all the way to -6 deg/m)."""
    g = config.graph
    cum, _ = path_increments(recording.odom_pose)
    stop = int(np.searchsorted(cum, g.odometry_yaw_bias_path_m, side="right"))
    stop = max(stop, min(2, len(cum)))
    t_end = recording.odom_t[stop - 1]
    mr = recording.range_t <= t_end
    head = dataclasses.replace(recording, odom_t=recording.odom_t[:stop], odom_pose=recording.odom_pose[:stop],
                               range_t=recording.range_t[mr], range_sensor=recording.range_sensor[mr],
                               range_m=recording.range_m[mr])
    step = g.odometry_yaw_bias_step_rad_per_m
    n = int(np.floor(g.odometry_yaw_bias_max_rad_per_m / step + 1e-9))
    grid = np.arange(-n, n + 1) * step
    blur = np.array([map_blur(head, config, float(b)) for b in grid], dtype=float)
    scores = {float(b): int(v) for b, v in zip(grid, blur)}
    k = int(np.argmin(blur))
    if 0 < k < len(grid) - 1:
        y0, y1, y2 = blur[k - 1], blur[k], blur[k + 1]
        den = y0 - 2.0 * y1 + y2
        off = 0.5 * (y0 - y2) / den if den > 0 else 0.0
        return float(grid[k] + np.clip(off, -0.5, 0.5) * step), scores
    return float(grid[k]), scores


def prepare_odometry(recording: Recording, config, bias_rad_per_m: Optional[float] = None
                     ) -> tuple[Recording, dict]:
    """The recording the graph works on: odometry despiked and its heading drift corrected if so
    configured (``odometry_despike``, ``odometry_yaw_bias_*``), and what was done. ``bias_rad_per_m``
    given: that drift is removed instead of the configured (or estimated) one."""
    g = config.graph
    info: dict = {}
    rec = recording
    if g.odometry_despike and len(rec.odom_t) >= 3:
        keep = despike_odometry(rec.odom_pose, g.odometry_despike_tolerance_m, g.odometry_despike_tolerance_rad)
        info["odometry_despiked"] = int(np.sum(~keep))
        rec = dataclasses.replace(rec, odom_t=rec.odom_t[keep], odom_pose=rec.odom_pose[keep])
    bias = float(g.odometry_yaw_bias_rad_per_m) if bias_rad_per_m is None else float(bias_rad_per_m)
    if bias_rad_per_m is None and g.odometry_yaw_bias_auto and rec.n_readings:
        est, scores = estimate_yaw_bias(rec, config)
        info["odometry_yaw_bias_estimated_rad_per_m"] = est
        info["odometry_yaw_bias_blur"] = {f"{k:.5f}": v for k, v in scores.items()}
        bias += est
    if bias != 0.0:
        rec = dataclasses.replace(rec, odom_pose=correct_yaw_bias(rec.odom_pose, bias))
    info["odometry_yaw_bias_rad_per_m"] = bias
    return rec, info


def residual_yaw_bias(anchor_odom: np.ndarray, anchors: np.ndarray, path_m: np.ndarray) -> float:
    """Heading drift per metre of path [rad/m] left between odometry and optimised anchors: the least-squares
    slope (through the first anchor) of the summed heading difference, optimised minus odometry, step by
    step (each step's heading change is below pi: a submap closes after submap_max_rotation_rad of turning),
    against the path from the first anchor."""
    if len(anchors) < 2:
        return 0.0
    d = wrap_angle(np.diff(anchors[:, 2])) - wrap_angle(np.diff(anchor_odom[:, 2]))
    c = np.cumsum(wrap_angle(d))
    s = np.asarray(path_m[1:], dtype=float) - float(path_m[0])
    den = float(np.sum(s * s))
    return float(np.sum(s * c) / den) if den > 0 else 0.0


def _fuse_submap(cfg, c: float, proj: ReadingProjector, recording: Recording, anchor: np.ndarray,
                 odom_r: np.ndarray, idx: np.ndarray, far: Optional[np.ndarray]
                 ) -> tuple[np.ndarray, tuple[int, int], np.ndarray]:
    """Summed log-odds (float32, offset) and occupied points of readings ``idx`` in the frame of
    ``anchor``. ``far`` (M,) bool or None: readings whose arcs give free space only."""
    grid = OccupancyGrid(c, -SUBMAP_LOGODDS_CLAMP, SUBMAP_LOGODDS_CLAMP)
    # (proj.cells, with the far readings' ranges shortened: ``idx`` holds used readings only)
    sensor = compose(between(anchor, odom_r[idx]), proj.mount[idx])
    rng = recording.range_m[idx]
    if far is not None:
        # Far readings give free space only: their arc is wider than a corridor (2 beta r) and
        # lies where the nearest surface in the cone happens to be, not on a wall. Their free
        # cone is used up to submap_occupied_max_range_m only (the cost of a cone grows with
        # its range squared; the free space near the robot is what carves the arcs' wings).
        rng = np.where(far[idx], cfg.submap_occupied_max_range_m, rng)
    k_, ci, cj, cdl = model_cells(sensor, rng, proj.beta[idx], proj.R[idx], c, proj.params)
    if far is not None:
        keep_c = (cdl < 0) | ~far[idx[k_]]
        ci, cj, cdl = ci[keep_c], cj[keep_c], cdl[keep_c]
    if cfg.submap_free_weight != 1.0:
        # Free evidence down-weighted: a wall at grazing incidence returns no echo (specular), so
        # the cones of readings that pass it mark it free; its own perpendicular readings must
        # still win.
        cdl = np.where(cdl < 0, cfg.submap_free_weight * cdl, cdl)
    grid.add(ci, cj, cdl)
    if grid.empty:
        return np.zeros((1, 1), dtype=np.float32), (0, 0), np.zeros((0, 2))
    lo = grid.logodds.astype(np.float32)
    off = (int(grid.offset[0]), int(grid.offset[1]))
    jj, ii = np.nonzero(lo >= cfg.submap_occupied_logodds)
    pts = np.c_[(ii + off[0] + 0.5) * c, (jj + off[1] + 0.5) * c]
    return lo, off, pts


def build_submaps(recording: Recording, config, progress: Optional[ProgressFn] = None) -> list[Submap]:
    """Cut ``recording`` into submaps (see the module docstring). Readings are all assigned to a submap;
    a recording without readings gives no submap."""
    cfg = config.graph
    m = recording.n_readings
    if m == 0:
        return []
    proj = ReadingProjector(recording, submap_config(config))
    odom_r = recording.reading_poses()
    cum_d, cum_r = path_increments(recording.odom_pose)
    dist_r = np.interp(recording.range_t, recording.odom_t, cum_d)
    rot_r = np.interp(recording.range_t, recording.odom_t, cum_r)
    keep = spaced_readings(recording, proj.used, dist_r, rot_r, cfg.submap_reading_spacing_m,
                           cfg.submap_reading_spacing_rad)
    cum_used = np.r_[0, np.cumsum(keep)]          # kept readings in [0, k)
    far = None
    if cfg.submap_occupied_max_range_m is not None:
        # echoes only: a used no-echo reading (sonar_model.no_echo_free_range_m set) keeps its own reach
        r_ = recording.range_m
        far = np.isfinite(r_) & (np.nan_to_num(r_, nan=0.0) >= cfg.submap_occupied_max_range_m)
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
        idx = s + np.flatnonzero(keep[s:e])
        anchor = odom_r[s]
        sparse = False
        if len(idx):
            lo, off, pts = _fuse_submap(cfg, c, proj, recording, anchor, odom_r, idx, far)
            if far is not None and len(pts) < cfg.submap_sparse_min_points:
                # Open area: the near readings found (almost) nothing, so the far arcs are the only
                # structure there is. The far-arc rule exists for corridors (an arc that spans the
                # corridor lies wherever the nearest wall in the cone is); a submap with fewer than
                # submap_sparse_min_points near occupied cells has no such walls in reach, and its far
                # echoes come from isolated objects, where the summed arcs of several readings meet.
                lo2, off2, pts2 = _fuse_submap(cfg, c, proj, recording, anchor, odom_r, idx, None)
                if len(pts2) > len(pts):
                    lo, off, pts, sparse = lo2, off2, pts2, True
        else:
            lo, off, pts = np.zeros((1, 1), dtype=np.float32), (0, 0), np.zeros((0, 2))
        grid_empty = not np.any(lo)
        lines = []
        # No walls from a submap that turned: a sonar sweeping round smears its arcs into curves that
        # pass for short walls, and odometry's own yaw is at its worst there.
        if cfg.line_factors and not grid_empty and rot_r[e - 1] - rot_r[s] <= cfg.line_max_rotation_rad:
            jj, ii = np.nonzero(lo >= cfg.line_occupied_logodds)
            lines = extract_lines(np.c_[(ii + off[0] + 0.5) * c, (jj + off[1] + 0.5) * c], seed=len(submaps),
                                  inlier_m=cfg.line_inlier_m, min_points=cfg.line_min_points,
                                  min_length_m=cfg.line_min_length_m, max_sagitta_m=cfg.line_max_sagitta_m)
        submaps.append(Submap(len(submaps), s, e, float(recording.range_t[s]), anchor.copy(),
                              float(dist_r[s]), float(dist_r[e - 1]), lo, (int(off[0]), int(off[1])), pts,
                              int(len(idx)), float(dist_r[s] - prev_d), float(rot_r[s] - prev_r), lines,
                              sparse))
        prev_d, prev_r = dist_r[s], rot_r[s]
        s = e
        report(s, m, "submaps")
    return submaps


def crop_to_common(source: Submap, target: LocalMap, guess: np.ndarray, threshold: float, cell_size_m: float,
                   free_threshold: Optional[float] = None, free_margin_cells: int = 3
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The source points and the target's occupied points that lie where both sides have evidence, at
    ``guess`` (the source anchor in the target frame).

    Cropping *both* sides to the common known area makes a featureless corridor score the same at
    every shift along it (what a shift moves onto the other side's points at one end it moves off at the
    other): without it the score grows with the overlap and drags a match towards where the target
    knows more.
    """
    src_map = own_map(source, cell_size_m)
    src_ref = transform_points(guess, source.points)
    keep_s = target.known_at(src_ref)
    tgt = target.points(threshold)
    tgt_src = transform_points(between(guess, np.zeros(3)), tgt)
    keep_t = src_map.known_at(tgt_src)
    if free_threshold is not None:
        # Mutual carving: an occupied cell of one side deep inside the other side's free space is an
        # arc artefact (a far reading's arc spans the corridor; the other side drove through it).
        keep_s &= ~target.free_at(src_ref, free_threshold, free_margin_cells)
        keep_t &= ~src_map.free_at(tgt_src, free_threshold, free_margin_cells)
    return source.points[keep_s], tgt[keep_t]


def match_submap(cfg, sm: Submap, targets: list[Submap], target_poses: np.ndarray, guess: np.ndarray,
                 params: MatchParams, cell_size_m: float, crop: bool = True) -> RegistrationResult:
    """Register submap ``sm`` against the local map of ``targets`` (anchors at ``target_poses`` in the
    reference frame) from ``guess`` (sm's anchor in the reference frame). ``crop``: crop both sides to
    their common known area at the guess (``crop_to_common``); only meaningful when the guess is
    within a few cells, so loop matches (guess off by the drift of a lap) are not cropped."""
    lm = local_map(targets, target_poses, cell_size_m)
    if crop:
        src, tgt = crop_to_common(sm, lm, guess, cfg.submap_occupied_logodds, cell_size_m,
                                  cfg.carve_free_logodds, cfg.carve_margin_cells)
    else:
        src, tgt = sm.points, lm.points(cfg.submap_occupied_logodds)
        if len(src) and len(tgt):
            # The acceptance test is made on the overlap at the result (below), not on all points: a
            # revisit from another side sees things the old submaps never saw.
            r = register(cfg, src, tgt, guess, dataclasses.replace(params, min_inlier_fraction=0.0))
            if not r.ok:
                return r
            at = transform_points(r.pose, src)
            over = lm.known_at(at)
            d, _ = cKDTree(tgt).query(at[over], k=1, distance_upper_bound=params.inlier_distance_m + 1e-9)
            n_over = int(over.sum())
            frac = float(np.mean(d <= params.inlier_distance_m)) if n_over else 0.0
            r.inlier_fraction = frac
            r.info["overlap_points"] = n_over
            if n_over < params.min_source_points:
                r.ok, r.reason = False, "low_overlap"
            elif frac < params.min_inlier_fraction:
                r.ok, r.reason = False, "low_inlier_fraction"
            return r
    if len(src) < cfg.min_overlap_fraction * max(len(sm.points), 1):
        return RegistrationResult(False, guess.copy(), np.full((3, 3), np.nan), reason="low_overlap",
                                  n_source=len(src), n_target=len(tgt))
    return register(cfg, src, tgt, guess, params)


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
    wxy = float(np.clip(cfg.loop_drift_xy_per_m * drift_path_m, cfg.loop_tracking_window_xy_m, cfg.loop_window_xy_m))
    wyaw = float(np.clip(cfg.loop_drift_yaw_per_m * drift_path_m, cfg.loop_tracking_window_yaw_rad,
                         cfg.loop_window_yaw_rad))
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


@dataclass
class GraphBuild:
    graph: PoseGraph
    estimate: np.ndarray              # (K, 3) front-end (or ISAM2) estimate of the anchors
    reasons: Counter                  # registration failures by kind and reason
    loops_tried: int
    loops_added: int
    loops_injected: int
    isam: Optional[Isam2Session]
    timings: dict
    injected: list                    # the FactorRecords of graph.debug_injected_loops


def injected_loops(cfg, n: int) -> dict[int, list[tuple[int, np.ndarray, np.ndarray]]]:
    """``graph.debug_injected_loops`` as {later node: [(earlier node, measured pose, covariance)]}."""
    out: dict[int, list] = {}
    for q in cfg.debug_injected_loops:
        a = int(round(q.from_fraction * (n - 1)))
        b = int(round(q.to_fraction * (n - 1)))
        if a == b:
            continue
        i, j = min(a, b), max(a, b)
        cov = np.diag([q.sigma_xy_m ** 2, q.sigma_xy_m ** 2, q.sigma_yaw_rad ** 2])
        out.setdefault(j, []).append((i, np.array(q.pose, dtype=float), cov))
    return out


def build_graph(submaps: list[Submap], config, progress: Optional[ProgressFn] = None) -> GraphBuild:
    """Nodes and factors for ``submaps`` (time order); in online mode also runs ISAM2 as it goes."""
    cfg = config.graph
    c = float(config.grid.cell_size_m)
    noise = OdometryNoise(cfg.odometry_floor_xy_m, cfg.odometry_xy_var_m2_per_m, cfg.odometry_floor_yaw_rad,
                          cfg.odometry_yaw_var_rad2_per_m, cfg.odometry_yaw_var_rad2_per_rad)
    seq_params = match_params(cfg, c, sequential=True)
    sparse_params = dataclasses.replace(seq_params, min_inlier_fraction=cfg.sparse_min_inlier_fraction)
    loop_params = match_params(cfg, c, sequential=False)
    last_good_loop_path = -np.inf        # path length at the last loop the optimiser kept
    pg = PoseGraph(cfg.loop_kernel, cfg.loop_kernel_scale,
                   ("loop", "line", "sparse", "sequential") if cfg.sequential_robust else ("loop", "line", "sparse"))
    isam = Isam2Session(pg) if cfg.online else None
    est = np.zeros((len(submaps), 3))
    path = np.array([s.path_m for s in submaps])
    end_path = np.array([s.end_path_m for s in submaps])
    inject = injected_loops(cfg, len(submaps))
    reasons: Counter = Counter()
    loops_tried = loops_added = loops_injected = 0
    injected_records: list = []
    timings = {"sequential": 0.0, "loop": 0.0, "reoptimize": 0.0}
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
        # --- sequential: scan-to-map against the previous local_map_distance_m of path -------------
        t0 = time.perf_counter()
        js = [j for j in range(k) if end_path[j] >= path[k] - cfg.local_map_distance_m] or [k - 1]
        sparse_here = (not cfg.sequential and cfg.sparse_sequential
                       and (sm.sparse or any(submaps[j].sparse for j in js)))
        if cfg.sequential:
            r = match_submap(cfg, sm, [submaps[j] for j in js], between(est[k - 1], est[js]), z_odo,
                             seq_params, c, crop=cfg.sequential_crop)
            if r.ok:
                cov = to_between_covariance(r.pose, inflated(r.covariance_target, cfg.sequential_extra_sigma_xy_m,
                                                             cfg.sequential_extra_sigma_yaw_rad))
                if cfg.sequential_gate_chi2 is not None and \
                        odometry_disagreement(z_odo, cov_odo, r.pose, cov) > cfg.sequential_gate_chi2:
                    r.ok, r.reason = False, "disagrees_with_odometry"
            if r.ok:
                pg.add("sequential", k - 1, k, r.pose, cov)
                z_step = _fuse(z_odo, cov_odo, r.pose, cov)
            else:
                reasons[f"sequential_{r.reason}"] += 1
        elif sparse_here:
            # Open area: match against the local map of the last local_map_distance_m uncropped (the
            # overlap test is made at the result), and tie the result to the submap that holds the
            # matched objects (most inliers), not to k-1: at a corner k-1 is the turn, which saw nothing.
            sub = [submaps[j] for j in js]
            ref_poses = between(est[k - 1], est[js])
            r = match_submap(cfg, sm, sub, ref_poses, z_odo, sparse_params, c, crop=False)
            if r.ok:
                j = js[best_support(sub, ref_poses, transform_points(r.pose, sm.points), cfg.submap_occupied_logodds,
                                    cfg.inlier_distance_m, c)]
                z_jk, cov_j = reframe(ref_poses[js.index(j)], r.pose, r.covariance_target)
                cov = to_between_covariance(z_jk, inflated(cov_j, cfg.sequential_extra_sigma_xy_m,
                                                           cfg.sequential_extra_sigma_yaw_rad))
                z_pred = compose(between(est[j], est[k - 1]), z_odo)
                cov_pred = noise.covariance(sm.path_m - submaps[j].path_m,
                                            sum(submaps[q].rotation_rad for q in range(j + 1, k + 1)))
                if cfg.sparse_gate_chi2 is not None and \
                        odometry_disagreement(z_pred, cov_pred, z_jk, cov) > cfg.sparse_gate_chi2:
                    r.ok, r.reason = False, "disagrees_with_odometry"
            if r.ok:
                pg.add("sparse", j, k, z_jk, cov)
            else:
                reasons[f"sparse_{r.reason}"] += 1
        # --- line: collinear walls of this submap and the previous one (factors.lines) -------------
        if cfg.line_factors:
            for dk in range(1, min(cfg.line_neighbours, k) + 1):
                i = k - dk
                # odometry-predicted a_T_b from the estimate of i and the odometry since k-1
                z_pred = compose(between(est[i], est[k - 1]), z_step)
                cov_pred = noise.covariance(sm.path_m - submaps[i].path_m,
                                            sum(submaps[q].rotation_rad for q in range(i + 1, k + 1)))
                lm_ = match_lines(submaps[i].lines, sm.lines, z_pred, cfg.line_max_angle_rad,
                                  cfg.line_max_offset_m, cfg.line_max_gap_m, sigma_scale=cfg.line_sigma_scale)
                if not lm_.ok:
                    reasons[f"line_{lm_.reason}"] += 1
                    continue
                cov = to_between_covariance(lm_.pose, lm_.covariance)
                if cfg.sequential_gate_chi2 is not None and \
                        odometry_disagreement(z_pred, cov_pred, lm_.pose, cov) > cfg.sequential_gate_chi2:
                    reasons["line_disagrees_with_odometry"] += 1
                    continue
                pg.add("line", i, k, lm_.pose, cov)
                if dk == 1:
                    z_step = _fuse(z_step, cov_odo, lm_.pose, cov)
        est[k] = compose(est[k - 1], z_step)
        timings["sequential"] += time.perf_counter() - t0
        # --- loop closures: a local map of old submaps near the current estimate --------------------
        t0 = time.perf_counter()
        new_loop = False
        real_loop = None
        if cfg.loop_closures and cfg.loop_max_per_submap > 0:
            older = np.flatnonzero(end_path[:k] <= path[k] - cfg.loop_min_separation_m)
            if len(older):
                d = np.hypot(est[older, 0] - est[k, 0], est[older, 1] - est[k, 1])
                near = older[d <= cfg.loop_search_radius_m]
                if len(near):
                    j = int(near[np.argmin(d[d <= cfg.loop_search_radius_m])])
                    loops_tried += 1
                    r = match_submap(cfg, sm, [submaps[q] for q in near], between(est[j], est[near]),
                                     between(est[j], est[k]),
                                     loop_search_params(cfg, loop_params, path[k] - max(path[j], last_good_loop_path)),
                                     c, crop=False)
                    if r.ok:
                        cov = inflated(r.covariance_target, cfg.loop_extra_sigma_xy_m, cfg.loop_extra_sigma_yaw_rad)
                        real_loop = pg.add("loop", j, k, r.pose, to_between_covariance(r.pose, cov))
                        loops_added += 1
                        new_loop = True
                    else:
                        reasons[f"loop_{r.reason}"] += 1
        for i, z, cov in inject.get(k, []):
            injected_records.append(pg.add("loop", i, k, z, cov))
            loops_injected += 1
            new_loop = True
        timings["loop"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        if isam is not None:
            est[: k + 1] = isam.step()
        elif new_loop:
            # Re-optimise so that the local maps of the submaps to come sit on the corrected estimate.
            est[: k + 1] = pg.optimize(cfg.max_iterations, cfg.relative_error_tol, initial=est[: k + 1]).poses
        if real_loop is not None and pg.factor_weight(real_loop, est) >= cfg.loop_accept_weight:
            last_good_loop_path = path[k]
        real_loop = None
        timings["reoptimize"] += time.perf_counter() - t0
        report(k + 1, len(submaps), "graph")
    return GraphBuild(pg, est, reasons, loops_tried, loops_added, loops_injected, isam, timings, injected_records)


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
    original = recording
    recording, odo_info = prepare_odometry(original, config)
    timings["prepare_odometry"] = time.perf_counter() - t0
    extra: dict = {"registration": cfg.registration, "online": bool(cfg.online), **odo_info}
    biases = [odo_info["odometry_yaw_bias_rad_per_m"]]
    refine = cfg.odometry_yaw_bias_refine_passes

    def add_time(key: str, t_start: float) -> None:
        timings[key] = timings.get(key, 0.0) + time.perf_counter() - t_start

    while True:
        # The corrected trajectory is reported at every original odometry stamp, from the prepared odometry.
        odom_out = (original.odom_pose if recording is original
                    else interpolate_poses(original.odom_t, recording.odom_t, recording.odom_pose))
        t0 = time.perf_counter()
        submaps = build_submaps(recording, config, progress)
        add_time("submaps", t0)
        extra["submaps"] = len(submaps)
        if not submaps:
            # No readings: the odometry is all there is (one node, nothing to optimise).
            poses = odom_out.copy()
            grid, counts = render_grid(recording, np.zeros((0, 3)), config)
            extra.update({"nodes": 0, "factors": {}, "loop_closures_accepted": 0, "loop_closures_rejected": 0,
                          "optimizer_iterations": 0, "final_error": 0.0, "registration_rejected": {}})
            return BackendResult("graph", original.odom_t.copy(), poses, grid, counts, timings, extra)
        t1 = time.perf_counter()
        gb = build_graph(submaps, config, progress)
        add_time("graph", t1)
        for k, v in gb.timings.items():
            timings[f"graph_{k}"] = timings.get(f"graph_{k}", 0.0) + v
        t2 = time.perf_counter()
        pg = gb.graph
        if gb.isam is not None:
            anchors = gb.estimate
            iterations = gb.isam.updates
            final_error = float(pg.graph.error(gb.isam.estimate))
            initial_error = float(pg.graph.error(pg.initial))
            loop_w = pg.loop_weights(anchors)
        else:
            res = pg.optimize(cfg.max_iterations, cfg.relative_error_tol, initial=gb.estimate)
            anchors, iterations = res.poses, res.iterations
            final_error, initial_error, loop_w = res.final_error, res.initial_error, res.loop_weights
        add_time("optimize", t2)
        if refine <= 0:
            break
        # Refinement: the heading drift left in the prepared odometry, as the optimised graph sees it; run again
        # with it removed (graph_config: odometry_yaw_bias_refine_passes).
        db = residual_yaw_bias(np.array([sm.anchor_odom for sm in submaps]), anchors,
                               np.array([sm.path_m for sm in submaps]))
        if abs(db) < cfg.odometry_yaw_bias_refine_tol_rad_per_m:
            break
        refine -= 1
        t0 = time.perf_counter()
        recording, _ = prepare_odometry(original, config, bias_rad_per_m=biases[-1] + db)
        add_time("prepare_odometry", t0)
        biases.append(biases[-1] + db)
    extra["odometry_yaw_bias_passes"] = biases
    extra["odometry_yaw_bias_rad_per_m"] = biases[-1]
    t3 = time.perf_counter()
    t_anchor = np.array([s.t_anchor for s in submaps])
    anchor_odom = np.array([s.anchor_odom for s in submaps])
    poses = correct_poses(original.odom_t, odom_out, t_anchor, anchor_odom, anchors)
    poses_r = correct_poses(recording.range_t, recording.reading_poses(), t_anchor, anchor_odom, anchors)
    timings["correct"] = time.perf_counter() - t3
    t4 = time.perf_counter()
    mask = None
    if cfg.render_reading_spacing_m > 0 or cfg.render_reading_spacing_rad > 0:
        # One reading per sensor per spacing of motion: a slow robot's consecutive readings repeat each
        # other, and the render's cost should grow with the path, not the sample rate. The readings left
        # out are counted by render_grid as masked_out.
        used, _ = classify_readings(recording, config.sonar_model)
        cum_d, cum_r = path_increments(recording.odom_pose)
        mask = spaced_readings(recording, used, np.interp(recording.range_t, recording.odom_t, cum_d),
                               np.interp(recording.range_t, recording.odom_t, cum_r),
                               cfg.render_reading_spacing_m, cfg.render_reading_spacing_rad)
    grid, counts = render_grid(recording, poses_r, config, mask=mask, progress=progress)
    timings["render_map"] = time.perf_counter() - t4
    accepted = int(np.sum(loop_w >= cfg.loop_accept_weight))
    n_loops = gb.loops_added + gb.loops_injected
    extra.update({
        "nodes": int(pg.n_nodes),
        "factors": pg.counts(),
        "loop_closures_tried": int(gb.loops_tried),
        "loop_closures_injected": int(gb.loops_injected),
        "loop_closures_accepted": accepted,
        # rejected = matches that failed a test (no factor) + factors the robust kernel switched off
        "loop_closures_rejected": int(gb.loops_tried - gb.loops_added + (n_loops - accepted)),
        "loop_closures_downweighted": int(n_loops - accepted),
        "loop_weights": [float(w) for w in loop_w],
        "injected_loop_weights": [float(pg.factor_weight(r, anchors)) for r in gb.injected],
        "optimizer_iterations": int(iterations),
        "initial_error": initial_error,
        "final_error": final_error,
        "registration_rejected": dict(sorted(gb.reasons.items())),
        "submap_points_mean": float(np.mean([len(s.points) for s in submaps])),
        "anchor_t": t_anchor.tolist(),
        "anchor_poses": anchors.tolist(),
    })
    # The optimised graph for the g2o export: every between factor (loops the kernel switched off too,
    # so a reader can re-optimise with its own kernel), information = covariance^-1.
    edges = [(r.i, r.j, tuple(float(v) for v in r.measured), np.linalg.inv(r.covariance))
             for r in pg.records if r.kind != "prior"]
    return BackendResult("graph", original.odom_t.copy(), poses, grid, counts, timings, extra,
                         pose_graph=(anchors.copy(), edges))
