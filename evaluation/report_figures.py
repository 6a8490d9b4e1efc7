"""The figures of a suite report (``evaluation.report``): per log, the back-ends' maps side by side,
the trajectories over the ground truth, and the error over distance travelled. PNG bytes, rendered with
matplotlib's Agg canvas (no pyplot global state); each back-end keeps its colour in every figure.
"""
from __future__ import annotations

import io
import math
from typing import Optional

import numpy as np

from sonarslam.pipeline.run import output_grid

from .suite import LogResult, SuiteResult

# Tableau colours, one per back-end in suite order (colour-blind friendly enough and stable across logs).
COLOURS = ("#4e79a7", "#f28e2b", "#59a14f", "#e15759", "#b07aa1", "#76b7b2", "#edc948", "#9c755f")
DPI = 100


def _figure(w_in: float, h_in: float):
    from matplotlib.figure import Figure     # Agg canvas, no pyplot global state
    return Figure(figsize=(w_in, h_in), dpi=DPI, layout="constrained")


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return buf.getvalue()


FIXED_COLOURS = {"odometry": COLOURS[0], "thesis": COLOURS[1], "graph": COLOURS[2]}   # same in every report


def colour(result: SuiteResult, backend: str) -> str:
    if backend in FIXED_COLOURS:
        return FIXED_COLOURS[backend]
    b = [x for x in result.suite.backends if x not in FIXED_COLOURS]
    return COLOURS[(3 + b.index(backend)) % len(COLOURS)] if backend in b else "#333333"


def _grid_extent(grid) -> tuple[float, float, float, float]:
    c = grid.cell_size_m
    ny, nx = grid.logodds.shape
    x0, y0 = grid.origin_xy
    return float(x0), float(x0 + nx * c), float(y0), float(y0 + ny * c)


def _known_extent(grid) -> tuple[float, float, float, float]:
    """World extent of the cells the grid knows (the whole array if none)."""
    k = grid.known()
    if not k.any():
        return _grid_extent(grid)
    rows, cols = np.flatnonzero(k.any(axis=1)), np.flatnonzero(k.any(axis=0))
    c = grid.cell_size_m
    x0, y0 = grid.origin_xy
    return (float(x0 + cols[0] * c), float(x0 + (cols[-1] + 1) * c),
            float(y0 + rows[0] * c), float(y0 + (rows[-1] + 1) * c))


