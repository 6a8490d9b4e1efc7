"""The thesis' inverse sonar model (chapter 2, eqs. 10-13), vectorised over batches of readings.

For a reading of range s from a sensor at world pose (x, y, yaw) with beam half-angle beta and maximum
range R, a cell whose centre lies at range r and angle alpha off the acoustic axis is in

- region 4 if alpha > beta (outside the cone): no information;
- region 1 if |r - s| <= w (w = region-1 half thickness): probably occupied,
  P(occ) = ((R - r)/R + (beta - alpha)/beta) / 2 * Max_occupied      (10)
- region 2 if r < s - w (before the echo): probably free,
  P(free) = ((R - r)/R + (beta - alpha)/beta) / 2                      (13)
- region 3 if r > s + w (behind the echo): no information.

The thesis' listing turns these into the cell's probability as 0.5 + 0.5 P(occ) in region 1 and
1 - (0.5 + 0.5 P(free)) in region 2, and fuses them with Bayes' rule from a 0.5 prior (eq. 17), which in
log-odds is a sum of ln(p / (1 - p)) terms; so this module returns log-odds increments.

Departures from the listing (its defects, THESIS.md): cell indices are (i = x, j = y) on the world
lattice, never transposed; every reading is fused on its own (the listing kept only the last sensor's value
for a cell two cones share); region 1 is symmetric, |r - s| <= w (the listing cut it at s + w/2);
the model has the grid's scale (one cell size for model and map). The bracket in (10) and (13) is clipped
to [0, 1] (it turns negative for r > R), and cell probabilities to [p_floor, 1 - p_floor] so that a cell
at the sensor (P(free) = 1 -> p = 0) gets a finite increment.

A reading with no echo (NaN range) is used only if ``no_echo_free_range_m`` is set: then its cone is
region 2 up to that range (and up to R); it has no region 1.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np


@dataclass(frozen=True)
class SonarModelParams:
    """Parameters of the inverse sonar model that do not come from the sensor (R and beta do)."""

    max_occupied: float = 0.98              # eq. 10 Max_occupied (thesis: 0.98)
    region1_half_width_cells: float = 1.0   # region-1 half thickness w, in cells (thesis listing: 1)
    no_echo_free_range_m: Optional[float] = None   # NaN readings: region 2 up to this range; None = unused
    probability_floor: float = 0.01         # cell probabilities are kept in [floor, 1 - floor]
    chunk_cells: int = 2_000_000            # cells enumerated per batch (bounds the memory of one batch)

    def __post_init__(self) -> None:
        if not 0.0 < self.max_occupied <= 1.0:
            raise ValueError(f"max_occupied must be in (0, 1], got {self.max_occupied}")
        if not self.region1_half_width_cells > 0.0:
            raise ValueError(f"region1_half_width_cells must be > 0, got {self.region1_half_width_cells}")
        if self.no_echo_free_range_m is not None and not self.no_echo_free_range_m > 0.0:
            raise ValueError(f"no_echo_free_range_m must be > 0 or None, got {self.no_echo_free_range_m}")
        if not 0.0 < self.probability_floor < 0.5:
            raise ValueError(f"probability_floor must be in (0, 0.5), got {self.probability_floor}")
        if self.chunk_cells < 1:
            raise ValueError(f"chunk_cells must be >= 1, got {self.chunk_cells}")

    @classmethod
    def from_config(cls, cfg) -> "SonarModelParams":
        """From a ``sonarslam.gridmap.config.SonarModelConfig``."""
        return cls(max_occupied=cfg.max_occupied,
                   region1_half_width_cells=cfg.region1_half_width_cells,
                   no_echo_free_range_m=cfg.no_echo_free_range_m,
                   probability_floor=getattr(cfg, "probability_floor", 0.01))


def cone_bounding_boxes(sensor_poses_world: np.ndarray, reach_m: np.ndarray, beta: np.ndarray,
                        cell_size_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Global index ranges (i_min, j_min, i_max, j_max) of the cells whose centres may lie in each cone.

    The cone of radius ``reach_m`` and half-angle ``beta`` about the sensor's axis is bounded by its apex,
    the two ends of its arc, and the points of the arc at the four axis directions it spans.
    """
    p = np.asarray(sensor_poses_world, dtype=float)
    x, y, yaw = p[:, 0], p[:, 1], p[:, 2]
    n = len(p)
    px = np.empty((n, 7))
    py = np.empty((n, 7))
    px[:, 0], py[:, 0] = x, y
    for k, a in enumerate((yaw - beta, yaw + beta)):
        px[:, 1 + k] = x + reach_m * np.cos(a)
        py[:, 1 + k] = y + reach_m * np.sin(a)
    for k, phi in enumerate((0.0, 0.5 * np.pi, np.pi, -0.5 * np.pi)):
        d = np.abs((phi - yaw + np.pi) % (2 * np.pi) - np.pi)
        inside = d <= beta
        px[:, 3 + k] = np.where(inside, x + reach_m * np.cos(phi), x)
        py[:, 3 + k] = np.where(inside, y + reach_m * np.sin(phi), y)
    c = cell_size_m
    # A cell (i, j) has its centre at ((i + 0.5) c, (j + 0.5) c): centres inside [lo, hi] have
    # ceil(lo/c - 0.5) <= i <= floor(hi/c - 0.5). A tiny slack absorbs rounding at exact boundaries.
    eps = 1e-9
    i_min = np.ceil(px.min(axis=1) / c - 0.5 - eps).astype(np.int64)
    i_max = np.floor(px.max(axis=1) / c - 0.5 + eps).astype(np.int64)
    j_min = np.ceil(py.min(axis=1) / c - 0.5 - eps).astype(np.int64)
    j_max = np.floor(py.max(axis=1) / c - 0.5 + eps).astype(np.int64)
    return i_min, j_min, i_max, j_max


