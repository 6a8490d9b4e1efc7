"""Likelihood fields over target points, and the covariance of a match from its score surface.

The score of a candidate pose is the summed (weighted) log-likelihood of the transformed source points
in a likelihood field built from the target points (Thrun's "likelihood field" range model: a point at
distance d from the nearest target point has likelihood floor + (1 - floor) exp(-d^2 / 2 sigma^2)).

The covariance follows Olson, "Real-time correlative scan matching" (ICRA 2009): treat
exp(temperature * (score - best)) on a local lattice of poses as an unnormalised posterior and take its
second moment about the best pose. Along a straight corridor the score does not change, so the
posterior is flat along it and the variance is large; across, it falls off within a cell or two. A
direction whose variance approaches that of a uniform distribution over the sampled window is flat
everywhere we looked: it is declared unconstrained and given a large variance, so the factor says
nothing along it rather than "within the window".
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from .registration import MatchParams, transform_points


@dataclass(frozen=True)
class LikelihoodField:
    """Log-likelihood per cell of a point in the target frame; cells outside hold ``floor_logl``."""

    origin_xy: np.ndarray      # (2,) [m] lower-left corner of element [0, 0] in the target frame
    cell_size_m: float
    logl: np.ndarray           # (ny, nx) log-likelihood, row = y index, column = x index
    floor_logl: float
    inlier_logl: float         # logl at inlier_distance_m: a point scoring above it is an inlier
    tree: "cKDTree | _LazyTree"   # the target points, for the exact (continuous) log-likelihood
    sigma_m: float
    floor: float
    support_logl: float        # logl at 4 sigma: a point scoring above it has a target point near it
    buckets: Optional["NearestCells"] = None   # the target points' candidates per cell (compiled ``exact``)

    def indices(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ix, iy) int64 cell indices of (N, 2) points (may be outside the array)."""
        u = np.floor((xy - self.origin_xy) / self.cell_size_m).astype(np.int64)
        return u[:, 0], u[:, 1]

    def lookup(self, xy: np.ndarray) -> np.ndarray:
        """(N,) log-likelihood of each point (nearest cell)."""
        ix, iy = self.indices(xy)
        ny, nx = self.logl.shape
        inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        out = np.full(len(xy), self.floor_logl)
        out[inside] = self.logl[iy[inside], ix[inside]]
        return out

    def exact(self, xy: np.ndarray) -> np.ndarray:
        """(N,) log-likelihood from the exact distance to the nearest target point (no lattice)."""
        cutoff = 4.0 * self.sigma_m
        if self.buckets is not None:
            d = self.buckets.nearest_distance(xy, cutoff)
            if _loglik_compiled is not None:
                # the expression below point by point, compiled: without AVX512F numpy's float64 exp and
                # log are the C library's, as numba's, so the same bits (0 mismatches in 20 M distances;
                # tests/test_likelihood_kernels.py checks against the KD-tree path)
                out = np.empty(len(d))
                _loglik_compiled(d, self.floor, self.sigma_m, cutoff, out)
                return out
        else:
            d, _ = self.tree.query(xy, k=1, distance_upper_bound=cutoff)
        return field_logl(np.minimum(d, cutoff), self.floor, self.sigma_m)

    def lookup_bilinear(self, xy: np.ndarray) -> np.ndarray:
        """(N,) log-likelihood interpolated bilinearly between cell centres (for sub-cell refinement);
        ``floor_logl`` outside the cell centres' hull, as ``scipy.ndimage.map_coordinates`` (order 1,
        mode "constant"), which stands in where numba is not installed."""
        u = (xy - self.origin_xy) / self.cell_size_m - 0.5
        if _bilinear_compiled is not None:
            out = np.empty(len(u))
            _bilinear_compiled(self.logl, np.ascontiguousarray(u[:, 0]), np.ascontiguousarray(u[:, 1]),
                               self.floor_logl, out)
            return out
        return ndimage.map_coordinates(self.logl, [u[:, 1], u[:, 0]], order=1, mode="constant",
                                       cval=self.floor_logl, prefilter=False)


