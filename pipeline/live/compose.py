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
    """Keeps every submap's non-zero cells (in its anchor's frame) and composes them at given anchors."""

    def __init__(self, cell_size_m: float) -> None:
        self.c = float(cell_size_m)
        self._xy: list[np.ndarray] = []        # per submap (P, 2) sample points in the anchor frame [m]
        self._val: list[np.ndarray] = []       # per submap (P,) log-odds per sample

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

    def compose(self, anchors: np.ndarray) -> ComposedMap:
        """The map with submap k at ``anchors[k]`` ((K, 3), K <= submaps added; the first K are used)."""
        anchors = np.asarray(anchors, dtype=float).reshape(-1, 3)
        k = min(len(anchors), len(self._xy))
        if k == 0 or not sum(len(v) for v in self._val[:k]):
            return ComposedMap(np.zeros((1, 1), np.float32), (0.0, 0.0), self.c)
        xy = np.concatenate(self._xy[:k])
        val = np.concatenate(self._val[:k])
        which = np.repeat(np.arange(k), [len(v) for v in self._val[:k]])
        a = anchors[which]
        ca, sa = np.cos(a[:, 2]), np.sin(a[:, 2])
        wx = a[:, 0] + ca * xy[:, 0] - sa * xy[:, 1]
        wy = a[:, 1] + sa * xy[:, 0] + ca * xy[:, 1]
        gi = np.floor(wx / self.c).astype(np.int64)
        gj = np.floor(wy / self.c).astype(np.int64)
        i0, j0 = int(gi.min()), int(gj.min())
        nx, ny = int(gi.max()) - i0 + 1, int(gj.max()) - j0 + 1
        flat = np.bincount((gj - j0) * nx + (gi - i0), weights=val, minlength=nx * ny)
        return ComposedMap(flat.reshape(ny, nx).astype(np.float32), (i0 * self.c, j0 * self.c), self.c)