def prepare_readings(sensor_poses_world, ranges_m, beam_half_angle_rad, max_range_m, cell_size_m: float,
                     params: "SonarModelParams"):
    """The readings checked and broadcast for the model: (poses (n, 3), ranges s, beta, R, c, w = region 1
    half-width [m], echo (n,) bool, reach (n,) [m], NaN for a reading that paints nothing). Shared by
    ``model_cells`` and the compiled kernel (``gridmap.fusion``), so both refuse the same input."""
    poses = np.asarray(sensor_poses_world, dtype=float).reshape(-1, 3)
    s = np.asarray(ranges_m, dtype=float).ravel()
    n = len(poses)
    if len(s) != n:
        raise ValueError(f"inverse_sonar_model: {n} sensor poses but {len(s)} ranges")
    beta = np.broadcast_to(np.asarray(beam_half_angle_rad, dtype=float), (n,)).astype(float)
    R = np.broadcast_to(np.asarray(max_range_m, dtype=float), (n,)).astype(float)
    c = float(cell_size_m)
    if not c > 0:
        raise ValueError(f"cell_size_m must be > 0, got {cell_size_m}")
    if n and not (np.all((beta > 0) & (beta < np.pi / 2))):
        raise ValueError("beam_half_angle_rad must be in (0, pi/2)")
    if n and not np.all(R > 0):
        raise ValueError("max_range_m must be > 0")
    if n and not np.all(np.isfinite(poses)):
        raise ValueError("sensor poses must be finite")
    if np.any(s[np.isfinite(s)] < 0) or np.any(np.isinf(s)):
        raise ValueError("ranges must be >= 0, or NaN for no echo")
    w = params.region1_half_width_cells * c
    echo = np.isfinite(s)
    if params.no_echo_free_range_m is not None:
        reach = np.where(echo, s + w, np.minimum(params.no_echo_free_range_m, R))
    else:
        reach = np.where(echo, s + w, np.nan)
    return poses, s, beta, R, c, w, echo, reach


