"""Branch-and-bound correlative matching over a multi-resolution, max-filtered grid stack.

After Cartographer's ``FastCorrelativeScanMatcher2D`` (Hess et al., ICRA 2016) and its use for loop
closure with sparse sensors in sparse-gslam (max-filtered 3x3 grids): numpy, with an optional
compiled (numba) search that returns the same optimum.

1. ``build_grid_stack`` (once per target: a finished submap or a local map): a grid of values in [0, 1]
   (1 where the target has a point, optionally a Gaussian of the distance to the nearest one),
   max-filtered over ``max_filter_cells`` x ``max_filter_cells`` cells, stored as integers 0..255.
   Level ``h`` of the stack holds at each cell the maximum of the base grid over the 2^h x 2^h box
   whose lower-left cell is that cell (two shifted maxima per level from the level below: O(cells)).
2. ``match_branch_bound``: the lattice of poses is every yaw ``guess_yaw + k * yaw_step_rad`` within
   the angular window and every whole-cell translation ``guess_xy + (dx, dy) * cell`` within the linear
   window. The score of a lattice pose is the mean base value at the cells of the transformed source
   points (points rotated by the yaw, translated by the guess, floored to cells, then shifted by
   (dx, dy) cells). A node of level h (one yaw, a 2^h x 2^h block of translations) scored on level h
   bounds the score of every lattice pose inside it, so a node whose bound cannot beat the best pose
   found so far is pruned with its whole block.
3. ``refine_match``: the lattice optimum refined by the project's correlative matcher on a finer
   likelihood field (a few lattice steps of window), with the covariance from its score surface.

Scores are integer sums of 0..255 values, so bounds and comparisons are exact and the result does not
depend on the order in which nodes are visited. Ties between lattice poses of equal score are broken
towards the guess: smaller |yaw offset|, then smaller squared translation offset, then smaller
(k, dx, dy); ``match_exhaustive`` applies the same order to every lattice pose and returns the same pose.

Two searches, one answer. The compiled one is Cartographer's depth-first recursion (children visited
best bound first). The numpy one cannot afford a numpy call per node (it costs more than the node's
look-ups), so it works in passes of a decreasing threshold, each expanding level by level, in one
gather per level, every node whose bound reaches the threshold. Both are exact; the number of nodes
each scored is in ``LatticeMatch.evaluations``.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from .registration import (MatchParams, RegistrationError, RegistrationResult, check_points, check_pose)

# Grid values are stored as round(value * SCORE_MAX), value in [0, 1].
SCORE_MAX = 255
# Elements of one gathered (nodes x points) block; bounds the temporary memory of one scoring call
# (a few arrays of this many 4- or 8-byte indices at once).
_CHUNK_ELEMENTS = 1 << 21


@dataclass(frozen=True)
class GridStack:
    """Precomputed multi-resolution grids of one target.

    ``levels[h]`` has shape (ny + pad + 1, nx + pad + 1) with ``pad = 2**depth``: base cell (ix, iy)
    (covering x in [origin_x + ix c, origin_x + (ix + 1) c), likewise y) is element
    [iy + pad, ix + pad]; ``levels[h][r, s]`` = max of level 0 over rows r..r+2^h-1, columns s..s+2^h-1.
    The first row and column and the last row and column are zero at every level, so a look-up clipped
    to the array scores 0 outside the target. Memory: (depth + 1) * (ny + pad + 1) * (nx + pad + 1)
    bytes (``nbytes``); e.g. a 20 m x 20 m target at 0.05 m, depth 7: 8 * 529 * 529 = 2.2 MB.
    """

    origin_xy: np.ndarray      # (2,) [m] lower-left corner of base cell (0, 0), in the target frame
    cell_size_m: float
    shape: tuple[int, int]     # (ny, nx) of the base grid
    levels: np.ndarray         # (depth + 1, ny + pad + 1, nx + pad + 1) uint8, values 0..SCORE_MAX

    @property
    def depth(self) -> int:
        return int(self.levels.shape[0]) - 1

    @property
    def pad(self) -> int:
        return 1 << self.depth

    @property
    def nbytes(self) -> int:
        return int(self.levels.nbytes)

    def values(self) -> np.ndarray:
        """(ny, nx) float base grid in [0, 1] (row = y index)."""
        ny, nx = self.shape
        p = self.pad
        return self.levels[0, p:p + ny, p:p + nx].astype(float) / SCORE_MAX

    def lookup(self, xy: np.ndarray) -> np.ndarray:
        """(N,) base values in [0, 1] at (N, 2) points of the target frame (0 outside the grid)."""
        u = np.floor((np.asarray(xy, dtype=float) - self.origin_xy) / self.cell_size_m).astype(np.int64)
        _, nr, nc = self.levels.shape
        r = np.clip(u[:, 1] + self.pad, 0, nr - 1)
        c = np.clip(u[:, 0] + self.pad, 0, nc - 1)
        return self.levels[0][r, c].astype(float) / SCORE_MAX


@dataclass(frozen=True)
class LatticeMatch:
    """The best pose on the search lattice."""

    pose: np.ndarray          # (3,) target_T_source [x m, y m, yaw rad]
    score: float              # mean base value at the transformed source points, in [0, 1]
    cell_size_m: float        # lattice translation step [m]
    yaw_step_rad: float       # lattice yaw step [rad]
    evaluations: int          # nodes (candidates of any level) scored
    lattice_size: int         # lattice poses in the window (what an exhaustive search scores)
    offset: tuple[int, int, int]   # (k, dx, dy): yaw steps and cells from the guess


def grid_stack_from_values(values: np.ndarray, origin_xy: np.ndarray, cell_size_m: float, depth: int = 7,
                           max_filter_cells: int = 1) -> GridStack:
    """A stack from a ready base grid ``values`` (ny, nx) in [0, 1] (row = y index, e.g. an occupancy
    probability with free and unknown cells set to 0), whose cell (0, 0) has its lower-left corner at
    ``origin_xy`` (2,) [m]. ``max_filter_cells`` (odd, >= 1) max-filters it first (1 = as given)."""
    v = np.asarray(values, dtype=float)
    if v.ndim != 2 or v.shape[0] < 1 or v.shape[1] < 1:
        raise RegistrationError(f"values must be a non-empty (ny, nx) array, got shape {v.shape}")
    if not np.all(np.isfinite(v)) or v.min() < 0 or v.max() > 1:
        raise RegistrationError("values must be finite and in [0, 1]")
    origin = np.asarray(origin_xy, dtype=float).reshape(-1)
    if origin.shape != (2,) or not np.all(np.isfinite(origin)):
        raise RegistrationError(f"origin_xy must be a finite (2,) array [m], got {origin_xy}")
    if not (np.isfinite(cell_size_m) and cell_size_m > 0):
        raise RegistrationError(f"cell_size_m must be > 0, got {cell_size_m}")
    if not (isinstance(depth, (int, np.integer)) and 0 <= depth <= 12):
        raise RegistrationError(f"depth must be an integer in [0, 12], got {depth}")
    if not (isinstance(max_filter_cells, (int, np.integer)) and max_filter_cells >= 1 and max_filter_cells % 2):
        raise RegistrationError(f"max_filter_cells must be an odd integer >= 1, got {max_filter_cells}")
    if max_filter_cells > 1:
        v = ndimage.maximum_filter(v, size=int(max_filter_cells), mode="constant", cval=0.0)
    ny, nx = v.shape
    pad = 1 << int(depth)
    levels = np.zeros((int(depth) + 1, ny + pad + 1, nx + pad + 1), dtype=np.uint8)
    levels[0, pad:pad + ny, pad:pad + nx] = np.rint(v * SCORE_MAX).astype(np.uint8)
    for h in range(1, int(depth) + 1):
        w = 1 << (h - 1)
        cur = levels[h]
        cur[...] = levels[h - 1]
        # box of 2w columns anchored at s = box of w at s and box of w at s + w; then the same in rows
        np.maximum(cur[:, :-w], levels[h - 1][:, w:], out=cur[:, :-w])
        np.maximum(cur[:-w, :], cur[w:, :].copy(), out=cur[:-w, :])
    return GridStack(origin, float(cell_size_m), (int(ny), int(nx)), levels)


def build_grid_stack(points: np.ndarray, cell_size_m: float, depth: int = 7, max_filter_cells: int = 3,
                     sigma_m: float | None = None, margin_m: float = 0.0) -> GridStack:
    """The stack of a target given by its occupied points (N, 2) [m] in the target frame.

    Base value of a cell: 1 if a point falls in it (``sigma_m`` None), else exp(-d^2 / 2 sigma^2) with d
    the distance from the cell centre to the nearest point; then max-filtered over
    ``max_filter_cells`` x ``max_filter_cells`` cells (3: a point one cell off still scores, as in
    sparse-gslam). The grid covers the points plus ``margin_m`` and the filter's reach.
    """
    pts = check_points("points", points)
    if len(pts) == 0:
        raise RegistrationError("points must hold at least one point")
    if not (np.isfinite(cell_size_m) and cell_size_m > 0):
        raise RegistrationError(f"cell_size_m must be > 0, got {cell_size_m}")
    if not (np.isfinite(margin_m) and margin_m >= 0):
        raise RegistrationError(f"margin_m must be >= 0, got {margin_m}")
    if sigma_m is not None and not (np.isfinite(sigma_m) and sigma_m > 0):
        raise RegistrationError(f"sigma_m must be None or > 0, got {sigma_m}")
    c = float(cell_size_m)
    reach = margin_m + (max_filter_cells // 2 + 1) * c + (4.0 * sigma_m if sigma_m is not None else 0.0)
    lo = np.floor((pts.min(axis=0) - reach) / c) * c
    n = np.ceil((pts.max(axis=0) + reach - lo) / c).astype(np.int64) + 1
    nx, ny = int(n[0]), int(n[1])
    if sigma_m is None:
        u = np.floor((pts - lo) / c).astype(np.int64)
        v = np.zeros((ny, nx))
        v[u[:, 1], u[:, 0]] = 1.0
    else:
        cx = lo[0] + (np.arange(nx) + 0.5) * c
        cy = lo[1] + (np.arange(ny) + 0.5) * c
        centres = np.stack(np.meshgrid(cx, cy, indexing="xy"), axis=-1).reshape(-1, 2)
        d, _ = cKDTree(pts).query(centres, k=1, distance_upper_bound=4.0 * sigma_m)
        v = np.exp(-0.5 * (np.minimum(d, 4.0 * sigma_m) / sigma_m) ** 2).reshape(ny, nx)
        v[v < np.exp(-8.0) + 1e-12] = 0.0
    return grid_stack_from_values(v, lo, c, depth, max_filter_cells)


def thin_points(points: np.ndarray, cell_size_m: float) -> np.ndarray:
    """One point per occupied ``cell_size_m`` cell: the mean of the points in it, cells in (ix, iy)
    order. A query's cost is linear in its points, and a sonar query repeats echoes of the same wall
    while the robot creeps or stands; thinned, each wall cell counts once in the score."""
    pts = check_points("points", points)
    if not (np.isfinite(cell_size_m) and cell_size_m > 0):
        raise RegistrationError(f"cell_size_m must be > 0, got {cell_size_m}")
    if len(pts) == 0:
        return pts.copy()
    u = np.floor(pts / cell_size_m).astype(np.int64)
    cells, inv, cnt = np.unique(u, axis=0, return_inverse=True, return_counts=True)
    out = np.zeros((len(cells), 2))
    np.add.at(out, inv.reshape(-1), pts)
    return out / cnt[:, None]


def angular_step_rad(source: np.ndarray, cell_size_m: float) -> float:
    """Cartographer's yaw step: the rotation that moves the farthest source point by one cell,
    arccos(1 - c^2 / (2 d_max^2)) (capped at pi for points closer than half a cell)."""
    src = check_points("source", source)
    d = float(np.max(np.hypot(src[:, 0], src[:, 1]))) if len(src) else 0.0
    if d <= 0.5 * cell_size_m:
        return float(np.pi)
    return float(np.arccos(1.0 - cell_size_m ** 2 / (2.0 * d * d)))


@dataclass
class _Lattice:
    flat: np.ndarray      # levels of the stack, zero-padded for this query, flattened (uint8)
    base: np.ndarray      # (n_yaw, N) flat index (level 0, offset 0) of each rotated source point
    plane: int            # elements per level
    ncols: int            # elements per row
    yaws: np.ndarray      # (n_yaw,)
    k_max: int
    wx: int
    wy: int
    n_points: int


def _prepare(stack: GridStack, source: np.ndarray, guess: np.ndarray, window_x_m: float, window_y_m: float,
             window_yaw_rad: float, min_score: float, yaw_step_rad: float | None) -> tuple[_Lattice, float]:
    if not isinstance(stack, GridStack):
        raise RegistrationError(f"stack must be a GridStack, got {type(stack).__name__}")
    src = check_points("source", source)
    if len(src) == 0:
        raise RegistrationError("source must hold at least one point")
    guess = check_pose("guess", guess)
    for name, v in (("window_x_m", window_x_m), ("window_y_m", window_y_m), ("window_yaw_rad", window_yaw_rad)):
        if not (np.isfinite(v) and v >= 0):
            raise RegistrationError(f"{name} must be finite and >= 0, got {v}")
    if not (np.isfinite(min_score) and 0 <= min_score <= 1):
        raise RegistrationError(f"min_score must be in [0, 1], got {min_score}")
    c = stack.cell_size_m
    step = angular_step_rad(src, c) if yaw_step_rad is None else float(yaw_step_rad)
    if not (np.isfinite(step) and step > 0):
        raise RegistrationError(f"yaw_step_rad must be > 0, got {yaw_step_rad}")
    k_max = int(np.ceil(window_yaw_rad / step - 1e-9))
    wx = int(np.ceil(window_x_m / c - 1e-9))
    wy = int(np.ceil(window_y_m / c - 1e-9))
    # the largest tie key (_Order), about (k_max + 1) * (wx^2 + wy^2 + 1) * (2 k_max + 1) * (2 wx + 1) *
    # (2 wy + 1), must fit in int64 (e.g. +-10 m at 0.02 m with 2001 yaws does not)
    if float(k_max + 1) * (wx * wx + wy * wy + 1) * (2 * k_max + 1) * (2 * wx + 1) * (2 * wy + 1) >= 2.0 ** 62:
        raise RegistrationError(f"search lattice too large ({2 * k_max + 1} yaws x {2 * wx + 1} x {2 * wy + 1} "
                                "cells): narrow the window or coarsen the steps")
    yaws = guess[2] + np.arange(-k_max, k_max + 1) * step
    cs, sn = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
    px = cs * src[None, :, 0] - sn * src[None, :, 1] + guess[0]
    py = sn * src[None, :, 0] + cs * src[None, :, 1] + guess[1]
    cols = np.floor((px - stack.origin_xy[0]) / c).astype(np.int64) + stack.pad
    rows = np.floor((py - stack.origin_xy[1]) / c).astype(np.int64) + stack.pad
    # Every look-up (point cell + offset within the window) must fall inside the array: pad with zeros
    # (the stack scores 0 outside the target) where the query reaches past the stack.
    nl, nr, nc = stack.levels.shape
    lo_r = max(0, wy - int(rows.min()))
    hi_r = max(0, int(rows.max()) + wy - (nr - 1))
    lo_c = max(0, wx - int(cols.min()))
    hi_c = max(0, int(cols.max()) + wx - (nc - 1))
    levels = stack.levels
    if lo_r or hi_r or lo_c or hi_c:
        levels = np.pad(levels, ((0, 0), (lo_r, hi_r), (lo_c, hi_c)))
    _, nr, nc = levels.shape
    itype = np.int32 if levels.size < 2 ** 31 else np.int64
    base = ((rows + lo_r) * nc + (cols + lo_c)).astype(itype)
    return _Lattice(levels.reshape(-1), base, nr * nc, nc, yaws, k_max, wx, wy, len(src)), step


def _score(stack: GridStack, lat: _Lattice, h: np.ndarray, k: np.ndarray, dx: np.ndarray,
           dy: np.ndarray) -> np.ndarray:
    """(B,) int64 summed level-``h`` values of the source at nodes (yaw index k, offset dx, dy)."""
    out = np.empty(len(k), dtype=np.int64)
    off = (h * lat.plane + dy * lat.ncols + dx).astype(lat.base.dtype)
    step = max(1, _CHUNK_ELEMENTS // max(lat.n_points, 1))
    for a in range(0, len(k), step):
        b = slice(a, a + step)
        idx = lat.base[k[b] + lat.k_max]
        idx += off[b, None]
        out[b] = lat.flat[idx].sum(axis=1, dtype=np.int64)
    return out


class _Order:
    """Integer tie key of a lattice pose (smaller wins at equal score) and its lower bound over a node."""

    def __init__(self, lat: _Lattice):
        self.ny_off = 2 * lat.wy + 1
        self.c = (2 * lat.wx + 1) * self.ny_off
        self.b = (2 * lat.k_max + 1) * self.c
        self.a = (lat.wx * lat.wx + lat.wy * lat.wy + 1) * self.b
        self.lat = lat

    def leaf(self, k, dx, dy):
        lat = self.lat
        return (np.abs(k) * self.a + (dx * dx + dy * dy) * self.b + (k + lat.k_max) * self.c
                + (dx + lat.wx) * self.ny_off + (dy + lat.wy))

    def node(self, h, k, dx, dy):
        """Lower bound of ``leaf`` over the node's block dx..dx+2^h-1, dy..dy+2^h-1 (clipped to the window)."""
        w = np.left_shift(1, h) - 1
        hx = np.minimum(dx + w, self.lat.wx)
        hy = np.minimum(dy + w, self.lat.wy)
        mx = np.where((dx <= 0) & (hx >= 0), 0, np.minimum(dx * dx, hx * hx))
        my = np.where((dy <= 0) & (hy >= 0), 0, np.minimum(dy * dy, hy * hy))
        return np.abs(k) * self.a + (mx + my) * self.b