def _map_rgb(grid, max_px: int = 900) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """RGB image (origin lower) and its extent: white free, black occupied, shades between; unknown a light
    blue-grey. A grid wider than ``max_px`` cells is reduced by blocks keeping the darkest known cell of
    each block, so one-cell walls survive the downscaling (plain resampling would erase them)."""
    grid = output_grid(grid)             # the known cells, not the growth slack of the array
    g = np.round(255.0 * (1.0 - grid.probability())).astype(np.uint8)   # uint8: a 3000^2 grid stays small
    known = grid.known()
    k = max(1, int(math.ceil(max(g.shape) / max_px)))
    ext = _grid_extent(grid)
    if k > 1:
        ny, nx = (g.shape[0] + k - 1) // k * k, (g.shape[1] + k - 1) // k * k
        gp = np.full((ny, nx), 255, dtype=np.uint8)
        kp = np.zeros((ny, nx), dtype=bool)
        gp[:g.shape[0], :g.shape[1]] = np.where(known, g, 255)
        kp[:g.shape[0], :g.shape[1]] = known
        g = gp.reshape(ny // k, k, nx // k, k).min(axis=(1, 3))
        known = kp.reshape(ny // k, k, nx // k, k).any(axis=(1, 3))
        c = grid.cell_size_m
        ext = (ext[0], ext[0] + nx * c, ext[2], ext[2] + ny * c)
    img = np.repeat(g[:, :, None], 3, axis=2)
    img[~known] = (219, 224, 232)
    return img, ext


def maps_figure(result: SuiteResult, lg: LogResult) -> Optional[bytes]:
    runs = [r for r in lg.runs if r.status == "ok" and r.grid is not None and not r.grid.empty]
    if not runs:
        return None
    ext = np.array([_known_extent(r.grid) for r in runs])
    # the maps' own extent (the true walls are drawn where the maps are, not the whole world)
    x0, x1, y0, y1 = ext[:, 0].min(), ext[:, 1].max(), ext[:, 2].min(), ext[:, 3].max()
    pad = 0.02 * max(x1 - x0, y1 - y0)
    x0, x1, y0, y1 = x0 - pad, x1 + pad, y0 - pad, y1 + pad
    aspect = (y1 - y0) / max(x1 - x0, 1e-9)
    n = len(runs)
    panel_w = 4.6 if n <= 3 else 3.6
    fig = _figure(panel_w * n, min(max(panel_w * aspect + 0.6, 2.5), 9.0))
    axes = fig.subplots(1, n, sharex=True, sharey=True, squeeze=False)[0]
    for ax, r in zip(axes, runs):
        img, img_ext = _map_rgb(r.grid)
        ax.imshow(img, origin="lower", extent=img_ext, interpolation="nearest")
        if lg.world_segments is not None:
            for xa, ya, xb, yb in lg.world_segments:
                ax.plot([xa, xb], [ya, yb], color="#e15759", lw=0.6, alpha=0.55)
        ax.plot(r.poses[:, 0], r.poses[:, 1], color=colour(result, r.backend), lw=0.9, alpha=0.9)
        ax.set_title(r.backend, fontsize=11, color=colour(result, r.backend), fontweight="bold")
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=8)
        ax.set_xlabel("x [m]", fontsize=8)
    axes[0].set_ylabel("y [m]", fontsize=8)
    return _png(fig)


def trajectories_figure(result: SuiteResult, lg: LogResult) -> Optional[bytes]:
    runs = [r for r in lg.runs if r.status == "ok" and r.poses is not None]
    if not runs:
        return None
    fig = _figure(6.4, 5.2)
    ax = fig.subplots()
    if lg.world_segments is not None:
        for xa, ya, xb, yb in lg.world_segments:
            ax.plot([xa, xb], [ya, yb], color="#bbbbbb", lw=0.7)
    if lg.truth is not None:
        ax.plot(lg.truth[1][:, 0], lg.truth[1][:, 1], color="black", lw=2.2, alpha=0.8, label="ground truth")
    for r in runs:
        ax.plot(r.poses[:, 0], r.poses[:, 1], color=colour(result, r.backend), lw=1.1, label=r.backend)
    ax.plot(*runs[0].poses[0, :2], "o", color="black", ms=4)
    pts = np.concatenate([r.poses[:, :2] for r in runs] + ([lg.truth[1][:, :2]] if lg.truth is not None else []))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.05 * max(float(np.max(hi - lo)), 1.0)
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    if lg.truth is None:
        ax.set_title("no ground-truth trajectory (odometry frame)", fontsize=9)
    return _png(fig)


def error_figure(result: SuiteResult, lg: LogResult) -> Optional[bytes]:
    runs = [r for r in lg.runs if r.status == "ok" and r.err_dist is not None and len(r.err_dist[0])]
    if not runs:
        return None
    fig = _figure(6.4, 3.6)
    ax = fig.subplots()
    relations = runs[0].err_kind.startswith("relation")
    for r in runs:
        d, e = r.err_dist
        c = colour(result, r.backend)
        if relations:
            ax.scatter(d, np.maximum(e, 1e-4), s=3, color=c, alpha=0.25, linewidths=0)
            k = max(5, len(e) // 40)        # running median over ~1/40 of the relations
            if len(e) >= k:
                med = np.array([np.median(e[i:i + k]) for i in range(0, len(e) - k + 1)])
                ax.plot(d[k // 2:k // 2 + len(med)], np.maximum(med, 1e-4), color=c, lw=1.6, label=r.backend)
            else:
                ax.plot([], [], color=c, label=r.backend)
        else:
            ax.plot(d, e, color=c, lw=1.2, label=r.backend)
    if relations:
        ax.set_yscale("log")
        ax.set_ylabel("relation error [m] (dots; line: running median)", fontsize=8)
        ax.set_xlabel("distance travelled (odometry) at the relation's first stamp [m]")
    else:
        ax.set_ylabel(runs[0].err_kind, fontsize=8)
        ax.set_xlabel("distance travelled along the ground truth [m]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return _png(fig)
