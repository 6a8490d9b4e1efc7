"""A log-odds occupancy grid on a global lattice that grows to fit the data.

The lattice is fixed by the cell size alone: global cell (i, j) covers x in [i*c, (i+1)*c) and
y in [j*c, (j+1)*c). The grid stores only the block of the lattice it has seen, as a (ny, nx) float64
array whose element [0, 0] is global cell ``offset = (i0, j0)``; row index = y, column index = x, row 0 is
the lowest y (the ROS nav_msgs/OccupancyGrid convention; the PGM exporter flips rows on output).

Fusion is Bayes' rule with a 0.5 prior (thesis eq. 17), which in log-odds l = ln(p / (1 - p)) is a sum:
``add`` adds increments and clamps every touched cell to [logodds_min, logodds_max] so that a cell seen
a thousand times can still be revised. Increments given in one ``add`` call are summed before the clamp.
"""
from __future__ import annotations

from typing import Optional

import numpy as np


def logodds_to_prob(l: np.ndarray) -> np.ndarray:
    """p = 1 / (1 + exp(-l)), elementwise (float64)."""
    return 1.0 / (1.0 + np.exp(-np.asarray(l, dtype=float)))


def prob_to_logodds(p: np.ndarray) -> np.ndarray:
    """l = ln(p / (1 - p)) for p in (0, 1)."""
    p = np.asarray(p, dtype=float)
    return np.log(p) - np.log1p(-p)


