"""Score a mapping result against ground truth: trajectory (ATE after SE(2) alignment, RPE) and,
for simulated runs whose recording carries its world, the map against the ground-truth raster; and / or
against a Kuemmerle relation file: the relation error, and for graph back-end runs the per-submap yaw
error and loop precision / recall against the reference solved from the relations."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import numpy as np

from sonarslam.errors import SonarslamError
from sonarslam.gridmap.export import load_map_server
from sonarslam.pipeline.outputs import read_tum, write_json
from sonarslam.pipeline.readers import load_recording
from sonarslam.pipeline.recording import Recording, RecordingError

from .scoring import MapEstimate, score_result


def evaluate_arrays(truth: Recording, t: np.ndarray, poses: np.ndarray, occ: Optional[np.ndarray] = None,
                    occ_offset: Optional[tuple[int, int]] = None, cell_size_m: Optional[float] = None,
                    probability: Optional[np.ndarray] = None, tolerance_cells: int = 1) -> dict[str, Any]:
    """Metrics of a trajectory (and a thresholded map on the global lattice) against ``truth``, as written
    to metrics.json (``evaluation.scoring.score_result`` with RPE over 1 m; a part that cannot be scored
    raises)."""
    if truth.truth_t is None:
        raise RecordingError(f"{truth.metadata.get('source', 'recording')}: has no ground truth "
                             f"(no /ground_truth topic)")
    estimate = MapEstimate(occ, occ_offset, cell_size_m, probability) if occ is not None else None
    sc = score_result(truth, t, poses, estimate, rpe_deltas_m=(1.0,), tolerance_cells=tolerance_cells,
                      strict=True)
    out: dict[str, Any] = {
        "ate_rmse_m": sc.ate.rmse_m, "ate": sc.ate.as_dict(),
        "rpe_1m": sc.rpe[1.0].as_dict(),
        "alignment": "SE(2) (rotation + translation, no scale, no reflection)",
    }
    if sc.map is not None:
        out["map"] = sc.map.as_dict()
        out["f1"] = sc.map.f1
    return out


def evaluate_relations(t: np.ndarray, poses: np.ndarray, relations_path: str | Path,
                       summary: Optional[dict] = None, log_path: Optional[str | Path] = None,
                       source: str = "summary.json") -> dict[str, Any]:
    """Relation error (Kuemmerle) of a trajectory against a relation file and, when the run's summary holds
    the graph back-end's anchors (and loops), the per-submap yaw error (and loop precision / recall)
    against the reference solved from the same file (``evaluation.reference``). ``log_path``: the
    recording whose odometry links the reference's components and places it between relation stamps
    (without it, a straight line: on intel, half the relation stamps left out are then 11.5 deg off at the
    90th percentile, against 2.6 deg through the odometry; docs/experiments.md, 2026-12-22 midday); for a
    graph run it defaults to the recording the summary names (``input.source``), and one taken from there
    that no longer reads is reported in ``reference.odometry.error`` and the reference solved without it.
    Keys: ``relations``, and ``reference``, ``submap_yaw``, ``loops`` where they apply."""
    from .relations import load_relations, relation_errors
    rel = load_relations(relations_path)
    out: dict[str, Any] = {"relations": relation_errors(rel, t, poses).as_dict()}
    summary = summary or {}
    details = summary.get("backend_details", summary.get("backend"))   # see evaluation.loops.backend_details
    graph_run = isinstance(details, dict) and "anchor_t" in details
    log_from = "--log"
    if log_path is None and graph_run:
        log_path, log_from = _summary_source(summary), "summary.json input.source"
    if not graph_run and log_path is None:
        return out
    from .loops import score_loops, submap_yaw_errors
    from .reference import reference_summary, solve_reference
    odo, used = None, None
    if log_path is not None:
        try:
            odo, used = load_recording(log_path), {"log": str(log_path), "from": log_from}
        except SonarslamError as e:
            if log_from == "--log":
                raise
            used = {"log": None, "from": log_from, "error": str(e)}
    ref = solve_reference(rel, odo.odom_t if odo else None, odo.odom_pose if odo else None)
    out["reference"] = {**reference_summary(ref, rel), "odometry": used}
    if graph_run:
        out["submap_yaw"] = submap_yaw_errors(details, ref, source)
        if "loops" in details:
            out["loops"] = score_loops(details, ref, source=source)
    return out


def evaluate_output(out_dir: str | Path, truth_path: Optional[str | Path] = None,
                    relations_path: Optional[str | Path] = None,
                    log_path: Optional[str | Path] = None) -> dict[str, Any]:
    """Score OUT/trajectory.tum (and OUT/map.yaml) against a recording with ground truth (``truth_path``)
    and / or a relation file (``relations_path``, see ``evaluate_relations``); write OUT/metrics.json.
    ``log_path`` for a graph run defaults to the recording OUT/summary.json names (``input.source``)."""
    out = Path(out_dir)
    if truth_path is None and relations_path is None:
        raise RecordingError("evaluate needs ground truth (--truth) or a relation file (--relations), or both")
    if not out.is_dir():
        raise RecordingError(f"{out}: not a folder (give the output folder of `sonarslam map`)")
    if not (out / "trajectory.tum").exists():
        raise RecordingError(f"{out}: no trajectory.tum (is this a folder written by `sonarslam map`?)")
    t, poses = read_tum(out / "trajectory.tum")
    m: dict[str, Any] = {}
    if truth_path is not None:
        truth = load_recording(truth_path)
        occ = off = cell = None
        if (out / "map.yaml").exists():
            occ, cell, origin = load_map_server(out / "map.yaml")
            off = (int(round(origin[0] / cell)), int(round(origin[1] / cell)))
        m.update(evaluate_arrays(truth, t, poses, occ, off, cell))
        m["truth"] = str(truth_path)
    if relations_path is not None:
        summary = _read_summary(out / "summary.json")
        m.update(evaluate_relations(t, poses, relations_path, summary, log_path, str(out / "summary.json")))
    write_json(out / "metrics.json", m)
    return m


def _summary_source(summary: Optional[dict]) -> Optional[Path]:
    """The recording summary.json says the map was made from (``input.source``)."""
    inp = (summary or {}).get("input")
    src = inp.get("source") if isinstance(inp, dict) else None
    return Path(src) if isinstance(src, str) and src else None


def _read_summary(path: Path) -> Optional[dict]:
    """OUT/summary.json, or None when there is none (a trajectory alone can still be scored)."""
    import json
    if not path.exists():
        return None
    try:
        s = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise RecordingError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(s, dict):
        raise RecordingError(f"{path}: must hold a JSON object, got {type(s).__name__}")
    return s
