"""Local maps: the summed log-odds of several submaps in one reference frame, and cropping to common evidence."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
from scipy import ndimage

from sonarslam.factors.registration import transform_points

from sonarslam.factors.se2 import between
from .submaps import Submap

# Known-area masks are dilated by this many cells, so that the cells just behind a wall (never observed,
# region 3) count as known: a point pushed through a wall must be penalised, not ignored.
KNOWN_DILATION_CELLS = 2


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


def nonzero_cells(sm: Submap, cell_size_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The centres (P, 2, anchor frame) and float64 log-odds (P,) of the submap's nonzero cells, in
    ``np.nonzero`` order; computed once per submap and cell size (a submap's grid does not change once
    built, and the loop matches of a run put the same submaps into hundreds of local maps). Read-only."""
    hit = getattr(sm, "_nonzero_cells", None)
    if hit is not None and hit[0] is sm.logodds and hit[1] == cell_size_m:
        return hit[2], hit[3]
    c = cell_size_m
    jj, ii = np.nonzero(sm.logodds)
    ctr = np.c_[(ii + sm.offset[0] + 0.5) * c, (jj + sm.offset[1] + 0.5) * c]
    val = sm.logodds[jj, ii].astype(float)
    ctr.flags.writeable = False
    val.flags.writeable = False
    sm._nonzero_cells = (sm.logodds, cell_size_m, ctr, val)
    return ctr, val


def local_map(submaps: list[Submap], poses: np.ndarray, cell_size_m: float) -> LocalMap:
    """The summed log-odds of ``submaps`` with anchors at ``poses`` (S, 3) in the reference frame.

    Every nonzero cell centre of a submap is moved into the reference frame and added to the reference
    cell it falls in (nearest-cell resampling: under rotation a few reference cells get two source
    cells and a few none, a one-cell effect that the likelihood field's sigma covers).
    """
    c = cell_size_m
    if _lattice_cells_compiled is not None:
        return _local_map_compiled(submaps, poses, c)
    xs, ls = [], []
    for sm, pose in zip(submaps, poses):
        ctr, val = nonzero_cells(sm, c)
        if len(ctr) == 0:
            continue
        xs.append(transform_points(pose, ctr))
        ls.append(val)
    if not xs:
        return LocalMap(np.zeros((1, 1)), (0, 0), c, np.zeros((1, 1), dtype=bool))
    u = np.floor(np.concatenate(xs) / c).astype(np.int64)
    # per column (contiguous copies): a reduction along axis 0 of an (N, 2) array is strided and slow
    ux, uy = u[:, 0].copy(), u[:, 1].copy()
    lo = np.array([ux.min(), uy.min()]) - KNOWN_DILATION_CELLS
    hi = np.array([ux.max(), uy.max()]) + KNOWN_DILATION_CELLS
    nx, ny = (hi - lo + 1)
    flat = (uy - lo[1]) * nx + (ux - lo[0])
    acc = np.bincount(flat, weights=np.concatenate(ls), minlength=nx * ny).reshape(ny, nx)
    seen = np.bincount(flat, minlength=nx * ny).reshape(ny, nx) > 0
    known = dilate_cross(seen, KNOWN_DILATION_CELLS)
    return LocalMap(acc, (int(lo[0]), int(lo[1])), c, known)


