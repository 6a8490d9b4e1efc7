"""Fusion of sonar readings into log-odds grids: the one entry point every map goes through.

``fuse_readings`` is pure (arrays in, arrays out): the summed log-odds increments of a batch of readings
under the thesis' inverse sonar model (``sonar_model``), on a dense block of the global lattice that just
covers the cells that received an increment. It gives what ``model_cells`` followed by a sum per cell
gives (the numpy model; the increments agree to a few ulp), at the speed of compiled code:

    logodds, (i0, j0) = fuse_readings(sensor_poses_world, ranges_m, beta, R, cell_size_m, params)

Keyword arguments carry what the callers differ in: ``free_only`` (N,) bool drops the region-1
(occupied) cells of those readings; ``free_weight`` multiplies the negative (free) increments;
``layer`` (N,) int + ``n_layers`` sum the readings into separate grids on one common block (the thesis
back-end's one short-term map per candidate heading); ``clamp=(lo, hi)`` clips the sums; ``dtype`` of
the result (sums are formed in float64, then cast); ``pad_cells`` zero cells around the block.

``fuse_into_grid`` drives it over a whole log into an ``OccupancyGrid`` with the clamp after each chunk
of readings (the final map of every back-end); ``GridBlocks`` is that per-chunk step.

Means: the kernel is compiled with numba (a PyPI wheel: nothing is compiled at install time; the machine
code is cached next to this file, so only the first call after an install or an edit pays the
compilation, ~10-30 s). Why numba: the model is a few dozen arithmetic operations per cell that LLVM
vectorises once the cells are enumerated as one flat loop, with no build step for users (a C++
extension would need a compiler at install time or per-platform wheels); precomputed beam templates
cannot reproduce the model to 1e-6 (a cone's cells depend on the sensor's sub-cell position and yaw), nor
keep the thresholded maps: even with 1/256-cell and 0.005 deg bins (terabytes of templates) some cells at
the cones' edges change (``benchmarks/bench_fusion.py`` prints the comparison).
``backend="numpy"`` (or $SONARSLAM_FUSION=numpy, or numba missing) runs the numpy model instead: same
results, 30-50x slower. See ``_fusion_numba`` for how cells are enumerated and evaluated, and
docs/experiments.md for where the time goes. The work buffers
(a float64 block for the readings walked along rows and its transpose for those walked along columns) are
kept per thread between calls and re-zeroed by the pass that sums them into the result (``_scratch``).
"""
from __future__ import annotations

import os
import threading
from typing import Optional

import numpy as np

from .sonar_model import SonarModelParams, cone_bounding_boxes, model_cells, prepare_readings

_KERNEL = None
_BOXES = None
_COMBINE = None
_KERNEL_ERROR: Optional[str] = None
_LAST_STATS: dict = {}          # the last compiled call's cell counts (for the benchmark)


def _kernel():
    """The compiled kernel, or None (numba not installed, or SONARSLAM_FUSION=numpy)."""
    global _KERNEL, _KERNEL_ERROR, _BOXES, _COMBINE
    if _KERNEL is None and _KERNEL_ERROR is None:
        if os.environ.get("SONARSLAM_FUSION", "").lower() == "numpy":
            _KERNEL_ERROR = "SONARSLAM_FUSION=numpy"
        else:
            try:
                from ._fusion_numba import combine_block, cone_boxes, fuse_kernel, fuse_kernel_parallel
                _KERNEL = (fuse_kernel, fuse_kernel_parallel)
                _BOXES = cone_boxes
                _COMBINE = combine_block
            except ImportError as e:          # numba absent on this platform
                _KERNEL_ERROR = str(e)
    return _KERNEL


_SCRATCH = threading.local()     # per thread: reusable zeroed work buffers of the compiled kernel
_SCRATCH_MAX_CELLS = 1 << 22     # larger blocks get fresh buffers each call (kept: at most 2 x 32 MiB)


def _scratch(L: int, ny: int, nx: int):
    """Two all-zero float64 work buffers, (L, ny, nx) and (L, nx, ny). Kept per thread between calls:
    a fresh np.zeros of a few MiB costs its page faults on every call (~2 ms of 55 on the corridor log);
    ``combine_block`` sets every cell it reads back to zero and no other cell is changed."""
    n = L * ny * nx
    if n > _SCRATCH_MAX_CELLS:
        return np.zeros((L, ny, nx)), np.zeros((L, nx, ny))
    flat = getattr(_SCRATCH, "flat", None)
    if flat is None or len(flat) < 2 * n:
        flat = np.zeros(max(2 * n, 1 << 16))
    _SCRATCH.flat = None                 # taken (a re-entrant call gets its own)
    _SCRATCH.taken = flat
    return flat[:n].reshape(L, ny, nx), flat[n:2 * n].reshape(L, nx, ny)