def _result(lat: _Lattice, stack: GridStack, guess: np.ndarray, step: float, best_s: int, key: int,
            order: _Order, evaluations: int) -> LatticeMatch:
    rest = key % order.b
    k = rest // order.c - lat.k_max
    rest = rest % order.c
    dx = rest // order.ny_off - lat.wx
    dy = rest % order.ny_off - lat.wy
    c = stack.cell_size_m
    pose = np.array([guess[0] + dx * c, guess[1] + dy * c, lat.yaws[k + lat.k_max]])
    size = (2 * lat.k_max + 1) * (2 * lat.wx + 1) * (2 * lat.wy + 1)
    return LatticeMatch(pose, best_s / (SCORE_MAX * lat.n_points), c, step, int(evaluations), int(size),
                        (int(k), int(dx), int(dy)))


def _threshold(min_score: float, n: int) -> int:
    """Smallest integer sum whose mean score is >= min_score (up to rounding of min_score itself)."""
    return int(np.ceil(min_score * SCORE_MAX * n - 1e-6))


def _children(h: np.ndarray, k: np.ndarray, dx: np.ndarray, dy: np.ndarray, lat: _Lattice):
    """The four children (level h - 1) of each node, those starting outside the window dropped;
    also returns the index of each child's parent."""
    half = np.left_shift(1, h - 1)
    cdx = (dx[:, None] + np.array([0, 1, 0, 1])[None, :] * half[:, None]).reshape(-1)
    cdy = (dy[:, None] + np.array([0, 0, 1, 1])[None, :] * half[:, None]).reshape(-1)
    parent = np.repeat(np.arange(len(h)), 4)
    ok = (cdx <= lat.wx) & (cdy <= lat.wy)
    return np.repeat(h - 1, 4)[ok], np.repeat(k, 4)[ok], cdx[ok], cdy[ok], parent[ok]