def field_logl(d: np.ndarray, floor: float, sigma: float) -> np.ndarray:
    """The likelihood field's log-likelihood of distances ``d`` (an array; numpy's float64 exp and log):
    log(floor + (1 - floor) exp(-(d / sigma)^2 / 2))."""
    return np.log(floor + (1.0 - floor) * np.exp(-0.5 * (d / sigma) ** 2))


def _numpy_has_avx512f() -> bool:
    """Whether numpy dispatches to its AVX512F kernels (float64 exp and log of its own there), or cannot say."""
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as feats
    except ImportError:                # pragma: no cover - numpy 1.x
        try:
            from numpy.core._multiarray_umath import __cpu_features__ as feats
        except ImportError:
            return True
    return bool(feats.get("AVX512F", False))


def _loglik(d: np.ndarray, floor: float, sigma: float, cutoff: float, out: np.ndarray) -> None:
    """out = log(floor + (1 - floor) exp(-(min(d, cutoff) / sigma)^2 / 2)), element by element, in
    ``LikelihoodField.exact``'s numpy order of operations (the square as a product, as numpy's ** 2)."""
    for n in range(d.shape[0]):
        x = d[n]
        if x > cutoff:                  # np.minimum(d, cutoff) (a NaN stays NaN, as there)
            x = cutoff
        r = x / sigma
        out[n] = np.log(floor + (1.0 - floor) * np.exp(-0.5 * (r * r)))


class _LazyTree:
    """A cKDTree of ``points`` built on the first ``query``: with the compiled kernels the field's exact
    distances come from ``NearestCells`` and the tree is never asked (its build was ~4 % of a loop match)."""

    def __init__(self, points: np.ndarray) -> None:
        self.points = points
        self._tree: Optional[cKDTree] = None

    def query(self, *args, **kwargs):
        if self._tree is None:
            self._tree = cKDTree(self.points)
        return self._tree.query(*args, **kwargs)


def _bilinear(grid: np.ndarray, u: np.ndarray, v: np.ndarray, cval: float, out: np.ndarray) -> None:
    """out[n] = ``grid`` (ny, nx) interpolated at column u[n], row v[n] (cell-centre coordinates); cval
    outside [0, nx - 1] x [0, ny - 1]. map_coordinates' result to rounding (~1e-16 relative), 6-10x
    faster: the likelihood-field lookups of a loop search are most of its time."""
    ny, nx = grid.shape
    for n in range(u.shape[0]):
        x = u[n]
        y = v[n]
        if not (x >= 0.0 and x <= nx - 1 and y >= 0.0 and y <= ny - 1):
            out[n] = cval
            continue
        i0 = min(int(x), nx - 1)
        j0 = min(int(y), ny - 1)
        i1 = min(i0 + 1, nx - 1)
        j1 = min(j0 + 1, ny - 1)
        tx = x - i0
        ty = y - j0
        top = (1.0 - tx) * grid[j0, i0] + tx * grid[j0, i1]
        bottom = (1.0 - tx) * grid[j1, i0] + tx * grid[j1, i1]
        out[n] = (1.0 - ty) * top + ty * bottom


def _distance_grid_sq(pts: np.ndarray, cx: np.ndarray, cy: np.ndarray, x0: float, y0: float, c: float,
                      reach: int, d2: np.ndarray) -> None:
    """d2[j, i] = min(d2[j, i], squared distance from cell centre (cx[i], cy[j]) to the nearest of ``pts``)
    over the cells within ``reach`` cells of each point. ``build_likelihood_field`` takes the root once per
    cell: the KD-tree's nearest distance bit for bit (the same differences, squares and sum; the root of the
    least square is the least root, the root being correctly rounded and monotonic), at the cost of the
    cells near the points instead of every cell, and without a root per cell and point."""
    ny, nx = d2.shape
    for n in range(pts.shape[0]):
        px = pts[n, 0]
        py = pts[n, 1]
        i0 = int(np.floor((px - x0) / c))
        j0 = int(np.floor((py - y0) / c))
        for j in range(max(j0 - reach, 0), min(j0 + reach + 1, ny)):
            dy = cy[j] - py
            for i in range(max(i0 - reach, 0), min(i0 + reach + 1, nx)):
                dx = cx[i] - px
                r2 = dx * dx + dy * dy
                if r2 < d2[j, i]:
                    d2[j, i] = r2


