"""The live map: the submaps' grids composed at their current anchor estimates (no reading re-fused).

After a loop closure the anchors move; the map follows by moving each submap's summed log-odds (fused once,
in its anchor's frame, ``Submap.logodds`` at lattice offset ``Submap.offset``) to its new anchor, as
Cartographer composes its submaps. Each submap cell is resampled as 2 x 2 points (so that a rotated submap
leaves no holes in the map lattice) whose log-odds quarters are summed into the map cell they fall in.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..backends.graph.submaps import Submap

# Sub-cell sample offsets [cells] of the 2 x 2 resampling.
_SUB = np.array([[-0.25, -0.25], [0.25, -0.25], [-0.25, 0.25], [0.25, 0.25]])


@dataclass
class ComposedMap:
    """Summed log-odds ``logodds`` (ny, nx), row 0 = lowest y, cell (0, 0)'s corner at ``origin_xy`` [m]."""

    logodds: np.ndarray
    origin_xy: tuple[float, float]
    cell_size_m: float

    def probability(self) -> np.ndarray:
        """(ny, nx) float32 occupancy probability (0.5 where nothing was seen)."""
        return (1.0 / (1.0 + np.exp(-np.clip(self.logodds, -30.0, 30.0)))).astype(np.float32)


class SubmapComposer:
    """The submaps' non-zero cells (in their anchors' frames) summed into one map lattice at given anchors.

    The sum is kept between calls: a submap whose anchor moved by less than ``tolerance_cells`` cells at
    its farthest sample since its contribution was made keeps it; one that moved more is taken out at its
    old pose and put in at the new one. The cost of a call is that of the submaps that moved (after a
    loop closure, many; between loops, the newest few), not of the whole map. The lattice only grows.
    """

    def __init__(self, cell_size_m: float, tolerance_cells: float = 0.25) -> None:
        self.c = float(cell_size_m)
        self.tol_m = float(tolerance_cells) * self.c
        self._xy: list[np.ndarray] = []        # per submap (P, 2) sample points in the anchor frame [m]
        self._val: list[np.ndarray] = []       # per submap (P,) log-odds per sample
        self._reach: list[float] = []          # per submap: farthest sample from the anchor [m]
        self._pose: list = []                  # per submap: the anchor its contribution was made at, or None
        self._box: list = []                   # per submap: (i0, j0, ni, nj, (nj, ni) summed log-odds)
        self._sum = np.zeros((0, 0))           # the summed log-odds, row 0 = lowest y
        self._i0 = self._j0 = 0                # lattice index of _sum[0, 0]
        self.moved = 0                         # submap contributions redone by the last compose

    def __len__(self) -> int:
        return len(self._xy)

    def add(self, sm: Submap) -> None:
        c = self.c
        jj, ii = np.nonzero(sm.logodds)
        cx = (ii + sm.offset[0] + 0.5) * c
        cy = (jj + sm.offset[1] + 0.5) * c
        xy = (np.c_[cx, cy][:, None, :] + _SUB[None] * c).reshape(-1, 2)
        self._xy.append(xy)
        self._val.append(np.repeat(sm.logodds[jj, ii].astype(np.float64) / len(_SUB), len(_SUB)))
        self._reach.append(float(np.max(np.hypot(xy[:, 0], xy[:, 1]))) if len(xy) else 0.0)
        self._pose.append(None)
        self._box.append(None)

    def _grow(self, i0: int, j0: int, i1: int, j1: int) -> None:
        """Make the lattice cover cells [i0, i1] x [j0, j1] (with a margin when it has to grow)."""
        ny, nx = self._sum.shape
        if nx and i0 >= self._i0 and j0 >= self._j0 and i1 < self._i0 + nx and j1 < self._j0 + ny:
            return
        m = 64                                  # margin on a side that grows
        if nx:
            i0 = min(i0 - m, self._i0) if i0 < self._i0 else self._i0
            j0 = min(j0 - m, self._j0) if j0 < self._j0 else self._j0
            i1 = max(i1 + m, self._i0 + nx - 1) if i1 >= self._i0 + nx else self._i0 + nx - 1
            j1 = max(j1 + m, self._j0 + ny - 1) if j1 >= self._j0 + ny else self._j0 + ny - 1
        else:
            i0, j0, i1, j1 = i0 - m, j0 - m, i1 + m, j1 + m
        new = np.zeros((j1 - j0 + 1, i1 - i0 + 1))
        if nx:
            new[self._j0 - j0:self._j0 - j0 + ny, self._i0 - i0:self._i0 - i0 + nx] = self._sum
        self._sum, self._i0, self._j0 = new, i0, j0

    def _put(self, box, sign: float) -> None:
        i0, j0, ni, nj, summed = box
        si, sj = i0 - self._i0, j0 - self._j0
        self._sum[sj:sj + nj, si:si + ni] += sign * summed

    def compose(self, anchors: np.ndarray) -> ComposedMap:
        """The map with submap k at ``anchors[k]`` ((K, 3), K <= submaps added; the first K are used)."""
        anchors = np.asarray(anchors, dtype=float).reshape(-1, 3)
        k = min(len(anchors), len(self._xy))
        self.moved = 0
        for q in range(k):
            a, old = anchors[q], self._pose[q]
            if old is not None:
                dyaw = abs((a[2] - old[2] + np.pi) % (2 * np.pi) - np.pi)
                if np.hypot(a[0] - old[0], a[1] - old[1]) + dyaw * self._reach[q] <= self.tol_m:
                    continue
                self._put(self._box[q], -1.0)
            self._pose[q] = a.copy()
            self._box[q] = None
            self.moved += 1
            xy, val = self._xy[q], self._val[q]
            if not len(val):
                continue
            ca, sa = np.cos(a[2]), np.sin(a[2])
            gi = np.floor((a[0] + ca * xy[:, 0] - sa * xy[:, 1]) / self.c).astype(np.int64)
            gj = np.floor((a[1] + sa * xy[:, 0] + ca * xy[:, 1]) / self.c).astype(np.int64)
            i0, j0 = int(gi.min()), int(gj.min())
            ni, nj = int(gi.max()) - i0 + 1, int(gj.max()) - j0 + 1
            flat = (gj - j0) * ni + (gi - i0)
            summed = np.bincount(flat, weights=val, minlength=ni * nj).reshape(nj, ni)
            self._grow(i0, j0, i0 + ni - 1, j0 + nj - 1)
            self._box[q] = (i0, j0, ni, nj, summed)
            self._put(self._box[q], 1.0)
        rows = np.flatnonzero(np.any(self._sum != 0, axis=1)) if self._sum.size else []
        if not len(rows):
            return ComposedMap(np.zeros((1, 1), np.float32), (0.0, 0.0), self.c)
        cols = np.flatnonzero(np.any(self._sum[rows[0]:rows[-1] + 1] != 0, axis=0))
        crop = self._sum[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]
        return ComposedMap(crop.astype(np.float32), ((self._i0 + cols[0]) * self.c, (self._j0 + rows[0]) * self.c),
                           self.c)
