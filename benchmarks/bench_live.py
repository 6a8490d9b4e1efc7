"""Live mapping speed: a replay at --rate max through the whole live session (a benchmark, not a test).

    .venv/bin/python benchmarks/bench_live.py [--runs 3] [--no-intel] [--map-interval 0.5] [--datasets ROOT]

Inputs: the simulated corridor log ``thesis-hallway`` (seed 0, thesis-ez0-5 ring) and, if
freiburg/intel/intel.orig.bag under the datasets root exists, the Intel lab log (pioneer-front8 ring),
both with the default configuration (the graph back-end, ISAM2). Each run is ``session.run_live`` on
``replay_chunks(rec, inf)`` with a Foxglove server on a free loopback port (no client connected: the SDK
drops messages nobody subscribed to, so this is the mapper's and the viewer's own cost), writing the
outputs to a temporary folder; the log is read once, before the runs.

Per input, the median (min, max) over --runs of: wall time of the session, real-time factor (log span
over wall time), and the median over submaps of the time from a submap closing to the first map sent
with it (the composed map; at most every --map-interval seconds, and at once after a loop closure).
Timings on a shared machine are upper bounds.
"""
from __future__ import annotations

import argparse
import math
import statistics
import tempfile
import time
from pathlib import Path

from sonarslam.evaluation.datasets import default_datasets_root


def run_once(rec, config, map_interval_s: float) -> dict:
    from sonarslam.pipeline.live.foxglove_viewer import FoxgloveViewer
    from sonarslam.pipeline.live.session import run_live
    from sonarslam.pipeline.live.sources import replay_chunks
    viewer = FoxgloveViewer(rec.ring, config.grid.cell_size_m, port=0, map_interval_s=map_interval_s)
    try:
        with tempfile.TemporaryDirectory() as out:
            s = run_live(replay_chunks(rec, math.inf), rec.ring, config, Path(out), viewer=viewer, recording=rec)
    finally:
        viewer.close()
    live = s["backend_details"]["live"]
    return {"wall_s": live["wall_s"], "rtf": live["real_time_factor"],
            "latency_s": live["submap_close_to_map_sent_median_s"], "submaps": s["backend_details"]["submaps"],
            "maps": viewer.maps_sent, "span_s": live["input_span_s"]}


def stats(rows: list[dict], key: str) -> str:
    v = [r[key] for r in rows if r[key] is not None]
    if not v:
        return "-"
    return f"{statistics.median(v):.3f} ({min(v):.3f} .. {max(v):.3f})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--no-intel", action="store_true")
    ap.add_argument("--map-interval", type=float, default=0.5, help="FoxgloveViewer.map_interval_s [s]")
    ap.add_argument("--datasets", default=None, help="Datasets root (default: $SONARSLAM_DATASETS, ../shared/datasets)")
    args = ap.parse_args()
    from sonarslam.evaluation.sim import simulate
    from sonarslam.pipeline.config import Config
    inputs = [("thesis-hallway seed 0", lambda: simulate("thesis-hallway", seed=0))]
    intel = default_datasets_root(args.datasets) / "freiburg" / "intel" / "intel.orig.bag"
    if not args.no_intel and intel.exists():
        from sonarslam.pipeline.readers import load_recording
        from sonarslam.pipeline.rings import load_ring
        inputs.append(("intel (pioneer-front8)", lambda: load_recording(intel, ring=load_ring("pioneer-front8"))))
    elif not args.no_intel:
        print(f"intel: {intel} not found, skipped")
    config = Config(backend="graph")
    for name, load in inputs:
        t0 = time.perf_counter()
        rec = load()
        print(f"{name}: {rec.n_readings} readings, {rec.duration_s:.0f} s of log, read in "
              f"{time.perf_counter() - t0:.1f} s; {args.runs} runs, map interval {args.map_interval} s", flush=True)
        rows = []
        for k in range(args.runs):
            rows.append(run_once(rec, config, args.map_interval))
            r = rows[-1]
            print(f"  run {k + 1}: {r['wall_s']:.1f} s, {r['rtf']:.1f}x real time, {r['submaps']} submaps, "
                  f"{r['maps']} maps sent, close-to-sent median "
                  + ("-" if r["latency_s"] is None else f"{r['latency_s']:.3f} s"), flush=True)
        print(f"  median (min .. max): wall {stats(rows, 'wall_s')} s, real-time factor {stats(rows, 'rtf')}, "
              f"submap close -> map sent {stats(rows, 'latency_s')} s", flush=True)


if __name__ == "__main__":
    main()
