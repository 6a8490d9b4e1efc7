"""Short-term submaps: readings cut by path, rotation and count, fused in their anchor's frame."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Optional

import numpy as np

from sonarslam.factors.lines import extract_lines
from sonarslam.factors.odometry import path_increments
from sonarslam.gridmap import fuse_readings

from ...recording import Recording
from sonarslam.factors.se2 import between, compose
from ...render import ReadingProjector
from ..base import ProgressFn, progress_or_null
from .heading import side_looking, wall_frame

# Submap grids carry this margin of empty cells around what was fused (a fresh OccupancyGrid's growth
# margin, which the first generation's grids had).
SUBMAP_PAD_CELLS = 16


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
    wall_frame: Optional[tuple[float, float]] = None   # heading.wall_frame (psi, sigma) or None


def submap_config(config):
    """A copy of ``config`` whose sonar model keeps readings up to ``graph.submap_max_range_m``."""
    sub = config.model_copy(deep=True)
    sub.sonar_model.model_max_range_m = config.graph.submaps.max_range_m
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


def _fuse_submap(cfg, c: float, proj: ReadingProjector, recording: Recording, anchor: np.ndarray,
                 odom_r: np.ndarray, idx: np.ndarray, far: Optional[np.ndarray]
                 ) -> tuple[np.ndarray, tuple[int, int], np.ndarray]:
    """Summed log-odds (float32, offset) and occupied points of readings ``idx`` in the frame of
    ``anchor`` (``gridmap.fuse_readings``: no clamp, free evidence weighted). ``far`` (M,) bool or None:
    readings whose arcs give free space only."""
    sensor = compose(between(anchor, odom_r[idx]), proj.mount[idx])
    rng = recording.range_m[idx]
    free_only = None
    if far is not None:
        # Far readings give free space only: their arc is wider than a corridor (2 beta r) and lies where
        # the nearest surface in the cone happens to be, not on a wall. Their free cone is used up to
        # occupied_max_range_m only (the cost of a cone grows with its range squared; the free space near
        # the robot is what carves the arcs' wings).
        rng = np.where(far[idx], cfg.submaps.occupied_max_range_m, rng)
        free_only = far[idx]
    # Free evidence down-weighted: a wall at grazing incidence returns no echo (specular), so the cones of
    # readings that pass it mark it free; its own perpendicular readings must still win.
    lo, off = fuse_readings(sensor, rng, proj.beta[idx], proj.R[idx], c, proj.params, free_only=free_only,
                            free_weight=cfg.submaps.free_weight, clamp=None, dtype=np.float32,
                            pad_cells=SUBMAP_PAD_CELLS)
    if lo.size == 0:
        return np.zeros((1, 1), dtype=np.float32), (0, 0), np.zeros((0, 2))
    off = (int(off[0]), int(off[1]))
    jj, ii = np.nonzero(lo >= cfg.submaps.occupied_logodds)
    pts = np.c_[(ii + off[0] + 0.5) * c, (jj + off[1] + 0.5) * c]
    return lo, off, pts


def _echo_points(proj: ReadingProjector, recording: Recording, anchor: np.ndarray, odom_r: np.ndarray,
                 idx: np.ndarray, max_range_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The axis points (P, 2) of readings ``idx`` with an echo below ``max_range_m`` in the anchor frame,
    their sensors (P,) and the robot's heading (P,) in that frame."""
    rng = recording.range_m[idx]
    ok = np.isfinite(rng) & (rng < max_range_m)
    robot = between(anchor, odom_r[idx[ok]])
    sensor = compose(robot, proj.mount[idx[ok]])
    r = rng[ok]
    pts = np.c_[sensor[:, 0] + r * np.cos(sensor[:, 2]), sensor[:, 1] + r * np.sin(sensor[:, 2])]
    return pts, recording.range_sensor[idx[ok]], robot[:, 2]


def _axis_cells(proj: ReadingProjector, recording: Recording, anchor: np.ndarray, odom_r: np.ndarray,
                idx: np.ndarray, c: float, max_range_m: float) -> np.ndarray:
    """The cell centres (P, 2) hit by the axis points of readings ``idx`` with an echo below
    ``max_range_m`` (``submaps.points: axis``), each cell once, in lattice order."""
    pts = _echo_points(proj, recording, anchor, odom_r, idx, max_range_m)[0]
    if not len(pts):
        return np.zeros((0, 2))
    cells = np.unique(np.floor(pts / c).astype(np.int64), axis=0)
    return (cells + 0.5) * c


def submap_end(sub_cfg, cum_used: np.ndarray, dist_r: np.ndarray, rot_r: np.ndarray, s: int, m: int) -> int:
    """The end (exclusive) of the submap that starts at reading ``s`` of ``m``: the first index at which
    each rule (``maturity_readings`` kept readings, ``max_distance_m``, ``max_rotation_rad``) is met.
    ``cum_used`` (m+1,): kept readings in [0, k); ``dist_r``, ``rot_r`` (m,) cumulative path and rotation."""
    e_count = int(np.searchsorted(cum_used, cum_used[s] + sub_cfg.maturity_readings, side="left"))
    e_dist = int(np.searchsorted(dist_r, dist_r[s] + sub_cfg.max_distance_m, side="left"))
    e_rot = int(np.searchsorted(rot_r, rot_r[s] + sub_cfg.max_rotation_rad, side="left"))
    return max(s + 1, min(e_count, e_dist, e_rot, m))


