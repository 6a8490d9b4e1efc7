"""Score a mapping result against ground truth: trajectory (ATE after SE(2) alignment, RPE) and,
for simulated runs whose recording carries its world, the map against the ground-truth raster."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import numpy as np

from sonarslam.evaluation import metrics
from sonarslam.gridmap.export import load_map_server

from .outputs import read_tum, write_json
from .readers import load_recording
from .recording import Recording, RecordingError


def evaluate_arrays(truth: Recording, t: np.ndarray, poses: np.ndarray, occ: Optional[np.ndarray] = None,
                    occ_offset: Optional[tuple[int, int]] = None, cell_size_m: Optional[float] = None,
                    probability: Optional[np.ndarray] = None, tolerance_cells: int = 1) -> dict[str, Any]:
    """Metrics of a trajectory (and a thresholded map on the global lattice) against ``truth``."""
    if truth.truth_t is None:
        raise RecordingError(f"{truth.metadata.get('source', 'recording')}: has no ground truth "
                             f"(no /ground_truth topic)")
    ate = metrics.ate(t, poses, truth.truth_t, truth.truth_pose)
    rpe1 = metrics.rpe(t, poses, truth.truth_t, truth.truth_pose, delta_m=1.0)
    out: dict[str, Any] = {
        "ate_rmse_m": ate.rmse_m, "ate": ate.as_dict(),
        "rpe_1m": rpe1.as_dict(),
        "alignment": "SE(2) (rotation + translation, no scale, no reflection)",
    }
    world = truth.metadata.get("world")
    if occ is not None and world is not None:
        from sonarslam.evaluation.sim.world import World
        w = World.from_metadata(world)
        raster, r_off = w.raster(cell_size_m)
        mm = metrics.map_prf(occ, occ_offset, raster, r_off, tolerance_cells=tolerance_cells,
                             cell_size_m=cell_size_m, probability=probability)
        out["map"] = mm.as_dict()
        out["f1"] = mm.f1
    return out


def evaluate_output(out_dir: str | Path, truth_path: str | Path) -> dict[str, Any]:
    """Read OUT/trajectory.tum and OUT/map.yaml, score them against the recording, write OUT/metrics.json."""
    out = Path(out_dir)
    if not (out / "trajectory.tum").exists():
        raise RecordingError(f"{out}: no trajectory.tum (is this a folder written by `sonarslam map`?)")
    t, poses = read_tum(out / "trajectory.tum")
    truth = load_recording(truth_path)
    occ = off = cell = None
    if (out / "map.yaml").exists():
        occ, cell, origin = load_map_server(out / "map.yaml")
        off = (int(round(origin[0] / cell)), int(round(origin[1] / cell)))
    m = evaluate_arrays(truth, t, poses, occ, off, cell)
    m["truth"] = str(truth_path)
    write_json(out / "metrics.json", m)
    return m