# --- compiled depth-first search (optional: numba) ----------------------------------------------------
def _dfs(flat, base, plane, ncols, k_max, wx, wy, h0, thr, ka, kb, kc, kny):
    """Depth-first branch and bound (Cartographer's order: roots and each node's children visited best
    bound first), on the same lattice, scores and tie keys as the numpy search. Returns (best sum,
    best tie key, nodes scored); best tie key = int64 max when nothing reaches ``thr``."""
    n_yaw, n = base.shape
    w0 = 1 << h0
    nxr = (2 * wx) // w0 + 1
    nyr = (2 * wy) // w0 + 1
    nroots = n_yaw * nxr * nyr
    big = np.iinfo(np.int64).max
    cap = nroots + 4 * (h0 + 1)
    sh = np.empty(cap, np.int64)
    sk = np.empty(cap, np.int64)
    sx = np.empty(cap, np.int64)
    sy = np.empty(cap, np.int64)
    ss = np.empty(cap, np.int64)
    sq = np.empty(cap, np.int64)
    rs = np.empty(nroots, np.int64)
    rq = np.empty(nroots, np.int64)
    rk = np.empty(nroots, np.int64)
    rx = np.empty(nroots, np.int64)
    ry = np.empty(nroots, np.int64)
    evals = 0
    r = 0
    for kk in range(n_yaw):
        for a in range(nxr):
            for b in range(nyr):
                dx = -wx + a * w0
                dy = -wy + b * w0
                off = h0 * plane + dy * ncols + dx
                acc = 0
                for i in range(n):
                    acc += flat[base[kk, i] + off]
                k = kk - k_max
                hx = min(dx + w0 - 1, wx)
                hy = min(dy + w0 - 1, wy)
                mx = 0 if (dx <= 0 and hx >= 0) else min(dx * dx, hx * hx)
                my = 0 if (dy <= 0 and hy >= 0) else min(dy * dy, hy * hy)
                rs[r] = acc
                rq[r] = abs(k) * ka + (mx + my) * kb
                rk[r] = k
                rx[r] = dx
                ry[r] = dy
                r += 1
    evals += nroots
    best_s = thr - 1
    best_q = big
    if h0 == 0:
        for r in range(nroots):
            q = abs(rk[r]) * ka + (rx[r] * rx[r] + ry[r] * ry[r]) * kb + (rk[r] + k_max) * kc \
                + (rx[r] + wx) * kny + (ry[r] + wy)
            if rs[r] > best_s or (rs[r] == best_s and q < best_q):
                best_s = rs[r]
                best_q = q
        return best_s, best_q, evals
    # roots sorted best first: by score descending, then tie key ascending (stable sorts)
    o1 = np.argsort(rq, kind="mergesort")
    o2 = np.argsort(-rs[o1], kind="mergesort")
    order = o1[o2]
    top = 0
    for t in range(nroots - 1, -1, -1):        # worst pushed first, best on top
        r = order[t]
        sh[top] = h0
        sk[top] = rk[r]
        sx[top] = rx[r]
        sy[top] = ry[r]
        ss[top] = rs[r]
        sq[top] = rq[r]
        top += 1
    cs = np.empty(4, np.int64)
    cq = np.empty(4, np.int64)
    cx = np.empty(4, np.int64)
    cy = np.empty(4, np.int64)
    while top > 0:
        top -= 1
        h = sh[top]
        k = sk[top]
        if not (ss[top] > best_s or (ss[top] == best_s and sq[top] <= best_q)):
            continue
        w = 1 << (h - 1)
        nc = 0
        for c in range(4):
            dx = sx[top] + (c & 1) * w
            dy = sy[top] + (c >> 1) * w
            if dx > wx or dy > wy:
                continue
            off = (h - 1) * plane + dy * ncols + dx
            acc = 0
            kk = k + k_max
            for i in range(n):
                acc += flat[base[kk, i] + off]
            cs[nc] = acc
            cx[nc] = dx
            cy[nc] = dy
            nc += 1
        evals += nc
        if h == 1:
            for c in range(nc):
                q = abs(k) * ka + (cx[c] * cx[c] + cy[c] * cy[c]) * kb + (k + k_max) * kc \
                    + (cx[c] + wx) * kny + (cy[c] + wy)
                if cs[c] > best_s or (cs[c] == best_s and q < best_q):
                    best_s = cs[c]
                    best_q = q
            continue
        for c in range(nc):
            ww = w - 1
            hx = min(cx[c] + ww, wx)
            hy = min(cy[c] + ww, wy)
            mx = 0 if (cx[c] <= 0 and hx >= 0) else min(cx[c] * cx[c], hx * hx)
            my = 0 if (cy[c] <= 0 and hy >= 0) else min(cy[c] * cy[c], hy * hy)
            cq[c] = abs(k) * ka + (mx + my) * kb
        # push children worst first (insertion order by (score desc, key asc) reversed)
        for t in range(nc):
            bi = -1
            for c in range(nc):
                if cs[c] < 0:
                    continue
                if bi < 0 or cs[c] < cs[bi] or (cs[c] == cs[bi] and cq[c] > cq[bi]):
                    bi = c
            if cs[bi] > best_s or (cs[bi] == best_s and cq[bi] <= best_q):
                sh[top] = h - 1
                sk[top] = k
                sx[top] = cx[bi]
                sy[top] = cy[bi]
                ss[top] = cs[bi]
                sq[top] = cq[bi]
                top += 1
            cs[bi] = -1
    return best_s, best_q, evals


