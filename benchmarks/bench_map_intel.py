"""Benchmark of the whole `sonarslam map` process on a real log with the graph back-end's defaults (not a test).

Runs `sonarslam map LOG --ring pioneer-front8 --backend graph` in a fresh process ``--runs`` times (default
the Freiburg intel bag, issue 12's target: everything but fusion <= 10 s, whole run <= 20 s) and prints the
median wall time of the process, the median of each stage of summary.json (``timings_s``; with
``heading.enabled: auto`` a stage's time is summed over both runs, which may run at once), the loop
search's cost per query (``graph_loop`` / ``loop_closures_tried``) and the load average before and after
each run: on a shared machine a wall time is an upper bound.

    .venv/bin/python benchmarks/bench_map_intel.py [--log BAG] [--runs 3] [--serial]

``--serial``: ``graph.heading.auto_concurrent: false`` (the two runs of ``auto`` one after the other).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
from pathlib import Path

from bench_map import timed_run          # this folder's whole-process timer (run as a script from here)

from sonarslam.evaluation.datasets import default_datasets_root

DEFAULT_LOG = default_datasets_root() / "freiburg" / "intel" / "intel.orig.bag"


def run_map(exe: str, log: Path, out: Path, config: Path | None) -> tuple[float, float, dict]:
    """(wall s, CPU s of the process and its children, summary.json) of one `sonarslam map`."""
    cmd = [exe, "map", str(log), "--ring", "pioneer-front8", "--backend", "graph", "-o", str(out)]
    if config is not None:
        cmd += ["-c", str(config)]
    wall, _, cpu = timed_run(cmd)
    return wall, cpu, json.loads((out / "summary.json").read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--log", type=Path, default=DEFAULT_LOG)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--serial", action="store_true", help="graph.heading.auto_concurrent: false")
    args = ap.parse_args()
    exe = str(Path(sys.executable).with_name("sonarslam"))
    walls, cpus, stages, per_query, loads = [], [], {}, [], []
    with tempfile.TemporaryDirectory() as d:
        config = None
        if args.serial:
            config = Path(d) / "serial.yaml"
            config.write_text("graph:\n  heading:\n    auto_concurrent: false\n")
        for k in range(args.runs):
            before = os.getloadavg()[0]
            wall, cpu, summary = run_map(exe, args.log, Path(d) / f"out{k}", config)
            after = os.getloadavg()[0]
            walls.append(wall)
            cpus.append(cpu)
            loads.append((before, after))
            for key, v in summary["timings_s"].items():
                stages.setdefault(key, []).append(float(v))
            det = summary.get("backend_details", {})
            sel = det.get("heading_selection", {})
            # graph_loop is summed over both runs of auto: so are the queries (each run's count, where listed)
            runs_tried = [sel[n].get("loop_closures_tried") for n in ("off", "on") if n in sel]
            tried = (sum(runs_tried) if runs_tried and None not in runs_tried
                     else int(det.get("loop_closures_tried", 0)))
            loop_s = float(summary["timings_s"].get("graph_loop", 0.0))
            per_query.append(loop_s / tried if tried else float("nan"))
            print(f"run {k + 1}: wall {wall:6.2f} s, CPU {cpu:6.2f} s, load {before:.2f} -> {after:.2f}, "
                  f"{det.get('submaps')} submaps, {tried} loop queries, graph_loop {loop_s:.2f} s, "
                  f"heading {sel.get('chosen')}, concurrent {sel.get('concurrent')}", flush=True)
    print(f"input: {args.log} ({args.log.stat().st_size / 1e6:.1f} MB), ring pioneer-front8, graph defaults"
          f"{' (serial)' if args.serial else ''}; {args.runs} runs; machine: {os.cpu_count()} cores, "
          f"load {min(min(l) for l in loads):.2f}-{max(max(l) for l in loads):.2f}")
    print(f"whole process: median wall {statistics.median(walls):.2f} s (min {min(walls):.2f}), "
          f"median CPU {statistics.median(cpus):.2f} s")
    print("stages (median s; graph_* summed over both runs of auto):")
    for key in sorted(stages, key=lambda q: -statistics.median(stages[q])):
        print(f"  {key:22s} {statistics.median(stages[key]):8.2f}")
    print(f"loop search: {statistics.median(per_query) * 1e3:.1f} ms per query (graph_loop / loop_closures_tried, "
          "both over the runs made; median)")


if __name__ == "__main__":
    main()
