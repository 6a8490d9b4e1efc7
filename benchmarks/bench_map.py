"""Benchmark of `sonarslam map` per back-end on a 20-minute simulated log (not a test).

Simulates the `loop` scenario slowed down so that it lasts ~20 min (seed 0), writes it as a Recording,
then runs `sonarslam map` in a fresh process per back-end and repetition, and prints the median wall
time and the peak resident memory (ru_maxrss of that process, from wait4) with the input size.

    .venv/bin/python benchmarks/bench_map.py [--runs 3] [--backends odometry thesis graph] [--minutes 20]
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def timed_run(cmd: list[str]) -> tuple[float, float, float]:
    """(wall s, peak RSS MiB, CPU s) of one process; the rusage of wait4 covers the process and the children
    it waited for (the forked run of the graph's heading auto)."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    if status != 0:
        raise SystemExit(f"{' '.join(cmd)} failed: {p.stderr.read().decode()[-2000:]}")
    return wall, ru.ru_maxrss / 1024.0, ru.ru_utime + ru.ru_stime   # KiB -> MiB


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--minutes", type=float, default=20.0)
    ap.add_argument("--backends", nargs="+", default=None)
    ap.add_argument("--scenario", default="loop")
    args = ap.parse_args()
    from sonarslam.evaluation.sim import simulate
    from sonarslam.pipeline.backends import BACKENDS
    from sonarslam.pipeline.mcap_io import write_recording
    backends = args.backends or list(BACKENDS)
    base = simulate(args.scenario, seed=0)
    speed = base.metadata["sim"]["speed_mps"] * base.duration_s / (args.minutes * 60.0)
    rec = simulate(args.scenario, seed=0, speed_mps=speed)
    exe = str(Path(sys.executable).with_name("sonarslam"))
    with tempfile.TemporaryDirectory() as d:
        log = Path(d) / "run.mcap"
        write_recording(rec, log)
        print(f"input: {args.scenario} at {speed:.3f} m/s, {rec.duration_s / 60:.1f} min, "
              f"{rec.n_readings} readings, {len(rec.odom_t)} odometry poses, ring {rec.ring.name} "
              f"({len(rec.ring)} sensors); {args.runs} runs each; machine: {os.cpu_count()} cores")
        print(f"{'backend':10s} {'median wall [s]':>16s} {'min [s]':>8s} {'peak RSS [MiB]':>15s} {'readings/s':>11s}")
        for b in backends:
            walls, mems = [], []
            for k in range(args.runs):
                w, m, _ = timed_run([exe, "map", str(log), "--backend", b, "-o", str(Path(d) / f"out-{b}-{k}")])
                walls.append(w)
                mems.append(m)
            med = statistics.median(walls)
            print(f"{b:10s} {med:16.2f} {min(walls):8.2f} {max(mems):15.0f} {rec.n_readings / med:11.0f}")


if __name__ == "__main__":
    main()