def _local_map_compiled(submaps: list[Submap], poses: np.ndarray, c: float) -> LocalMap:
    """``local_map`` with the compiled kernels: each submap's cells moved and floored to lattice indices in
    one pass (``transform_points``' products and sums, the same quotient and floor), then summed into the
    lattice in the order ``np.bincount`` sums the concatenated cells (from zero, one cell after the other),
    without the (N, 2) temporaries, the concatenations and the second bincount for the seen cells."""
    parts = []
    for sm, pose in zip(submaps, poses):
        ctr, val = nonzero_cells(sm, c)
        if len(ctr):
            parts.append((ctr, val, pose))
    if not parts:
        return LocalMap(np.zeros((1, 1)), (0, 0), c, np.zeros((1, 1), dtype=bool))
    n_all = sum(len(p[0]) for p in parts)
    ux = np.empty(n_all, dtype=np.int64)
    uy = np.empty(n_all, dtype=np.int64)
    off = 0
    for ctr, _, pose in parts:
        # cos and sin from numpy, as transform_points takes them
        _lattice_cells_compiled(np.ascontiguousarray(ctr, dtype=float), float(np.cos(pose[2])),
                                float(np.sin(pose[2])), float(pose[0]), float(pose[1]), float(c), ux, uy, off)
        off += len(ctr)
    lo0, lo1 = int(ux.min()) - KNOWN_DILATION_CELLS, int(uy.min()) - KNOWN_DILATION_CELLS
    nx = int(ux.max()) + KNOWN_DILATION_CELLS - lo0 + 1
    ny = int(uy.max()) + KNOWN_DILATION_CELLS - lo1 + 1
    acc = np.zeros(nx * ny)
    seen = np.zeros(nx * ny, dtype=bool)
    off = 0
    for ctr, val, _ in parts:
        _accumulate_cells_compiled(ux, uy, np.ascontiguousarray(val, dtype=float), off, lo0, lo1, nx, acc, seen)
        off += len(ctr)
    known = dilate_cross(seen.reshape(ny, nx), KNOWN_DILATION_CELLS)
    return LocalMap(acc.reshape(ny, nx), (lo0, lo1), c, known)


def _lattice_cells(ctr: np.ndarray, cs: float, sn: float, tx: float, ty: float, c: float, ux: np.ndarray,
                   uy: np.ndarray, off: int) -> None:
    """ux[off + n], uy[off + n] = floor(transform_points(pose, ctr)[n] / c) (cs, sn: cos and sin of the yaw)."""
    for n in range(ctr.shape[0]):
        x = ctr[n, 0]
        y = ctr[n, 1]
        ux[off + n] = np.int64(np.floor((cs * x - sn * y + tx) / c))
        uy[off + n] = np.int64(np.floor((sn * x + cs * y + ty) / c))


def _accumulate_cells(ux: np.ndarray, uy: np.ndarray, val: np.ndarray, off: int, lo0: int, lo1: int, nx: int,
                      acc: np.ndarray, seen: np.ndarray) -> None:
    """acc[cell] += val[n] and seen[cell] = True for the cells (ux, uy)[off + n] of val's values, in order."""
    for n in range(val.shape[0]):
        f = (uy[off + n] - lo1) * nx + (ux[off + n] - lo0)
        acc[f] += val[n]
        seen[f] = True


def _dilate_cross_once(src: np.ndarray, out: np.ndarray) -> None:
    """out |= ``src`` dilated by the 4-neighbour cross, cells outside the array taken as False."""
    ny, nx = src.shape
    for j in range(ny):
        for i in range(nx):
            if src[j, i]:
                out[j, i] = True
                if j > 0:
                    out[j - 1, i] = True
                if j < ny - 1:
                    out[j + 1, i] = True
                if i > 0:
                    out[j, i - 1] = True
                if i < nx - 1:
                    out[j, i + 1] = True


try:                                   # compiled where numba is installed
    import numba as _numba
    _dilate_cross_once_compiled = _numba.njit(cache=True, nogil=True)(_dilate_cross_once)
    _lattice_cells_compiled = _numba.njit(cache=True, nogil=True)(_lattice_cells)
    _accumulate_cells_compiled = _numba.njit(cache=True, nogil=True)(_accumulate_cells)
except ImportError:                    # pragma: no cover - exercised where numba is absent
    _dilate_cross_once_compiled = None
    _lattice_cells_compiled = None
    _accumulate_cells_compiled = None


def dilate_cross(mask: np.ndarray, iterations: int) -> np.ndarray:
    """``scipy.ndimage.binary_dilation(mask, iterations=iterations)`` (the default 4-neighbour cross, outside
    the array False), cell for cell; compiled where numba is installed (5x faster on a 300 x 320 local
    map: the dilation was a quarter of a loop match's local map)."""
    mask = np.ascontiguousarray(mask, dtype=bool)
    if _dilate_cross_once_compiled is None or iterations < 1:
        return ndimage.binary_dilation(mask, iterations=iterations)
    out = mask
    for _ in range(iterations):
        src, out = out, np.zeros(mask.shape, dtype=bool)
        _dilate_cross_once_compiled(src, out)
    return out


def own_map(sm: Submap, cell_size_m: float) -> LocalMap:
    """The submap alone, in its anchor frame."""
    return local_map([sm], np.zeros((1, 3)), cell_size_m)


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
