"""Readings -> grid: the ONE place where range readings are filtered and projected into a map.

``classify_readings`` decides, per reading, whether it is used and, if not, why (each reading gets exactly
one reason, checked in this order):

- ``no_echo``: NaN range (nothing detected) while ``sonar_model.no_echo_free_range_m`` is None;
  with it set, a no-echo reading is used as free space only (counted in ``used`` and ``used_no_echo``);
- ``below_min_range``: range < the sensor's min_range_m;
- ``above_max_range``: range > the sensor's max_range_m;
- ``beyond_model_range``: range >= ``sonar_model.model_max_range_m`` (the thesis left readings of
  2000 mm or more out of the model).

``counts`` holds ``total``, ``used``, ``used_echo``, ``used_no_echo`` and one entry per reason, so that
``used + sum(reasons) == total``. Readings a reader refused (``recording.rejected``) never reach here.

``ReadingProjector`` precomputes what the model needs per reading (sensor mount, beta, R) and turns
(readings, robot poses) into summed log-odds (``fuse``: the compiled kernel ``gridmap.fuse_readings``) or
sparse increments (``cells``: the numpy model); ``render_grid`` drives it in chunks over a whole log, and
the thesis back-end drives it incrementally (short-term maps).
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from sonarslam.gridmap import OccupancyGrid, SonarModelParams, fuse_readings, model_cells
from sonarslam.gridmap.fusion import GridBlocks

from .recording import Recording
from sonarslam.factors.se2 import compose

REASONS = ("no_echo", "below_min_range", "above_max_range", "beyond_model_range")

# Readings projected per batch by render_grid: bounds the memory of one batch (the model itself also
# batches by enumerated cells).
RENDER_CHUNK_READINGS = 4096


def classify_readings(recording: Recording, sonar_model_cfg) -> tuple[np.ndarray, dict[str, int]]:
    """(used mask (M,) bool, counts by reason) for every reading of ``recording``."""
    r = recording.range_m
    sens = recording.range_sensor
    mins = recording.ring.min_ranges()[sens]
    maxs = recording.ring.max_ranges()[sens]
    echo = np.isfinite(r)
    reason = np.full(len(r), -1, dtype=np.int8)  # -1 = used
    no_echo_used = sonar_model_cfg.no_echo_free_range_m is not None
    if not no_echo_used:
        reason[~echo] = 0
    with np.errstate(invalid="ignore"):
        below = echo & (r < mins)
        above = echo & (r > maxs)
        beyond = np.zeros(len(r), dtype=bool)
        if sonar_model_cfg.model_max_range_m is not None:
            beyond = echo & (r >= sonar_model_cfg.model_max_range_m)
    for k, m in ((1, below), (2, above), (3, beyond)):
        reason[(reason == -1) & m] = k
    used = reason == -1
    counts = {"total": int(len(r)), "used": int(used.sum()), "used_echo": int((used & echo).sum()),
              "used_no_echo": int((used & ~echo).sum())}
    for k, name in enumerate(REASONS):
        counts[name] = int((reason == k).sum())
    return used, counts


class ReadingProjector:
    """Turns readings of one recording into log-odds increments under one configuration."""

    def __init__(self, recording: Recording, config) -> None:
        self.recording = recording
        self.cell_size_m = float(config.grid.cell_size_m)
        smc = config.sonar_model
        self.params = SonarModelParams.from_config(smc)
        sens = recording.range_sensor
        self.mount = recording.ring.poses()[sens]                      # (M, 3) sensor in robot frame
        if smc.beam_half_angle_rad is not None:
            self.beta = np.full(len(sens), float(smc.beam_half_angle_rad))
        else:
            self.beta = recording.ring.beam_half_angles()[sens]
        if smc.evidence_max_range_m is not None:
            self.R = np.full(len(sens), float(smc.evidence_max_range_m))
        else:
            self.R = recording.ring.max_ranges()[sens]
        self.used, self.counts = classify_readings(recording, smc)
        self.echo = np.isfinite(recording.range_m)

    def cells(self, idx: np.ndarray, robot_poses: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(k, i, j, dl) of readings ``idx`` (indices into the recording) at robot poses (len(idx), 3).

        ``k`` indexes ``idx`` (which reading of the batch). Unused readings in ``idx`` contribute nothing.
        """
        idx = np.asarray(idx, dtype=np.int64)
        robot_poses = np.asarray(robot_poses, dtype=float).reshape(-1, 3)
        if len(robot_poses) != len(idx):
            raise ValueError(f"{len(idx)} readings but {len(robot_poses)} robot poses")
        keep = self.used[idx]
        sel = np.flatnonzero(keep)
        ridx = idx[sel]
        sensor_world = compose(robot_poses[sel], self.mount[ridx])
        k, i, j, dl = model_cells(sensor_world, self.recording.range_m[ridx], self.beta[ridx], self.R[ridx],
                                  self.cell_size_m, self.params)
        return sel[k], i, j, dl

    def fuse(self, idx: np.ndarray, robot_poses: np.ndarray, layer: Optional[np.ndarray] = None,
             n_layers: Optional[int] = None) -> tuple[np.ndarray, tuple[int, int]]:
        """Summed log-odds ``(logodds, (i0, j0))`` of readings ``idx`` at robot poses (len(idx), 3), as
        ``gridmap.fuse_readings`` (``layer`` (len(idx),): which of ``n_layers`` grids each reading goes to).
        Unused readings in ``idx`` contribute nothing."""
        idx = np.asarray(idx, dtype=np.int64)
        robot_poses = np.asarray(robot_poses, dtype=float).reshape(-1, 3)
        if len(robot_poses) != len(idx):
            raise ValueError(f"{len(idx)} readings but {len(robot_poses)} robot poses")
        sel = np.flatnonzero(self.used[idx])
        ridx = idx[sel]
        sensor_world = compose(robot_poses[sel], self.mount[ridx])
        return fuse_readings(sensor_world, self.recording.range_m[ridx], self.beta[ridx], self.R[ridx],
                             self.cell_size_m, self.params,
                             layer=None if layer is None else np.asarray(layer)[sel], n_layers=n_layers)

    def integrate(self, grid: OccupancyGrid, idx: np.ndarray, robot_poses: np.ndarray) -> int:
        """Fuse readings ``idx`` at ``robot_poses`` into ``grid`` (summed, then added and clamped: one
        ``OccupancyGrid.add`` of their increments); returns how many were used."""
        acc, (i0, j0) = self.fuse(idx, robot_poses)
        if acc.size:
            grid.add_window(i0, j0, acc)
        return int(self.used[np.asarray(idx, dtype=np.int64)].sum())