def make_submap(cfg, c: float, proj: ReadingProjector, recording: Recording, odom_r: np.ndarray,
                dist_r: np.ndarray, rot_r: np.ndarray, keep: np.ndarray, far: Optional[np.ndarray], index: int,
                s: int, e: int, prev_d: float, prev_r: float, fuse: bool = True) -> Submap:
    """Submap ``index`` of readings [s, e) fused in the frame of reading s's odometry pose (``cfg`` the
    ``graph`` section; ``prev_d``, ``prev_r``: the path and rotation at the previous anchor). ``fuse``
    false: the cut and the wall frame only (no grid, points or lines)."""
    idx = s + np.flatnonzero(keep[s:e])
    anchor = odom_r[s]
    sparse = False
    if len(idx) and fuse:
        lo, off, pts = _fuse_submap(cfg, c, proj, recording, anchor, odom_r, idx, far)
        if far is not None and len(pts) < cfg.submaps.sparse_min_points:
            # Open area: the near readings found (almost) nothing, so the far arcs are the only
            # structure there is. The far-arc rule exists for corridors (an arc that spans the
            # corridor lies wherever the nearest wall in the cone is); a submap with fewer than
            # submap_sparse_min_points near occupied cells has no such walls in reach, and its far
            # echoes come from isolated objects, where the summed arcs of several readings meet.
            lo2, off2, pts2 = _fuse_submap(cfg, c, proj, recording, anchor, odom_r, idx, None)
            if len(pts2) > len(pts):
                lo, off, pts, sparse = lo2, off2, pts2, True
        if cfg.submaps.points == "axis":
            pts = _axis_cells(proj, recording, anchor, odom_r, idx, c, cfg.submaps.occupied_max_range_m
                              or np.inf)
    else:
        lo, off, pts = np.zeros((1, 1), dtype=np.float32), (0, 0), np.zeros((0, 2))
    grid_empty = not np.any(lo)
    lines = []
    # No walls from a submap that turned: a sonar sweeping round smears its arcs into curves that
    # pass for short walls, and odometry's own yaw is at its worst there.
    if fuse and cfg.lines.enabled and not grid_empty and rot_r[e - 1] - rot_r[s] <= cfg.lines.max_rotation_rad:
        jj, ii = np.nonzero(lo >= cfg.lines.occupied_logodds)
        lines = extract_lines(np.c_[(ii + off[0] + 0.5) * c, (jj + off[1] + 0.5) * c], seed=index,
                              inlier_m=cfg.lines.inlier_m, min_points=cfg.lines.min_points,
                              min_length_m=cfg.lines.min_length_m, max_sagitta_m=cfg.lines.max_sagitta_m)
    frame = None
    if cfg.heading.enabled is True and len(idx):       # "auto" is resolved by graph.run
        frame = wall_frame(*_echo_points(proj, recording, anchor, odom_r, idx, cfg.heading.echo_max_range_m),
                           cfg.heading, side_looking(recording.ring.poses()[:, 2]))
    return Submap(index, s, e, float(recording.range_t[s]), anchor.copy(),
                  float(dist_r[s]), float(dist_r[e - 1]), lo, (int(off[0]), int(off[1])), pts,
                  int(len(idx)), float(dist_r[s] - prev_d), float(rot_r[s] - prev_r), lines,
                  sparse, frame)


def build_submaps(recording: Recording, config, progress: Optional[ProgressFn] = None,
                  fuse: bool = True) -> list[Submap]:
    """Cut ``recording`` into submaps (see the module docstring). Readings are all assigned to a submap;
    a recording without readings gives no submap. ``fuse`` false: the cuts and wall frames only."""
    cfg = config.graph
    m = recording.n_readings
    if m == 0:
        return []
    proj = ReadingProjector(recording, submap_config(config))
    odom_r = recording.reading_poses()
    cum_d, cum_r = path_increments(recording.odom_pose)
    dist_r = np.interp(recording.range_t, recording.odom_t, cum_d)
    rot_r = np.interp(recording.range_t, recording.odom_t, cum_r)
    keep = spaced_readings(recording, proj.used, dist_r, rot_r, cfg.submaps.reading_spacing_m,
                           cfg.submaps.reading_spacing_rad)
    cum_used = np.r_[0, np.cumsum(keep)]          # kept readings in [0, k)
    far = None
    if cfg.submaps.occupied_max_range_m is not None:
        # echoes only: a used no-echo reading (sonar_model.no_echo_free_range_m set) keeps its own reach
        r_ = recording.range_m
        far = np.isfinite(r_) & (np.nan_to_num(r_, nan=0.0) >= cfg.submaps.occupied_max_range_m)
    c = float(config.grid.cell_size_m)
    submaps: list[Submap] = []
    s = 0
    prev_d = dist_r[0]
    prev_r = rot_r[0]
    report = progress_or_null(progress)
    while s < m:
        e = submap_end(cfg.submaps, cum_used, dist_r, rot_r, s, m)
        submaps.append(make_submap(cfg, c, proj, recording, odom_r, dist_r, rot_r, keep, far, len(submaps), s, e,
                                   prev_d, prev_r, fuse))
        prev_d, prev_r = dist_r[s], rot_r[s]
        s = e
        report(s, m, "submaps")
    return submaps