try:                                   # the compiled search when numba is installed
    import numba as _numba
    _dfs_compiled = _numba.njit(cache=True, nogil=True)(_dfs)
except ImportError:                    # pragma: no cover - exercised where numba is absent
    _dfs_compiled = None

HAVE_NUMBA = _dfs_compiled is not None



def match_branch_bound(stack: GridStack, source: np.ndarray, guess: np.ndarray, window_x_m: float,
                       window_y_m: float, window_yaw_rad: float, min_score: float = 0.55,
                       yaw_step_rad: float | None = None, tau_step: float = 0.02,
                       stats: dict | None = None, kernel: str = "auto") -> LatticeMatch | None:
    """Best lattice pose of ``source`` (N, 2) [m, source frame] in the target of ``stack`` within
    +-``window_x_m``, +-``window_y_m`` and +-``window_yaw_rad`` about ``guess`` = target_T_source (3,),
    or None if no lattice pose scores >= ``min_score`` (in [0, 1]).

    ``yaw_step_rad`` None: ``angular_step_rad(source, stack.cell_size_m)``. ``stats``, if given,
    receives ``evaluations`` (nodes scored) and ``lattice_size`` (also when None is returned).

    Search: the roots (every yaw x blocks of 2^h0 cells, h0 the smallest level whose block spans the
    window, at most the stack's depth) are scored; then passes of a decreasing threshold expand, level
    by level and in one gather per level, every node whose bound reaches the threshold and can still
    beat the best pose found. Passes lower the threshold by ``tau_step`` (score units) each: it changes
    the work (smaller: fewer wasted nodes, more numpy calls), not the result.

    ``kernel``: "numpy" (the search above), "numba" (a compiled depth-first search, Cartographer's
    order; needs numba; compiled on the first call of a process) or "auto" (numba when installed).
    Both return the same pose and score; ``evaluations`` differs (the orders differ).
    """
    lat, step = _prepare(stack, source, guess, window_x_m, window_y_m, window_yaw_rad, min_score, yaw_step_rad)
    guess = check_pose("guess", guess)
    if not (np.isfinite(tau_step) and tau_step > 0):
        raise RegistrationError(f"tau_step must be > 0, got {tau_step}")
    if kernel not in ("auto", "numpy", "numba"):
        raise RegistrationError(f"kernel must be 'auto', 'numpy' or 'numba', got {kernel!r}")
    if kernel == "numba" and not HAVE_NUMBA:
        raise RegistrationError("kernel='numba' needs the numba package")
    order = _Order(lat)
    span = 2 * max(lat.wx, lat.wy) + 1
    h0 = min(stack.depth, int(np.ceil(np.log2(span))) if span > 1 else 0)
    size = (2 * lat.k_max + 1) * (2 * lat.wx + 1) * (2 * lat.wy + 1)
    if kernel == "numba" or (kernel == "auto" and HAVE_NUMBA):
        best_s, best_key, evaluations = _dfs_compiled(
            lat.flat, lat.base.astype(np.int64), lat.plane, lat.ncols, lat.k_max, lat.wx, lat.wy, h0,
            _threshold(min_score, lat.n_points), order.a, order.b, order.c, order.ny_off)
        if stats is not None:
            stats["evaluations"] = int(evaluations)
            stats["lattice_size"] = int(size)
        if best_key == np.iinfo(np.int64).max:
            return None
        return _result(lat, stack, guess, step, int(best_s), int(best_key), order, int(evaluations))
    w0 = 1 << h0
    ks = np.arange(-lat.k_max, lat.k_max + 1)
    xs = np.arange(-lat.wx, lat.wx + 1, w0)
    ys = np.arange(-lat.wy, lat.wy + 1, w0)
    k, dx, dy = (a.reshape(-1) for a in np.meshgrid(ks, xs, ys, indexing="ij"))
    h = np.full(len(k), h0, dtype=np.int64)
    best = [_threshold(min_score, lat.n_points) - 1, np.iinfo(np.int64).max]   # incumbent (sum, tie key)
    evaluations = 0

    def score(h, k, dx, dy):
        nonlocal evaluations
        evaluations += len(k)
        return _score(stack, lat, h, k, dx, dy)

    def absorb_leaves(s, k, dx, dy):
        if len(s) == 0:
            return
        top = s.max()
        key = int(order.leaf(k[s == top], dx[s == top], dy[s == top]).min())
        if top > best[0] or (top == best[0] and key < best[1]):
            best[0], best[1] = int(top), key

    def alive(s, h, k, dx, dy):
        nkey = order.node(h, k, dx, dy)
        return (s > best[0]) | ((s == best[0]) & (nkey <= best[1])), nkey

    s = score(h, k, dx, dy)
    if h0 == 0:
        absorb_leaves(s, k, dx, dy)
    else:
        # Passes of decreasing threshold tau: a pass expands, level by level, every node whose bound is
        # >= tau (and can still beat the incumbent); nodes below tau wait for a later pass. Every node
        # expanded before the pass that finds the optimum s* has a bound > s*, which any exact search
        # must expand too; the last pass also expands nodes with bounds in [tau, s*).
        delta = max(1, int(round(tau_step * SCORE_MAX * lat.n_points)))
        wait = (h, k, dx, dy, s)
        tau = int(s.max())
        while True:
            keep, _ = alive(wait[4], wait[0], wait[1], wait[2], wait[3])
            wait = tuple(a[keep] for a in wait)
            if len(wait[0]) == 0:
                break
            tau = min(tau, int(wait[4].max()))
            now = wait[4] >= tau
            act = tuple(a[now] for a in wait)
            wait = tuple(a[~now] for a in wait)
            while len(act[0]):
                top = act[0].max()
                lv = act[0] == top
                parents = tuple(a[lv] for a in act)
                act = tuple(a[~lv] for a in act)
                keep, _ = alive(parents[4], *parents[:4])
                ch, ck, cdx, cdy, _ = _children(*(a[keep] for a in parents[:4]), lat)
                if len(ch) == 0:
                    continue
                cs = score(ch, ck, cdx, cdy)
                if top == 1:
                    absorb_leaves(cs, ck, cdx, cdy)
                    continue
                keep, _ = alive(cs, ch, ck, cdx, cdy)
                hi = keep & (cs >= tau)
                lo = keep & (cs < tau)
                act = tuple(np.concatenate([a, b[hi]]) for a, b in zip(act, (ch, ck, cdx, cdy, cs)))
                wait = tuple(np.concatenate([a, b[lo]]) for a, b in zip(wait, (ch, ck, cdx, cdy, cs)))
            tau -= delta
    best_s, best_key = best
    size = (2 * lat.k_max + 1) * (2 * lat.wx + 1) * (2 * lat.wy + 1)
    if stats is not None:
        stats["evaluations"] = int(evaluations)
        stats["lattice_size"] = int(size)
    if best_key == np.iinfo(np.int64).max:
        return None
    return _result(lat, stack, guess, step, best_s, best_key, order, evaluations)