def new_grid(config) -> OccupancyGrid:
    """An empty grid with the configured cell size and clamps."""
    return OccupancyGrid.from_config(config.grid)


def render_grid(recording: Recording, robot_poses_at_readings: np.ndarray, config,
                mask: Optional[np.ndarray] = None, progress=None
                ) -> tuple[OccupancyGrid, dict[str, int]]:
    """The map of ``recording`` with each reading placed at ``robot_poses_at_readings`` (M, 3).

    ``mask`` (M,) bool optionally restricts the readings further (counted as ``masked_out``).
    Readings are fused in time order, in chunks of RENDER_CHUNK_READINGS. ``progress(done, total, stage)``
    is called after each chunk if given.
    """
    poses = np.asarray(robot_poses_at_readings, dtype=float)
    m = recording.n_readings
    if poses.shape != (m, 3):
        raise ValueError(f"render_grid: robot_poses_at_readings has shape {poses.shape}, "
                         f"must be ({m}, 3) (one pose per reading)")
    if not np.all(np.isfinite(poses)):
        bad = int(np.flatnonzero(~np.isfinite(poses).all(axis=1))[0])
        raise ValueError(f"render_grid: robot pose of reading {bad} is not finite: {poses[bad]}")
    proj = ReadingProjector(recording, config)
    counts = dict(proj.counts)
    sel = proj.used.copy()
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (m,):
            raise ValueError(f"render_grid: mask has shape {mask.shape}, must be ({m},)")
        counts["masked_out"] = int((sel & ~mask).sum())
        sel &= mask
    idx = np.flatnonzero(sel)
    grid = new_grid(config)
    pending = GridBlocks(grid)        # = proj.integrate(grid, b, poses[b]) per chunk, fewer reallocations
    for a in range(0, len(idx), RENDER_CHUNK_READINGS):
        b = idx[a:a + RENDER_CHUNK_READINGS]
        pending.add(*proj.fuse(b, poses[b]))
        if progress is not None:
            progress(min(a + RENDER_CHUNK_READINGS, len(idx)), len(idx), "render map")
    pending.flush()
    counts["rendered"] = int(len(idx))
    return grid, counts
