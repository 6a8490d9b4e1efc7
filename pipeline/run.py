"""One mapping run, top to bottom: load, map with a back-end, write the outputs.

    rec = load_recording(path, ring)             # pipeline.readers
    result = map_recording(rec, config)           # a back-end from pipeline.backends
    write_outputs(out_dir, rec, result, config)   # map.yaml/.pgm/.png, trajectory.tum, result.mcap,
                                                  # graph.g2o (graph back-end), summary.json, config.yaml

Everything is computed before the first file is written, and each file is written atomically, so a
failure leaves no half output.
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any, Optional

import numpy as np

from sonarslam.errors import user_path
from sonarslam.gridmap import export

from .backends import get_backend
from .backends.base import BackendResult, ProgressFn
from .config import Config, dump_config
from .g2o import g2o_text
from .outputs import atomic_write_bytes, atomic_write_text, json_text, tum_text
from .recording import Recording, RecordingError
from .result_mcap import write_results_mcap

MAP_MARGIN_CELLS = 2       # unknown cells kept round the known ones in map.pgm / map.png / result.mcap


class MapExtentError(RecordingError):
    """The poses and ranges of a log would grow the map beyond ``grid.max_cells``."""


def map_extent(rec: Recording, config: Config) -> tuple[float, float, float, float, float]:
    """``(x_min, y_min, x_max, y_max, cells)``: a bound on the area the map of ``rec`` can cover.

    The odometry poses' bounding box grown by the farthest any reading can reach: per sensor, its offset
    from base_link plus its longest echo that the model keeps (clipped to the sensor's and the model's
    max range) or the no-echo free range, plus the region-1 half-width and a cell. Back-ends correct the
    poses by far less than the sensor reach, so the bound holds for their maps too.
    """
    sm, c = config.sonar_model, config.grid.cell_size_m
    reach = 0.0
    for i, s in enumerate(rec.ring.sensors):
        cut = min(s.max_range_m, sm.model_max_range_m if sm.model_max_range_m is not None else math.inf)
        r = rec.range_m[rec.range_sensor == i]
        echo = r[np.isfinite(r)]
        far = float(np.max(echo[echo <= cut])) if np.any(echo <= cut) else 0.0
        if sm.no_echo_free_range_m is not None and np.any(np.isnan(r)):
            far = max(far, min(sm.no_echo_free_range_m, s.max_range_m))
        reach = max(reach, math.hypot(s.x_m, s.y_m) + far)
    reach += (sm.region1_half_width_cells + 2.0) * c
    xy = rec.odom_pose[:, :2]
    x0, y0 = float(xy[:, 0].min()) - reach, float(xy[:, 1].min()) - reach
    x1, y1 = float(xy[:, 0].max()) + reach, float(xy[:, 1].max()) + reach
    cells = (math.floor((x1 - x0) / c) + 2.0) * (math.floor((y1 - y0) / c) + 2.0) \
        if all(map(math.isfinite, (x0, y0, x1, y1))) else math.inf
    return x0, y0, x1, y1, cells


def check_map_extent(rec: Recording, config: Config) -> None:
    """Refuse, before any grid is allocated, a log whose map would exceed ``grid.max_cells``."""
    x0, y0, x1, y1, cells = map_extent(rec, config)
    limit = config.grid.max_cells
    if cells > limit:
        src = rec.metadata.get("source", "the recording")
        raise MapExtentError(
            f"{src}: the map would span {x1 - x0:.4g} x {y1 - y0:.4g} m (x {x0:.4g}..{x1:.4g}, y {y0:.4g}..{y1:.4g}: "
            f"odometry poses plus the sensors' reach) = {cells:.3g} cells of {config.grid.cell_size_m} m, more "
            f"than grid.max_cells = {limit}; check the log's odometry, or raise grid.max_cells or cell_size_m")


def map_recording(rec: Recording, config: Config, progress: Optional[ProgressFn] = None) -> BackendResult:
    """Run the configured back-end on a Recording (no files written); a map beyond ``grid.max_cells`` is
    refused first (``check_map_extent``)."""
    check_map_extent(rec, config)
    backend = get_backend(config.backend)
    if config.backend == "graph":      # an optional front-end that is not installed: say so before the run
        from sonarslam.factors.registration_icp import require_front_end
        require_front_end(config.graph.matching.front_end)
    t0 = time.perf_counter()
    result = backend(rec, config, progress)
    result.timings_s.setdefault("total", time.perf_counter() - t0)
    return result


def _reading_counts(counts: dict[str, Any]) -> dict[str, Any]:
    """Group the back-end's reading counts: used, rejected by reason, and the rest."""
    from .render import REASONS
    out = {k: v for k, v in counts.items() if k not in REASONS}
    out["rejected"] = {k: int(counts.get(k, 0)) for k in REASONS}
    return out