def _release(buf, bufT) -> None:
    """Give the (now all-zero again) work buffers back for the next call on this thread."""
    flat = getattr(_SCRATCH, "taken", None)
    if flat is not None and buf.base is flat:
        _SCRATCH.flat, _SCRATCH.taken = flat, None


def fusion_backend() -> str:
    """'numba' if the compiled kernel is in use, else 'numpy'."""
    return "numba" if _kernel() is not None else "numpy"


def _threads(threads: Optional[int]) -> int:
    if threads is not None:
        if int(threads) < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        return int(threads)
    env = os.environ.get("SONARSLAM_FUSION_THREADS")
    return max(1, int(env)) if env else 1


def _empty(n_layers: int, dtype, layered: bool, pad: int):
    shape = (n_layers, 2 * pad, 2 * pad) if layered else (2 * pad, 2 * pad)
    return np.zeros(shape, dtype=dtype), (-pad, -pad)


def _row_bands(i_min, j_min, i_max, j_max, oj0: int, ny: int, T: int) -> np.ndarray:
    """(T + 1,) global row bounds splitting rows oj0 .. oj0 + ny - 1 into T bands of about equal work
    (each reading's box spread over its rows)."""
    if T == 1 or ny < 2 * T:
        return np.array([oj0, oj0 + ny], dtype=np.int64)
    cells = (i_max - i_min + 1).astype(float)
    d = np.zeros(ny + 1)
    np.add.at(d, j_min - oj0, cells)
    np.add.at(d, j_max - oj0 + 1, -cells)
    cum = np.cumsum(np.cumsum(d)[:ny])
    cuts = np.searchsorted(cum, cum[-1] * np.arange(1, T) / T, side="right")
    return np.concatenate(([oj0], oj0 + np.maximum.accumulate(cuts), [oj0 + ny])).astype(np.int64)