def _nearest_distance(q: np.ndarray, pts: np.ndarray, start: np.ndarray, nbx: int, nby: int, x0: float,
                      y0: float, b: float, ub2: float, out: np.ndarray) -> None:
    """out[n] = distance from q[n] to the nearest of ``pts`` (sorted by bucket: bucket (i, j) holds
    pts[start[j * nbx + i]:start[j * nbx + i + 1]], buckets ``b`` wide from (x0, y0)) if its square is
    below ``ub2``, else inf: what ``cKDTree.query(q, k=1, distance_upper_bound=sqrt(ub2))`` returns, bit
    for bit (the same differences, squares, sum, comparison with the bound squared, and root). ``b`` must
    be at least the bound, so the 3 x 3 buckets about q's hold every point within it."""
    for n in range(q.shape[0]):
        x = q[n, 0]
        y = q[n, 1]
        fx = (x - x0) / b
        fy = (y - y0) / b
        best = np.inf
        if fx >= -1.0 and fx < nbx + 1.0 and fy >= -1.0 and fy < nby + 1.0:
            ix = int(np.floor(fx))
            iy = int(np.floor(fy))
            i_lo, i_hi = max(ix - 1, 0), min(ix + 2, nbx)
            if i_lo < i_hi:
                for j in range(max(iy - 1, 0), min(iy + 2, nby)):
                    # the buckets of one row are consecutive in ``pts``: one range for the three
                    for p in range(start[j * nbx + i_lo], start[j * nbx + i_hi]):
                        dx = x - pts[p, 0]
                        dy = y - pts[p, 1]
                        d2 = dx * dx + dy * dy
                        if d2 < best:
                            best = d2
        out[n] = np.sqrt(best) if best < ub2 else np.inf


def _near_cells(pts: np.ndarray, x0: float, y0: float, g: float, ncx: int, ncy: int, reach: float,
                u2: np.ndarray, t2: np.ndarray, start: np.ndarray, cx: np.ndarray, cy: np.ndarray,
                mode: int) -> None:
    """One pass of ``NearestCells``' build over the cells of side ``g`` (from (x0, y0), ``ncx`` x ``ncy``)
    within ``reach`` of each point: mode 0, u2[cell] = min of the squared distance from a point to the cell's
    farthest corner (an upper bound of any query's nearest distance in the cell); mode 1, count the points
    whose squared distance to the cell is at most t2[cell] into start[cell + 1]; mode 2, store them at
    start[cell] (advanced)."""
    for n in range(pts.shape[0]):
        px = pts[n, 0]
        py = pts[n, 1]
        i_lo = max(int(np.floor((px - reach - x0) / g)), 0)
        i_hi = min(int(np.floor((px + reach - x0) / g)), ncx - 1)
        j_lo = max(int(np.floor((py - reach - y0) / g)), 0)
        j_hi = min(int(np.floor((py + reach - y0) / g)), ncy - 1)
        for j in range(j_lo, j_hi + 1):
            ry0 = y0 + j * g
            ry1 = ry0 + g
            if mode == 0:
                hy = max(abs(py - ry0), abs(py - ry1))
            else:
                hy = ry0 - py if py < ry0 else (py - ry1 if py > ry1 else 0.0)
            for i in range(i_lo, i_hi + 1):
                rx0 = x0 + i * g
                rx1 = rx0 + g
                c = j * ncx + i
                if mode == 0:
                    hx = max(abs(px - rx0), abs(px - rx1))
                    h2 = hx * hx + hy * hy
                    if h2 < u2[c]:
                        u2[c] = h2
                    continue
                dx = rx0 - px if px < rx0 else (px - rx1 if px > rx1 else 0.0)
                if dx * dx + hy * hy <= t2[c]:
                    if mode == 1:
                        start[c + 1] += 1
                    else:
                        k = start[c]
                        cx[k] = px
                        cy[k] = py
                        start[c] = k + 1