def summary_of(rec: Recording, result: BackendResult, config: Config) -> dict[str, Any]:
    return {
        "backend": result.backend,
        "input": {
            "source": rec.metadata.get("source"),
            "ring": rec.ring.name,
            "sensors": len(rec.ring),
            "odometry_messages": int(len(rec.odom_t)),
            "readings": int(rec.n_readings),
            "duration_s": rec.duration_s,
            "rejected_by_reader": dict(rec.rejected),
        },
        "readings": _reading_counts(result.counts),
        "timings_s": result.timings_s,
        "map": {
            "cell_size_m": config.grid.cell_size_m,
            "shape_cells": list(result.grid.logodds.shape),
            "origin_xy_m": [float(v) for v in result.grid.origin_xy],
        },
        **({"backend_details": result.extra} if result.extra else {}),
        "config": config.model_dump(mode="json"),
    }


def output_grid(grid):
    """The map as the outputs hold it: the known cells plus ``MAP_MARGIN_CELLS`` (the grid grows by half its
    size at a time, so up to a third of it can be slack); a grid with no known cell as it is."""
    return grid.cropped(MAP_MARGIN_CELLS) if grid.known().any() else grid


def write_outputs(out_dir: str | Path, rec: Recording, result: BackendResult, config: Config,
                  load_time_s: Optional[float] = None) -> dict[str, Any]:
    """Write OUT/map.yaml, map.pgm, map.png, trajectory.tum, result.mcap, [graph.g2o], summary.json, config.yaml."""
    out = Path(out_dir)
    if result.grid.empty:       # the log's fault (every range rejected), not a bug: say why, write nothing
        rej = {k: v for k, v in _reading_counts(result.counts)["rejected"].items() if v}
        raise RecordingError(f"{rec.metadata.get('source', 'the recording')}: no reading was mapped "
                             f"(of {rec.n_readings}; rejected {rej or 'none'}), so there is no map to write")
    t0 = time.perf_counter()
    grid = output_grid(result.grid)
    pgm, yaml_text = export.to_map_server(grid, "map.pgm", config.grid.occupied_prob, config.grid.free_prob)
    png = export.png_bytes(export.png_image(grid))
    tum = tum_text(result.t, result.poses)
    result.timings_s["export"] = time.perf_counter() - t0
    if load_time_s is not None:
        result.timings_s["load"] = load_time_s
    with user_path(out, "output folder"):
        out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    write_results_mcap(out / "result.mcap", rec, result.t, result.poses, grid,
                       config.grid.occupied_prob, config.grid.free_prob)
    result.timings_s["write_result_mcap"] = time.perf_counter() - t0
    if result.pose_graph is not None:
        atomic_write_text(out / "graph.g2o", g2o_text(*result.pose_graph))
    summary = summary_of(rec, result, config)
    atomic_write_bytes(out / "map.pgm", pgm)
    atomic_write_text(out / "map.yaml", yaml_text)
    atomic_write_bytes(out / "map.png", png)
    atomic_write_text(out / "trajectory.tum", tum)
    atomic_write_text(out / "config.yaml", dump_config(config))
    atomic_write_text(out / "summary.json", json_text(summary))
    return summary