def fuse_readings(sensor_poses_world: np.ndarray, ranges_m: np.ndarray, beam_half_angle_rad, max_range_m,
                  cell_size_m: float, params: Optional[SonarModelParams] = None, *,
                  free_only: Optional[np.ndarray] = None, free_weight: float = 1.0,
                  layer: Optional[np.ndarray] = None, n_layers: Optional[int] = None,
                  clamp: Optional[tuple[float, float]] = None, dtype=np.float64, pad_cells: int = 0,
                  threads: Optional[int] = None, backend: Optional[str] = None
                  ) -> tuple[np.ndarray, tuple[int, int]]:
    """Summed log-odds of a batch of readings: ``(logodds, (i0, j0))``.

    sensor_poses_world (N, 3) [x m, y m, yaw rad]; ranges_m (N,) [m], NaN = no echo; beam_half_angle_rad
    and max_range_m (R): scalars or (N,); as ``inverse_sonar_model``. ``logodds`` is (ny, nx) (or
    (n_layers, ny, nx) if ``layer`` is given), row = y, element [0, 0] (of every layer) at global cell
    (i0, j0); it spans the bounding box of the cells that received a non-zero increment (in any layer)
    plus ``pad_cells`` on each side, and is (0, 0)-sized (plus padding) if none did. Each cell's sum is
    taken in reading order from 0, then ``clamp`` (lo, hi) applied if given, then cast to ``dtype``.

    free_only (N,) bool: those readings contribute their free cells only (region 1 dropped).
    free_weight: factor on every negative increment (1: the model as it is).
    threads: compiled kernel's threads (default 1, or $SONARSLAM_FUSION_THREADS); the result does not
    depend on it. threads > 1 starts numba's thread pool (GNU OpenMP here, which a later fork of the
    process must not inherit: the evaluation suite forks), so the default stays 1. backend: None (numba if available), "numba" or "numpy".
    """
    p = params if params is not None else SonarModelParams()
    poses, s, beta, R, c, w, echo, reach = prepare_readings(sensor_poses_world, ranges_m, beam_half_angle_rad,
                                                    max_range_m, cell_size_m, p)
    n = len(poses)
    layered = layer is not None
    if layered:
        layer = np.asarray(layer, dtype=np.int64).ravel()
        if layer.shape != (n,):
            raise ValueError(f"fuse_readings: layer has shape {layer.shape}, must be ({n},)")
        L = int(n_layers) if n_layers is not None else (int(layer.max()) + 1 if n else 1)
        if n and (layer.min() < 0 or layer.max() >= L):
            raise ValueError(f"fuse_readings: layer values must be in [0, {L})")
    else:
        L = 1
        layer = np.zeros(n, dtype=np.int64)
    fo = np.zeros(n, dtype=bool) if free_only is None else np.asarray(free_only, dtype=bool).ravel()
    if fo.shape != (n,):
        raise ValueError(f"fuse_readings: free_only has shape {fo.shape}, must be ({n},)")
    pad = int(pad_cells)
    if pad < 0:
        raise ValueError(f"pad_cells must be >= 0, got {pad_cells}")
    if backend not in (None, "numba", "numpy"):
        raise ValueError(f"backend must be None, 'numba' or 'numpy', got {backend!r}")
    kern = _kernel() if backend != "numpy" else None
    if backend == "numba" and kern is None:
        raise RuntimeError(f"fuse_readings: the numba kernel is unavailable ({_KERNEL_ERROR})")

    use = np.isfinite(reach)
    if not use.any():
        return _empty(L, dtype, layered, pad)
    idx = np.flatnonzero(use)
    if kern is None:
        i_min, j_min, i_max, j_max = cone_bounding_boxes(poses[idx], reach[idx], beta[idx], c)
    else:
        (i_min, j_min, i_max, j_max), trig = _BOXES(poses[idx, 0].copy(), poses[idx, 1].copy(),
                                                    poses[idx, 2].copy(), reach[idx], beta[idx], c)
    keep = (i_max >= i_min) & (j_max >= j_min)
    idx, i_min, j_min, i_max, j_max = idx[keep], i_min[keep], j_min[keep], i_max[keep], j_max[keep]
    if kern is not None and not keep.all():
        trig = np.ascontiguousarray(trig[:, keep])
    if len(idx) == 0:
        return _empty(L, dtype, layered, pad)

    if kern is None:
        # numpy: the reference model, summed per cell with bincount (in increment = reading order)
        k, ci, cj, dl = model_cells(poses[idx], s[idx], beta[idx], R[idx], c, p)
        rid = idx[k]
        m = ~(fo[rid] & (dl > 0))
        rid, ci, cj, dl = rid[m], ci[m], cj[m], dl[m]
        if free_weight != 1.0:
            dl = np.where(dl < 0, free_weight * dl, dl)
        if len(ci) == 0:
            return _empty(L, dtype, layered, pad)
        ti0, tj0 = int(ci.min()), int(cj.min())
        nx, ny = int(ci.max()) - ti0 + 1, int(cj.max()) - tj0 + 1
        acc = np.bincount((layer[rid] * ny + (cj - tj0)) * nx + (ci - ti0), weights=dl,
                          minlength=L * ny * nx).reshape(L, ny, nx)
    else:
        oi0, oj0 = int(i_min.min()), int(j_min.min())
        bnx, bny = int(i_max.max()) - oi0 + 1, int(j_max.max()) - oj0 + 1
        band = _row_bands(i_min, j_min, i_max, j_max, oj0, bny, _threads(threads))
        kern_t = kern[1] if len(band) > 2 else kern[0]      # one band: never start numba's thread pool
        fw = float(free_weight)
        combine = _COMBINE

        def run(weight):
            buf, bufT = _scratch(L, bny, bnx)
            tb = kern_t(poses[idx, 0].copy(), poses[idx, 1].copy(), poses[idx, 2].copy(), trig, s[idx], beta[idx],
                        R[idx], reach[idx], echo[idx], fo[idx], layer[idx], i_min, j_min, i_max, j_max,
                        c, w, float(p.max_occupied), float(p.probability_floor), weight, buf, bufT, oi0, oj0, band)
            _LAST_STATS.update(cells_evaluated=int(tb[:, 4].sum()), cells_exact=int(tb[:, 5].sum()))
            return buf, bufT, (int(tb[:, 0].min()), int(tb[:, 1].min()), int(tb[:, 2].max()), int(tb[:, 3].max()))

        # free_weight 0: the free cells still count as touched (the numpy path adds their zeros), so the
        # block comes from an unweighted pass
        buf, bufT, (ti0, tj0, ti1, tj1) = run(fw if fw != 0.0 else 1.0)
        if ti0 > ti1:
            _release(buf, bufT)
            return _empty(L, dtype, layered, pad)
        if fw == 0.0:
            combine(buf, bufT, ti0 - oi0, tj0 - oj0, 0.0, 0.0, False,
                    np.empty((L, tj1 - tj0 + 1, ti1 - ti0 + 1)))          # back to zero
            buf, bufT, _ = run(0.0)
        # the readings walked along rows and those walked along columns, each summed in reading order,
        # added, clamped and cast in one pass into the padded result
        res = np.zeros((L, tj1 - tj0 + 1 + 2 * pad, ti1 - ti0 + 1 + 2 * pad), dtype=dtype)
        lo, hi = (float(clamp[0]), float(clamp[1])) if clamp is not None else (0.0, 0.0)
        combine(buf, bufT, ti0 - oi0, tj0 - oj0, lo, hi, clamp is not None,
                res[:, pad:res.shape[1] - pad, pad:res.shape[2] - pad])
        _release(buf, bufT)
        return (res if layered else res[0]), (ti0 - pad, tj0 - pad)
    if clamp is not None:
        acc = np.clip(acc, float(clamp[0]), float(clamp[1]))
    if pad:
        acc = np.pad(acc, ((0, 0), (pad, pad), (pad, pad)))
    out = np.ascontiguousarray(acc, dtype=dtype)
    return (out if layered else out[0]), (ti0 - pad, tj0 - pad)