def _near_cells_query(q: np.ndarray, x0: float, y0: float, g: float, ncx: int, ncy: int, start: np.ndarray,
                      cx: np.ndarray, cy: np.ndarray, ub2: float, out: np.ndarray) -> None:
    """out[n] = distance from q[n] to the nearest of its cell's candidates if its square is below ``ub2``,
    else inf: ``_nearest_distance``'s differences, squares, sum, comparison and root on a subset that holds
    every point that can be the nearest one within the bound (``NearestCells``)."""
    for n in range(q.shape[0]):
        x = q[n, 0]
        y = q[n, 1]
        fx = (x - x0) / g
        fy = (y - y0) / g
        best = np.inf
        if fx >= 0.0 and fx < ncx and fy >= 0.0 and fy < ncy:
            c = int(fy) * ncx + int(fx)
            for k in range(start[c], start[c + 1]):
                dx = x - cx[k]
                dy = y - cy[k]
                d2 = dx * dx + dy * dy
                if d2 < best:
                    best = d2
        out[n] = np.sqrt(best) if best < ub2 else np.inf


def _bilinear_shifted(grid: np.ndarray, q: np.ndarray, dx: float, dys: np.ndarray, ox: float, oy: float,
                      c: float, cval: float, out: np.ndarray) -> None:
    """out[a, n] = ``LikelihoodField.lookup_bilinear`` of point q[n] + (dx, dys[a]) (``grid`` the field's
    log-likelihood, (ox, oy) its origin, ``c`` its cell): the same sums, quotients and interpolation,
    without the (len(dys), N, 2) array of shifted points."""
    n_pts = q.shape[0]
    u = np.empty(dys.shape[0] * n_pts)
    v = np.empty(dys.shape[0] * n_pts)
    for a in range(dys.shape[0]):
        for n in range(n_pts):
            u[a * n_pts + n] = ((q[n, 0] + dx) - ox) / c - 0.5
            v[a * n_pts + n] = ((q[n, 1] + dys[a]) - oy) / c - 0.5
    _bilinear_inner(grid, u, v, cval, out.reshape(dys.shape[0] * n_pts))


def _bilinear_surface(grid_t: np.ndarray, q: np.ndarray, dxs: np.ndarray, dys: np.ndarray, ox: float, oy: float,
                      c: float, cval: float, out: np.ndarray) -> None:
    """out[a, b, n] = ``_bilinear_shifted`` of point q[n] shifted by (dxs[a], dys[b]), for every a at once:
    the same sums, quotients and interpolation, bit for bit, with ``grid_t`` the field's log-likelihood
    *transposed* (nx, ny) and the loops point by point (a point's shifts read one small block of the
    table, column by column; the shift-by-shift order swept the whole table per shift: 1.7x slower).
    A point's row coordinates (y, j0, j1, ty of each dy) do not depend on dx: made once per point, not
    once per (dx, dy)."""
    nx, ny = grid_t.shape
    nb = dys.shape[0]
    jy0 = np.empty(nb, dtype=np.int64)
    jy1 = np.empty(nb, dtype=np.int64)
    tys = np.empty(nb)
    yok = np.empty(nb, dtype=np.bool_)
    for n in range(q.shape[0]):
        qx = q[n, 0]
        qy = q[n, 1]
        for b in range(nb):
            y = ((qy + dys[b]) - oy) / c - 0.5
            if not (y >= 0.0 and y <= ny - 1):
                yok[b] = False
                continue
            yok[b] = True
            j0 = min(int(y), ny - 1)
            jy0[b] = j0
            jy1[b] = min(j0 + 1, ny - 1)
            tys[b] = y - j0
        for a in range(dxs.shape[0]):
            x = ((qx + dxs[a]) - ox) / c - 0.5
            if not (x >= 0.0 and x <= nx - 1):
                for b in range(nb):
                    out[a, b, n] = cval
                continue
            i0 = min(int(x), nx - 1)
            i1 = min(i0 + 1, nx - 1)
            tx = x - i0
            for b in range(nb):
                if not yok[b]:
                    out[a, b, n] = cval
                    continue
                j0 = jy0[b]
                j1 = jy1[b]
                ty = tys[b]
                top = (1.0 - tx) * grid_t[i0, j0] + tx * grid_t[i1, j0]
                bottom = (1.0 - tx) * grid_t[i0, j1] + tx * grid_t[i1, j1]
                out[a, b, n] = (1.0 - ty) * top + ty * bottom


