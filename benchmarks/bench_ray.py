"""`compare SUITE` serial against `compare SUITE --ray`: wall time, and whether the metrics agree.

    .venv/bin/python benchmarks/bench_ray.py [--suite sim] [--repeats 3] [--num-cpus N]

Runs the suite with the local runner (forked workers, one after another) and with the Ray runner (one task
per (log, back-end), a local runtime on ``--num-cpus`` cores, default all), alternating, ``--repeats``
times each, in one process; prints each wall time, the medians, their ratio, the machine's load average
and the number of deterministic metrics that differ between the two (0 expected). The threads are pinned
the same for both (evaluation.threads). The Ray runtime is started once, outside the timed runs.
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

from sonarslam.evaluation.ray_runner import init_ray, run_suite_ray
from sonarslam.evaluation.suite import run_suite
from sonarslam.evaluation.suite_metrics import NONDETERMINISTIC_PREFIXES
from sonarslam.evaluation.suite_schema import load_suite
from sonarslam.evaluation.threads import pin_threads


def _metrics(result) -> dict:
    return {(lg.spec.name, r.backend, k): v for lg in result.logs for r in lg.runs for k, v in r.metrics.items()
            if not k.startswith(NONDETERMINISTIC_PREFIXES) and k != "rss_start_mb"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--suite", default="sim")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--num-cpus", type=int, default=None)
    a = ap.parse_args()
    pin_threads()
    suite = load_suite(a.suite)
    n_runs = sum(len(lg.backends) for lg in suite.logs)
    print(f"suite {suite.name}: {len(suite.logs)} logs, {n_runs} runs; {os.cpu_count()} CPUs")
    import ray
    init_ray(None, a.num_cpus)
    serial, parallel, diffs = [], [], []
    try:
        for k in range(a.repeats):
            t0 = time.perf_counter()
            local = run_suite(suite)
            serial.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            remote = run_suite_ray(suite)
            parallel.append(time.perf_counter() - t0)
            ml, mr = _metrics(local), _metrics(remote)
            diffs.append(sum(ml.get(key) != mr.get(key) for key in set(ml) | set(mr)))
            print(f"repeat {k + 1}: serial {serial[-1]:.1f} s, ray {parallel[-1]:.1f} s, "
                  f"{len(ml)} deterministic metrics, {diffs[-1]} differ; load {os.getloadavg()[0]:.1f}", flush=True)
    finally:
        ray.shutdown()
    s, p = statistics.median(serial), statistics.median(parallel)
    print(f"median of {a.repeats}: serial {s:.1f} s, ray {p:.1f} s, ratio {p / s:.2f}; "
          f"metrics differing: {max(diffs)}")


if __name__ == "__main__":
    main()