def fuse_into_grid(grid, sensor_poses_world: np.ndarray, ranges_m: np.ndarray, beam_half_angle_rad,
                   max_range_m, params: Optional[SonarModelParams] = None, chunk_readings: int = 4096,
                   threads: Optional[int] = None, backend: Optional[str] = None, progress=None) -> None:
    """Fuse readings into ``grid`` (an ``OccupancyGrid``) in order, ``chunk_readings`` at a time: each
    chunk's sums are added and the grid clamped after it (``OccupancyGrid.add`` of that chunk's
    increments: the same grid growth, the same clamp order). ``progress(done, total)`` after each chunk."""
    poses = np.asarray(sensor_poses_world, dtype=float).reshape(-1, 3)
    s = np.asarray(ranges_m, dtype=float).ravel()
    n = len(poses)
    beta = np.broadcast_to(np.asarray(beam_half_angle_rad, dtype=float), (n,))
    R = np.broadcast_to(np.asarray(max_range_m, dtype=float), (n,))
    if int(chunk_readings) < 1:
        raise ValueError(f"chunk_readings must be >= 1, got {chunk_readings}")
    step = int(chunk_readings)
    pending = GridBlocks(grid)
    for a in range(0, n, step):
        sl = slice(a, a + step)
        pending.add(*fuse_readings(poses[sl], s[sl], beta[sl], R[sl], grid.cell_size_m, params,
                                   threads=threads, backend=backend))
        if progress is not None:
            progress(min(a + step, n), n)
    pending.flush()


class GridBlocks:
    """Chunks' sums on their way into an ``OccupancyGrid``: ``add(block, (i0, j0))`` of each chunk in order,
    then ``flush()``. The grid ends exactly as after ``grid.add_window`` of each block in turn (the same
    growth, the clamp after each block), but grows in one reallocation per ``max_cells`` of pending
    blocks instead of at every block that reaches past it."""

    def __init__(self, grid, max_cells: int = 1 << 23) -> None:
        self.grid, self.max_cells = grid, int(max_cells)
        self.blocks: list = []
        self.cells = 0

    def add(self, block: np.ndarray, offset: tuple[int, int]) -> None:
        if block.size:
            self.blocks.append((int(offset[0]), int(offset[1]), block))
            self.cells += block.size
            if self.cells >= self.max_cells:
                self.flush()

    def flush(self) -> None:
        g = self.grid
        g.ensure_all([(i0, j0, i0 + b.shape[1] - 1, j0 + b.shape[0] - 1) for i0, j0, b in self.blocks])
        for i0, j0, b in self.blocks:
            g.add_window(i0, j0, b)
        self.blocks, self.cells = [], 0