try:                                   # the compiled kernels when numba is installed
    import numba as _numba
    _bilinear_compiled = _numba.njit(cache=True, nogil=True)(_bilinear)
    _bilinear_inner = _bilinear_compiled
    _bilinear_shifted_compiled = _numba.njit(cache=True, nogil=True)(_bilinear_shifted)
    _bilinear_surface_compiled = _numba.njit(cache=True, nogil=True)(_bilinear_surface)
    _loglik_compiled = _numba.njit(cache=True, nogil=True)(_loglik)
    if _numpy_has_avx512f():           # numpy's own SIMD exp/log there: keep numpy's
        _loglik_compiled = None
    _distance_grid_sq_compiled = _numba.njit(cache=True, nogil=True)(_distance_grid_sq)
    _nearest_distance_compiled = _numba.njit(cache=True, nogil=True)(_nearest_distance)
    _near_cells_compiled = _numba.njit(cache=True, nogil=True)(_near_cells)
    _near_cells_query_compiled = _numba.njit(cache=True, nogil=True)(_near_cells_query)
except ImportError:                    # pragma: no cover - exercised where numba is absent
    _bilinear_compiled = None
    _bilinear_shifted_compiled = None
    _bilinear_surface_compiled = None
    _loglik_compiled = None
    _distance_grid_sq_compiled = None
    _nearest_distance_compiled = None
    _near_cells_compiled = None
    _near_cells_query_compiled = None


class PointBuckets:
    """Points sorted into square buckets of ``bucket_m``, for the distance to the nearest one within a
    bound of at most ``bucket_m`` (``_nearest_distance``; the KD-tree's answer for a fraction of its cost
    on the few hundred points of one refinement step)."""

    def __init__(self, pts: np.ndarray, bucket_m: float) -> None:
        pts = np.ascontiguousarray(pts, dtype=float)
        self.b = float(bucket_m)
        self.x0, self.y0 = (float(v) for v in pts.min(axis=0))
        u = np.floor((pts - [self.x0, self.y0]) / self.b).astype(np.int64)
        self.nbx, self.nby = int(u[:, 0].max()) + 1, int(u[:, 1].max()) + 1
        cell = u[:, 1] * self.nbx + u[:, 0]
        order = np.argsort(cell, kind="stable")
        self.pts = np.ascontiguousarray(pts[order])
        self.start = np.searchsorted(cell[order], np.arange(self.nbx * self.nby + 1)).astype(np.int64)

    def nearest_distance(self, q: np.ndarray, bound: float) -> np.ndarray:
        """(N,) distance from each of ``q`` (N, 2) to the nearest point, inf where none is nearer than
        ``bound`` (<= ``bucket_m``)."""
        if not bound <= self.b:
            raise ValueError(f"bound {bound} exceeds the bucket size {self.b}")
        out = np.empty(len(q))
        _nearest_distance_compiled(np.ascontiguousarray(q, dtype=float), self.pts, self.start, self.nbx, self.nby,
                                   self.x0, self.y0, self.b, float(bound) ** 2, out)
        return out


