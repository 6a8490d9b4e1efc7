"""`sonarslam demo`: simulate a scenario, map it with every back-end, evaluate, tabulate.

It lives in the command-line layer because it is the one place that needs the simulator (evaluation)
and the pipeline together."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Optional

from sonarslam.evaluation.evaluate import evaluate_arrays
from sonarslam.pipeline.backends import BACKENDS
from sonarslam.pipeline.backends.base import ProgressFn, progress_or_null
from sonarslam.pipeline.config import Config, apply_overrides
from sonarslam.pipeline.mcap_io import read_recording, write_recording
from sonarslam.pipeline.outputs import atomic_write_text, write_json
from sonarslam.pipeline.run import map_recording, write_outputs


def run_demo(out_dir: str | Path, scenario: str = "thesis-hallway", seed: int = 0,
             backends: Optional[list[str]] = None, config: Optional[Config] = None,
             progress: Optional[ProgressFn] = None, **sim_overrides: Any) -> list[dict[str, Any]]:
    """Simulate ``scenario``, map it with each back-end (default: all), score each against the truth.

    Writes OUT_DIR/run.mcap, one output folder per back-end (with metrics.json), results.json and
    results.md; returns one row per back-end (ATE, RPE 1 m, map F1, time)."""
    from sonarslam.evaluation.sim import simulate
    out = Path(out_dir)
    prog = progress_or_null(progress)
    names = backends or list(BACKENDS)
    prog(0, len(names) + 1, f"simulating {scenario}")
    rec = simulate(scenario, seed=seed, **sim_overrides)
    write_recording(rec, out / "run.mcap")
    rec = read_recording(out / "run.mcap")     # map exactly what a user would map from the file
    rows = []
    for k, name in enumerate(names, 1):
        prog(k, len(names) + 1, f"mapping with {name}")
        cfg = apply_overrides(config or Config(), {"backend": name})
        t0 = time.perf_counter()
        result = map_recording(rec, cfg)
        elapsed = time.perf_counter() - t0
        write_outputs(out / name, rec, result, cfg)
        g = result.grid
        m = evaluate_arrays(rec, result.t, result.poses, g.thresholded(cfg.grid.occupied_prob, cfg.grid.free_prob),
                            g.offset, cfg.grid.cell_size_m, g.probability())
        m["truth"] = str(out / "run.mcap")
        write_json(out / name / "metrics.json", m)
        rows.append({"backend": name, "ate_rmse_m": m["ate_rmse_m"], "rpe_1m_trans_m": m["rpe_1m"]["trans_rmse_m"],
                     "f1": m.get("f1"), "time_s": elapsed, "readings": rec.n_readings})
    prog(len(names) + 1, len(names) + 1, "done")
    write_json(out / "results.json", {"scenario": scenario, "seed": seed, "rows": rows})
    lines = ["| backend | ATE RMSE [m] | RPE 1 m [m] | map F1 | time [s] |", "|---|---|---|---|---|"]
    for r in rows:
        f1 = "-" if r["f1"] is None else f"{r['f1']:.3f}"
        lines.append(f"| {r['backend']} | {r['ate_rmse_m']:.3f} | {r['rpe_1m_trans_m']:.3f} | {f1} | {r['time_s']:.1f} |")
    atomic_write_text(out / "results.md", "\n".join(lines) + "\n")
    return rows