def model_cells(sensor_poses_world: np.ndarray, ranges_m: np.ndarray, beam_half_angle_rad, max_range_m,
                cell_size_m: float, params: SonarModelParams
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Like ``inverse_sonar_model`` but also returns the index of the reading each increment came from.

    Returns (reading, i, j, dl), int64, int64, int64, float64, ordered by reading.
    """
    poses, s, beta, R, c, w, echo, reach = prepare_readings(sensor_poses_world, ranges_m, beam_half_angle_rad,
                                                            max_range_m, cell_size_m, params)
    use = np.isfinite(reach)
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    if not use.any():
        return empty
    idx = np.flatnonzero(use)
    i_min, j_min, i_max, j_max = cone_bounding_boxes(poses[idx], reach[idx], beta[idx], c)
    nx = np.maximum(i_max - i_min + 1, 0)
    ny = np.maximum(j_max - j_min + 1, 0)
    ncell = nx * ny
    keep = ncell > 0
    idx, i_min, j_min, nx, ncell = idx[keep], i_min[keep], j_min[keep], nx[keep], ncell[keep]
    if len(idx) == 0:
        return empty
    lo_p = params.probability_floor
    out_r, out_i, out_j, out_dl = [], [], [], []
    # Batches of readings whose boxes hold about chunk_cells cells in all (one reading may exceed it).
    csum = np.cumsum(ncell)
    start = 0
    while start < len(idx):
        base = csum[start - 1] if start else 0
        stop = int(np.searchsorted(csum, base + params.chunk_cells, side="right"))
        stop = max(stop, start + 1)
        sl = slice(start, stop)
        k_n = ncell[sl]
        total = int(k_n.sum())
        local_r = np.repeat(np.arange(stop - start), k_n)
        offs = np.concatenate(([0], np.cumsum(k_n)[:-1]))
        loc = np.arange(total, dtype=np.int64) - np.repeat(offs, k_n)
        rid = idx[sl][local_r]
        nxr = nx[sl][local_r]
        ii = i_min[sl][local_r] + loc % nxr
        jj = j_min[sl][local_r] + loc // nxr
        dx = (ii + 0.5) * c - poses[rid, 0]
        dy = (jj + 0.5) * c - poses[rid, 1]
        r = np.hypot(dx, dy)
        alpha = np.abs((np.arctan2(dy, dx) - poses[rid, 2] + np.pi) % (2 * np.pi) - np.pi)
        b = beta[rid]
        sr = s[rid]
        er = echo[rid]
        in_cone = (alpha <= b) & (r <= reach[rid])
        region1 = er & (np.abs(r - sr) <= w)
        region2 = np.where(er, r < sr - w, True)
        Rr = R[rid]
        P = np.clip(((Rr - r) / Rr + (b - alpha) / b) * 0.5, 0.0, 1.0)
        p = np.where(region1, 0.5 + 0.5 * P * params.max_occupied, 0.5 - 0.5 * P)
        p = np.clip(p, lo_p, 1.0 - lo_p)
        dl = np.log(p) - np.log1p(-p)
        m = in_cone & (region1 | region2) & (dl != 0.0)
        out_r.append(rid[m])
        out_i.append(ii[m])
        out_j.append(jj[m])
        out_dl.append(dl[m])
        start = stop
    return (np.concatenate(out_r), np.concatenate(out_i), np.concatenate(out_j), np.concatenate(out_dl))


def inverse_sonar_model(sensor_poses_world: np.ndarray, ranges_m: np.ndarray, beam_half_angle_rad,
                        max_range_m, cell_size_m: float, params: Optional[SonarModelParams] = None
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sparse log-odds increments (i, j, dl) of a batch of readings on the global lattice.

    sensor_poses_world: (N, 3) [x m, y m, yaw rad] of each reading's sensor in the world.
    ranges_m: (N,) measured ranges [m], NaN = no echo. beam_half_angle_rad (beta) and max_range_m (R):
    scalars or (N,). cell_size_m: the grid's cell size. Cells are classified by the (r, alpha) of their
    centres. A cell may appear several times (once per reading that covers it): ``OccupancyGrid.add`` sums.
    """
    _, i, j, dl = model_cells(sensor_poses_world, ranges_m, beam_half_angle_rad, max_range_m, cell_size_m,
                              params if params is not None else SonarModelParams())
    return i, j, dl