class NearestCells:
    """The points' candidates for the nearest one per cell of a grid of ``cell_m`` (default half the bound):
    the points within ``bound`` of the cell and no farther from it than the nearest farthest-corner
    distance of any point (so every point that can be nearest to a query in the cell within the bound),
    with a margin for rounding; ``nearest_distance`` then scans one cell's few candidates instead of 3 x 3
    buckets of ``PointBuckets``: the same distances bit for bit (the same arithmetic on a subset that holds
    the minimum; tests/test_likelihood_kernels.py compares with the KD-tree)."""

    def __init__(self, pts: np.ndarray, bound: float, cell_m: Optional[float] = None) -> None:
        pts = np.ascontiguousarray(pts, dtype=float)
        self.bound = float(bound)
        g = self.g = float(cell_m) if cell_m is not None else 0.5 * self.bound
        # a point or query rounded across a cell edge moves by ~1e-16 of its coordinates: the margin covers it
        margin = 1e-9 * (1.0 + float(np.abs(pts).max()) + self.bound)
        reach = self.bound + margin
        self.x0, self.y0 = (float(v) for v in pts.min(axis=0) - reach - g)
        hi = pts.max(axis=0) + reach + g
        self.ncx, self.ncy = (int(v) for v in np.ceil((hi - [self.x0, self.y0]) / g) + 1)
        nc = self.ncx * self.ncy
        u2 = np.full(nc, np.inf)
        start = np.zeros(nc + 1, dtype=np.int64)
        none = np.empty(0)
        args = (pts, self.x0, self.y0, g, self.ncx, self.ncy, reach)
        _near_cells_compiled(*args, u2, none, start, none, none, 0)
        t2 = np.square(np.minimum(self.bound, np.sqrt(u2)) + margin)
        _near_cells_compiled(*args, u2, t2, start, none, none, 1)
        start = np.cumsum(start)
        self.cx, self.cy = np.empty(int(start[-1])), np.empty(int(start[-1]))
        _near_cells_compiled(*args, u2, t2, start.copy(), self.cx, self.cy, 2)
        self.start = start

    def nearest_distance(self, q: np.ndarray, bound: float) -> np.ndarray:
        """(N,) distance from each of ``q`` (N, 2) to the nearest point, inf where none is nearer than
        ``bound`` (<= the bound the cells were built for)."""
        if not bound <= self.bound:
            raise ValueError(f"bound {bound} exceeds the cells' bound {self.bound}")
        out = np.empty(len(q))
        _near_cells_query_compiled(np.ascontiguousarray(q, dtype=float), self.x0, self.y0, self.g, self.ncx,
                                   self.ncy, self.start, self.cx, self.cy, float(bound) ** 2, out)
        return out


def build_likelihood_field(target: np.ndarray, params: MatchParams, margin_m: float) -> LikelihoodField:
    """The likelihood field of ``target`` (N, 2) on a lattice of ``params.cell_size_m`` cells covering
    the points plus ``margin_m`` (and the field's own reach) of border."""
    c = params.cell_size_m
    reach = margin_m + 4.0 * params.field_sigma_m + 2.0 * c
    lo = np.floor((target.min(axis=0) - reach) / c) * c
    hi = target.max(axis=0) + reach
    nx, ny = (np.ceil((hi - lo) / c).astype(np.int64) + 1)
    # Distance from every cell centre to the nearest target point (continuous, so the target is not
    # quantised to the lattice; beyond 4 sigma the likelihood is the floor to 3 significant digits).
    cx = lo[0] + (np.arange(nx) + 0.5) * c
    cy = lo[1] + (np.arange(ny) + 0.5) * c
    cutoff = 4.0 * params.field_sigma_m
    floor = params.field_floor
    if _distance_grid_sq_compiled is not None:
        # only the cells within the cutoff of a point: a box of them about each point; the same distances
        # as the KD-tree's, and the log-likelihood evaluated only where one is below the cutoff (the rest
        # of the table, most of it, is the same expression of the cutoff: numpy's float64 exp and log give
        # an element the same bits wherever it sits in an array; checked against the full table in
        # tests/test_likelihood_kernels.py)
        tree = _LazyTree(target)
        d2 = np.full((ny, nx), np.inf)
        _distance_grid_sq_compiled(np.ascontiguousarray(target, dtype=float), cx, cy, float(lo[0]), float(lo[1]),
                                   c, int(np.ceil(cutoff / c)) + 1, d2)
        near = np.flatnonzero(d2 < np.inf)
        r = np.sqrt(d2.reshape(-1)[near])
        inside = r < cutoff
        logl = np.full((ny, nx), field_logl(np.array([cutoff]), floor, params.field_sigma_m)[0])
        logl.reshape(-1)[near[inside]] = field_logl(r[inside], floor, params.field_sigma_m)
    else:
        tree = cKDTree(target)
        centres = np.stack(np.meshgrid(cx, cy, indexing="xy"), axis=-1).reshape(-1, 2)
        d, _ = tree.query(centres, k=1, distance_upper_bound=cutoff)
        d = np.minimum(d, cutoff).reshape(ny, nx)
        logl = field_logl(d, floor, params.field_sigma_m)
    dl = params.inlier_distance_m
    inlier = float(np.log(floor + (1.0 - floor) * np.exp(-0.5 * (dl / params.field_sigma_m) ** 2)))
    support = float(np.log(floor + (1.0 - floor) * np.exp(-8.0)))
    # Each cell's candidates for the nearest target point within the cutoff (the KD-tree's distances).
    buckets = NearestCells(target, cutoff) if _near_cells_compiled is not None else None
    return LikelihoodField(lo, c, logl, float(np.log(floor)), inlier, tree, params.field_sigma_m, floor,
                           support + 1e-9, buckets)