def match_exhaustive(stack: GridStack, source: np.ndarray, guess: np.ndarray, window_x_m: float,
                     window_y_m: float, window_yaw_rad: float, min_score: float = 0.55,
                     yaw_step_rad: float | None = None, stats: dict | None = None) -> LatticeMatch | None:
    """``match_branch_bound``'s answer by scoring every lattice pose on the base grid (the reference;
    same arguments, same lattice, same tie order)."""
    lat, step = _prepare(stack, source, guess, window_x_m, window_y_m, window_yaw_rad, min_score, yaw_step_rad)
    guess = check_pose("guess", guess)
    order = _Order(lat)
    xs = np.arange(-lat.wx, lat.wx + 1)
    ys = np.arange(-lat.wy, lat.wy + 1)
    gx, gy = (a.reshape(-1) for a in np.meshgrid(xs, ys, indexing="ij"))
    best_s = _threshold(min_score, lat.n_points) - 1
    best_key = np.iinfo(np.int64).max
    for kk in range(-lat.k_max, lat.k_max + 1):
        k = np.full(len(gx), kk, dtype=np.int64)
        s = _score(stack, lat, np.zeros(len(gx), np.int64), k, gx, gy)
        top = s.max()
        key = int(order.leaf(k[s == top], gx[s == top], gy[s == top]).min())
        if top > best_s or (top == best_s and key < best_key):
            best_s, best_key = int(top), key
    size = (2 * lat.k_max + 1) * len(gx)
    if stats is not None:
        stats["evaluations"] = int(size)
        stats["lattice_size"] = int(size)
    if best_key == np.iinfo(np.int64).max:
        return None
    return _result(lat, stack, guess, step, best_s, best_key, order, size)