class OccupancyGrid:
    """Log-odds occupancy grid; empty at construction, grows (in chunks) to cover every update."""

    def __init__(self, cell_size_m: float = 0.035, logodds_min: float = -6.0, logodds_max: float = 6.0,
                 grow_chunk_cells: int = 64) -> None:
        if not (np.isfinite(cell_size_m) and cell_size_m > 0):
            raise ValueError(f"cell_size_m must be a positive finite number, got {cell_size_m}")
        if not (logodds_min < 0.0 < logodds_max):
            raise ValueError(f"need logodds_min < 0 < logodds_max, got {logodds_min}, {logodds_max}")
        if int(grow_chunk_cells) < 1:
            raise ValueError(f"grow_chunk_cells must be >= 1, got {grow_chunk_cells}")
        self.cell_size_m = float(cell_size_m)
        self.logodds_min = float(logodds_min)
        self.logodds_max = float(logodds_max)
        self.grow_chunk_cells = int(grow_chunk_cells)
        self._l = np.zeros((0, 0), dtype=float)
        self._i0 = 0
        self._j0 = 0

    # --- construction ---------------------------------------------------------------------------
    @classmethod
    def from_config(cls, grid_cfg) -> "OccupancyGrid":
        """From a ``sonarslam.gridmap.config.GridConfig``."""
        return cls(grid_cfg.cell_size_m, grid_cfg.logodds_min, grid_cfg.logodds_max)

    @classmethod
    def from_logodds(cls, logodds: np.ndarray, offset: tuple[int, int] = (0, 0), cell_size_m: float = 0.035,
                     logodds_min: float = -6.0, logodds_max: float = 6.0) -> "OccupancyGrid":
        """A grid holding a copy of ``logodds`` (ny, nx), element [0, 0] at global cell ``offset``, clamped."""
        a = np.array(logodds, dtype=float)
        if a.ndim != 2:
            raise ValueError(f"logodds must be 2-D (ny, nx), got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("logodds must be finite")
        g = cls(cell_size_m, logodds_min, logodds_max)
        g._l = np.clip(a, g.logodds_min, g.logodds_max)
        g._i0, g._j0 = int(offset[0]), int(offset[1])
        return g

    def copy(self) -> "OccupancyGrid":
        g = OccupancyGrid(self.cell_size_m, self.logodds_min, self.logodds_max, self.grow_chunk_cells)
        g._l = self._l.copy()
        g._i0, g._j0 = self._i0, self._j0
        return g

    # --- geometry -------------------------------------------------------------------------------
    @property
    def logodds(self) -> np.ndarray:
        """(ny, nx) float64 log-odds, row = y index (row 0 = lowest y). The live array, not a copy."""
        return self._l

    @property
    def offset(self) -> tuple[int, int]:
        """(i0, j0): global index of array element [0, 0]."""
        return (self._i0, self._j0)

    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx)."""
        return self._l.shape  # type: ignore[return-value]

    @property
    def origin_xy(self) -> tuple[float, float]:
        """World position [m] of the lower-left corner of element [0, 0]."""
        return (self._i0 * self.cell_size_m, self._j0 * self.cell_size_m)

    @property
    def empty(self) -> bool:
        return self._l.size == 0

    def world_to_index(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) world [m] -> (N, 2) int64 global (i, j) = floor(xy / c)."""
        xy = np.asarray(xy, dtype=float)
        return np.floor(xy / self.cell_size_m).astype(np.int64)

    def index_to_world(self, ij: np.ndarray) -> np.ndarray:
        """(N, 2) global (i, j) -> (N, 2) world position [m] of the cell centres."""
        return (np.asarray(ij, dtype=float) + 0.5) * self.cell_size_m

    # --- updates --------------------------------------------------------------------------------
    def _grown(self, box: tuple[int, int, int, int], i_min: int, j_min: int, i_max: int, j_max: int
               ) -> tuple[int, int, int, int]:
        """The stored block (i0, j0, nx, ny) after ``ensure(i_min, j_min, i_max, j_max)`` from block ``box``
        (nx = 0: empty); integer arithmetic only."""
        ci0, cj0, nx, ny = box
        if nx == 0 or ny == 0:
            ch = self.grow_chunk_cells
            ni0, nj0 = i_min - ch // 4, j_min - ch // 4
            ni1, nj1 = i_max + ch // 4, j_max + ch // 4
            return ni0, nj0, ni1 - ni0 + 1, nj1 - nj0 + 1
        ci1, cj1 = ci0 + nx - 1, cj0 + ny - 1
        if i_min >= ci0 and j_min >= cj0 and i_max <= ci1 and j_max <= cj1:
            return box
        # Grow each side that needs it by the request plus a chunk proportional to the current size
        # (at least grow_chunk_cells): amortised constant cost per cell of growth.
        gx = max(self.grow_chunk_cells, nx // 2)
        gy = max(self.grow_chunk_cells, ny // 2)
        ni0 = i_min - gx if i_min < ci0 else ci0
        nj0 = j_min - gy if j_min < cj0 else cj0
        ni1 = i_max + gx if i_max > ci1 else ci1
        nj1 = j_max + gy if j_max > cj1 else cj1
        return ni0, nj0, ni1 - ni0 + 1, nj1 - nj0 + 1

    def _resize(self, box: tuple[int, int, int, int]) -> None:
        ni0, nj0, nx, ny = box
        if (ni0, nj0) == (self._i0, self._j0) and (ny, nx) == self._l.shape:
            return
        new = np.zeros((ny, nx))
        if self._l.size:
            oy, ox = self._l.shape
            new[self._j0 - nj0:self._j0 - nj0 + oy, self._i0 - ni0:self._i0 - ni0 + ox] = self._l
        self._l = new
        self._i0, self._j0 = ni0, nj0

    def _box(self) -> tuple[int, int, int, int]:
        ny, nx = self._l.shape
        return (self._i0, self._j0, nx, ny) if self._l.size else (0, 0, 0, 0)

    def ensure(self, i_min: int, j_min: int, i_max: int, j_max: int) -> None:
        """Grow (never shrink) so that global cells i_min..i_max x j_min..j_max (inclusive) are stored.

        Growth adds ``grow_chunk_cells`` beyond the request on each side that grows, so a map extended a
        little at a time reallocates O(log)-ish rarely rather than on every call.
        """
        self._resize(self._grown(self._box(), i_min, j_min, i_max, j_max))

    def ensure_all(self, boxes) -> None:
        """``ensure`` of each (i_min, j_min, i_max, j_max) in turn, with one reallocation at most: the block
        ends as after the calls one by one (the growth rule replayed on the boxes alone)."""
        box = self._box()
        for b in boxes:
            box = self._grown(box, *(int(v) for v in b))
        self._resize(box)

    def add(self, i: np.ndarray, j: np.ndarray, dl: np.ndarray) -> None:
        """Add log-odds increments ``dl`` at global cells (i, j) (repeats summed), grow, then clamp."""
        i = np.asarray(i, dtype=np.int64).ravel()
        j = np.asarray(j, dtype=np.int64).ravel()
        dl = np.broadcast_to(np.asarray(dl, dtype=float), i.shape).ravel()
        if not (len(i) == len(j) == len(dl)):
            raise ValueError(f"add: i, j, dl must have equal lengths, got {len(i)}, {len(j)}, {len(dl)}")
        if len(i) == 0:
            return
        if not np.all(np.isfinite(dl)):
            bad = int(np.flatnonzero(~np.isfinite(dl))[0])
            raise ValueError(f"add: dl[{bad}] = {dl[bad]} is not finite")
        imin, imax = int(i.min()), int(i.max())
        jmin, jmax = int(j.min()), int(j.max())
        self.ensure(imin, jmin, imax, jmax)
        h, w = jmax - jmin + 1, imax - imin + 1
        acc = np.bincount((j - jmin) * w + (i - imin), weights=dl, minlength=h * w).reshape(h, w)
        r0, c0 = jmin - self._j0, imin - self._i0
        block = self._l[r0:r0 + h, c0:c0 + w]
        block += acc
        np.clip(block, self.logodds_min, self.logodds_max, out=block)

    def add_window(self, i0: int, j0: int, dl: np.ndarray) -> None:
        """Add a dense (ny, nx) block of increments whose element [0, 0] is global cell (i0, j0)."""
        dl = np.asarray(dl, dtype=float)
        if dl.ndim != 2:
            raise ValueError(f"add_window: dl must be 2-D, got shape {dl.shape}")
        if dl.size == 0:
            return
        if not np.all(np.isfinite(dl)):
            raise ValueError("add_window: dl must be finite")
        h, w = dl.shape
        self.ensure(i0, j0, i0 + w - 1, j0 + h - 1)
        r0, c0 = j0 - self._j0, i0 - self._i0
        block = self._l[r0:r0 + h, c0:c0 + w]
        block += dl
        np.clip(block, self.logodds_min, self.logodds_max, out=block)

    # --- views ----------------------------------------------------------------------------------
    def probability(self) -> np.ndarray:
        """(ny, nx) occupancy probability 1 / (1 + exp(-l))."""
        return logodds_to_prob(self._l)

    def known(self) -> np.ndarray:
        """(ny, nx) bool: the cell has evidence (log-odds != 0)."""
        return self._l != 0.0

    def thresholded(self, occupied_prob: float = 0.7, free_prob: float = 0.3) -> np.ndarray:
        """int8 (ny, nx): 100 where p > occupied_prob, 0 where p < free_prob, -1 otherwise (unknown).

        Compared in log-odds (exact and overflow free); a cell never observed (l = 0, p = 0.5) is -1
        for any thresholds with free_prob <= 0.5 <= occupied_prob.
        """
        if not (0.0 < free_prob <= occupied_prob < 1.0):
            raise ValueError(f"need 0 < free_prob <= occupied_prob < 1, got {free_prob}, {occupied_prob}")
        out = np.full(self._l.shape, -1, dtype=np.int8)
        out[self._l > prob_to_logodds(occupied_prob)] = 100
        out[self._l < prob_to_logodds(free_prob)] = 0
        return out

    def window(self, i0: int, j0: int, nx: int, ny: int) -> np.ndarray:
        """(ny, nx) copy of the log-odds at global cells i0..i0+nx-1 x j0..j0+ny-1; 0 outside the grid."""
        if nx < 0 or ny < 0:
            raise ValueError(f"window size must be >= 0, got nx={nx}, ny={ny}")
        out = np.zeros((ny, nx))
        if self._l.size == 0 or nx == 0 or ny == 0:
            return out
        gny, gnx = self._l.shape
        # Intersection of the request with the stored block, in global indices.
        a0, a1 = max(i0, self._i0), min(i0 + nx, self._i0 + gnx)
        b0, b1 = max(j0, self._j0), min(j0 + ny, self._j0 + gny)
        if a0 < a1 and b0 < b1:
            out[b0 - j0:b1 - j0, a0 - i0:a1 - i0] = self._l[b0 - self._j0:b1 - self._j0,
                                                            a0 - self._i0:a1 - self._i0]
        return out

    def values_at(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Log-odds at global cells (i, j); 0 for cells outside the grid."""
        i = np.asarray(i, dtype=np.int64)
        j = np.asarray(j, dtype=np.int64)
        out = np.zeros(np.broadcast(i, j).shape)
        if self._l.size == 0:
            return out
        gny, gnx = self._l.shape
        c, r = i - self._i0, j - self._j0
        ok = (c >= 0) & (c < gnx) & (r >= 0) & (r < gny)
        out[ok] = self._l[r[ok], c[ok]]
        return out

    def cropped(self, margin_cells: int = 0) -> "OccupancyGrid":
        """A copy trimmed to the bounding box of the known cells plus ``margin_cells`` (growth slack removed)."""
        g = OccupancyGrid(self.cell_size_m, self.logodds_min, self.logodds_max, self.grow_chunk_cells)
        k = self.known()
        if not k.any():
            return g
        rows = np.flatnonzero(k.any(axis=1))
        cols = np.flatnonzero(k.any(axis=0))
        r0, r1 = rows[0] - margin_cells, rows[-1] + margin_cells + 1
        c0, c1 = cols[0] - margin_cells, cols[-1] + margin_cells + 1
        g._l = self.window(self._i0 + c0, self._j0 + r0, c1 - c0, r1 - r0)
        g._i0, g._j0 = self._i0 + int(c0), self._j0 + int(r0)
        return g

    def __repr__(self) -> str:
        ny, nx = self._l.shape
        return (f"OccupancyGrid(cell_size_m={self.cell_size_m}, shape=(ny={ny}, nx={nx}), "
                f"offset={self.offset}, known={int(self.known().sum())})")


def empty_like(grid: OccupancyGrid, cell_size_m: Optional[float] = None) -> OccupancyGrid:
    """An empty grid with the same cell size and clamps."""
    return OccupancyGrid(cell_size_m or grid.cell_size_m, grid.logodds_min, grid.logodds_max,
                         grid.grow_chunk_cells)