def mean_score(values: np.ndarray, w: np.ndarray, field: LikelihoodField, min_support_fraction: float,
               all_points: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Mean log-likelihood over the *supported* source points (those with a target point within
    4 sigma) and the supported weight fraction; -inf where the fraction is below ``min_support_fraction``.

    ``values`` (..., N). Why a mean over supported points rather than a sum over all: a sum grows with
    the overlap, so along a featureless corridor it drags every match towards where the other submap
    has more wall (backwards, for a robot driving on); a mean over the points that have a partner is
    flat along the corridor and still falls when points move off a wall sideways (they keep a partner
    within 4 sigma but score lower), which is the anisotropy the factor should carry.
    """
    sup = values > field.support_logl
    if all_points:
        # The plain weighted mean log-likelihood of every source point (an unsupported point scores the
        # floor): the standard likelihood-field score, right when both sides are cropped to their common
        # known area (the graph back-end does); the support fraction is still returned.
        total = max(float(np.sum(w)), 1e-12)
        return (values @ w) / total, (sup.astype(float) @ w) / total
    cnt = sup.astype(float) @ w
    num = np.where(sup, values, 0.0) @ w
    total = max(float(np.sum(w)), 1e-12)
    frac = cnt / total
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(frac >= min_support_fraction, num / np.maximum(cnt, 1e-12), -np.inf)
    return mean, frac


def mean_only(values: np.ndarray, w: np.ndarray, field: LikelihoodField, min_support_fraction: float,
              all_points: bool = False, total: Optional[float] = None) -> np.ndarray:
    """``mean_score(...)[0]``, the same numbers, for the searches that discard the support fraction:
    with ``all_points`` the plain mean needs neither the support mask nor its second product with ``w``
    (half the work of a lattice's scoring). ``total``: ``max(sum(w), 1e-12)`` if the caller has it."""
    if all_points:
        if total is None:
            total = max(float(np.sum(w)), 1e-12)
        return (values @ w) / total
    return mean_score(values, w, field, min_support_fraction, all_points)[0]


def inlier_fraction(field: LikelihoodField, src: np.ndarray, w: np.ndarray, pose: np.ndarray) -> float:
    v = field.lookup(transform_points(pose, src))
    return float(np.sum(w * (v >= field.inlier_logl)) / max(np.sum(w), 1e-12))


def surface_covariance(field: LikelihoodField, src: np.ndarray, w: np.ndarray, pose: np.ndarray,
                       params: MatchParams) -> tuple[np.ndarray, int, bool]:
    """Covariance (3, 3) over (x, y, yaw) in the target frame of the match at ``pose``, the number of
    translational directions (0, 1 or 2) that the surface constrains, and whether it constrains the yaw.

    The surface is sampled on a lattice of +-covariance_half_width_cells cells and
    +-covariance_half_width_yaw_steps yaw steps about ``pose``.
    """
    c = params.cell_size_m
    kx = params.covariance_half_width_cells
    ky = params.covariance_half_width_yaw_steps
    dxy = np.arange(-kx, kx + 1) * c
    dyaw = np.arange(-ky, ky + 1) * params.yaw_step_rad
    # Score every lattice pose; translations are applied after rotation, so rotate once per yaw.
    scores = np.empty((len(dyaw), len(dxy), len(dxy)))
    total = max(float(np.sum(w)), 1e-12)
    gx, gy = np.meshgrid(dxy, dxy, indexing="ij")     # [a, b] -> (dx = dxy[a], dy = dxy[b])
    if _bilinear_surface_compiled is not None:
        grid_t = np.ascontiguousarray(field.logl.T)
        ox, oy = float(field.origin_xy[0]), float(field.origin_xy[1])
        surf = np.empty((len(dxy), len(dxy), len(src)))
    for k, dth in enumerate(dyaw):
        q = transform_points(np.array([pose[0], pose[1], pose[2] + dth]), src)
        if _bilinear_surface_compiled is not None:
            # every (dx, dy) of this yaw in one call; each dx's (len(dxy), N) block scored as before, from
            # a fresh copy (the product with w sees the same array as the per-dx lookups gave it)
            _bilinear_surface_compiled(grid_t, np.ascontiguousarray(q), dxy, dxy, ox, oy,
                                       float(field.cell_size_m), float(field.floor_logl), surf)
            for a in range(len(dxy)):
                scores[k, a, :] = mean_only(surf[a].copy(), w, field, params.min_support_fraction,
                                            params.score_all_points, total)
            continue
        for a, dx in enumerate(dxy):
            # (len(dxy), N) lookups for one dx and all dy: bilinear so that the surface is smooth
            # below one cell (the pose itself is sub-cell after refinement).
            if _bilinear_shifted_compiled is not None:
                v = np.empty((len(dxy), len(q)))
                _bilinear_shifted_compiled(field.logl, np.ascontiguousarray(q), float(dx), dxy,
                                           float(field.origin_xy[0]), float(field.origin_xy[1]),
                                           float(field.cell_size_m), float(field.floor_logl), v)
            else:
                pts = np.repeat(q[None, :, :], len(dxy), axis=0)
                pts[:, :, 0] += dx
                pts[:, :, 1] += dxy[:, None]
                v = field.lookup_bilinear(pts.reshape(-1, 2)).reshape(len(dxy), -1)
            scores[k, a, :] = mean_only(v, w, field, params.min_support_fraction, params.score_all_points, total)
    # The mean times the total weight is on the scale of a summed log-likelihood: the temperature keeps
    # its meaning (1 = independent points).
    s = params.score_temperature * float(np.sum(w)) * (scores - scores.max())
    p = np.exp(s)
    p /= p.sum()
    offs = np.stack([np.broadcast_to(gx[None], p.shape), np.broadcast_to(gy[None], p.shape),
                     np.broadcast_to(dyaw[:, None, None], p.shape)], axis=-1).reshape(-1, 3)
    pw = p.reshape(-1)
    mean = pw @ offs
    d = offs - mean
    cov = (d * pw[:, None]).T @ d
    # Quantisation floor: the lattice cannot resolve below a cell / a yaw step (uniform: step^2 / 12).
    cov += np.diag([c * c / 12.0, c * c / 12.0, params.yaw_step_rad ** 2 / 12.0])
    # Unconstrained directions: compare each translational eigen-variance with the variance of a
    # uniform distribution over the window, (2 k c)^2 / 12.
    uniform_xy = (2 * kx * c) ** 2 / 12.0
    uniform_yaw = (2 * ky * params.yaw_step_rad) ** 2 / 12.0
    evals, evecs = np.linalg.eigh(cov[:2, :2])
    constrained = 0
    for i in range(2):
        if evals[i] >= params.unconstrained_ratio * uniform_xy:
            evals[i] = params.unconstrained_sigma_m ** 2
        else:
            constrained += 1
    txy = (evecs * evals) @ evecs.T
    out = cov.copy()
    if constrained < 2:
        # Drop the translation-yaw coupling along an unconstrained direction (it was measured on a
        # window too small to see it) by keeping only the coupling of the constrained directions.
        proj = np.zeros((2, 2))
        for i in range(2):
            if evals[i] != params.unconstrained_sigma_m ** 2:
                proj += np.outer(evecs[:, i], evecs[:, i])
        out[:2, 2] = proj @ cov[:2, 2]
        out[2, :2] = out[:2, 2]
    out[:2, :2] = txy
    yaw_constrained = bool(cov[2, 2] < params.unconstrained_ratio * uniform_yaw)
    if not yaw_constrained:
        out[2, 2] = params.unconstrained_sigma_rad ** 2
        out[:2, 2] = 0.0
        out[2, :2] = 0.0
    # Make sure the result is positive definite (coupling terms measured on a coarse lattice).
    ev = np.linalg.eigvalsh(out)
    if ev.min() <= 0:
        out += np.eye(3) * (1e-9 - ev.min())
    return out, constrained, yaw_constrained