def refine_match(match: LatticeMatch, source: np.ndarray, target: np.ndarray, params: MatchParams,
                 source_weights: np.ndarray | None = None, field=None, window_cells: int = 3,
                 window_steps: int = 4) -> RegistrationResult:
    """Refine a lattice optimum with ``registration_correlative.match_correlative`` on the likelihood
    field of ``target`` (N, 2) at ``params.cell_size_m`` (finer than the stack, e.g. 0.05 m under a
    0.1 m stack), searching +-``window_cells`` lattice cells and +-``window_steps`` lattice yaw steps
    about ``match.pose``: fine lattice, sub-cell Nelder-Mead, inlier fraction, score-surface covariance.

    Why a window of several lattice steps: the lattice optimum is not the lattice pose nearest the
    truth. A max-filtered grid scores a plateau of poses alike (ties go to the guess), and a yaw step
    sized for the farthest point leaves yaw and translation trading off for the nearer ones. Measured on
    the room of tests/test_branch_bound.py (12 random offsets up to 1.5 m / 0.4 rad, 3x3 filter): the
    lattice optimum was up to 1.3 cells / 2.2 steps from the truth at 0.05 m and 2.4 cells / 3.6 steps
    at 0.1 m.

    Returns its RegistrationResult (``ok`` False with a reason when the match fails its checks), with
    ``info["bnb_score"]``, ``info["bnb_pose"]`` and ``info["bnb_evaluations"]`` added. ``field`` may be a
    prebuilt ``covariance.build_likelihood_field(target, params, margin)`` reused across queries.
    """
    from .registration_correlative import match_correlative

    if not (isinstance(window_cells, (int, np.integer)) and window_cells >= 0
            and isinstance(window_steps, (int, np.integer)) and window_steps >= 0):
        raise RegistrationError(f"window_cells and window_steps must be integers >= 0, got {window_cells}, "
                                f"{window_steps}")
    p = dataclasses.replace(params, window_xy_m=window_cells * match.cell_size_m,
                            window_yaw_rad=window_steps * match.yaw_step_rad, coarse_cells=1)
    r = match_correlative(source, target, match.pose, p, source_weights=source_weights, field=field)
    r.info.update(bnb_score=match.score, bnb_pose=match.pose.copy(), bnb_evaluations=match.evaluations)
    return r
