"""Running one mapping job in a forked worker process, to measure its peak memory.

``run_forked(rec, cfg, progress)`` maps the recording in a child made with ``fork`` (the loaded log is
shared, not copied or pickled) and returns the result's arrays and the memory figures: ``peak_rss_mb``, the
worker's ``ru_maxrss`` high-water mark, which includes the forked parent's pages; ``peak_rss_delta_mb``,
that peak minus the worker's resident set at the start of the run, i.e. what the run itself added.
Progress comes back through the pipe. ``run_inprocess`` is the fallback where ``fork`` is unavailable:
the peak comes from ``tracemalloc`` (Python and numpy allocations only). A worker's failure is raised in
the parent as ``WorkerError`` with the child's traceback.
"""
from __future__ import annotations

import os
import time
import traceback
from typing import Any, Callable

import numpy as np


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def _maxrss_mb() -> float:
    import resource
    # Linux reports KiB (1024 bytes); MB here are 1e6 bytes, as in _rss_mb (dividing KiB by 1e3 under-read
    # the peak by 2.4 % and made it fall below the start RSS of a small run).
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e6


def fork_available() -> bool:
    import multiprocessing as mp
    return "fork" in mp.get_all_start_methods() and os.path.exists("/proc/self/statm")


# The back-end extras the suite scores loops from (the graph back-end's anchors and loops).
LOOP_KEYS = ("anchor_t", "anchor_poses", "anchor_end_t", "anchor_odom", "loops", "loop_reach")


def _payload(result) -> dict[str, Any]:
    extra = result.extra if isinstance(getattr(result, "extra", None), dict) else {}
    return {"t": np.asarray(result.t), "poses": np.asarray(result.poses), "grid": result.grid,
            "counts": dict(result.counts), "timings_s": {k: float(v) for k, v in result.timings_s.items()},
            "loops": {k: extra[k] for k in LOOP_KEYS if k in extra} if "loops" in extra else None}


def _worker(conn, rec, cfg) -> None:  # runs in the forked child
    try:
        from sonarslam.pipeline.run import map_recording
        rss0 = _rss_mb()
        last = [0.0]

        def prog(done: int, total: int, stage: str) -> None:
            now = time.monotonic()
            if now - last[0] > 0.1:        # throttle: progress only needs ~10 Hz
                last[0] = now
                conn.send(("progress", int(done), int(total), str(stage)))
        result = map_recording(rec, cfg, prog)
        mem = {"peak_rss_mb": _maxrss_mb(), "rss_start_mb": rss0}
        mem["peak_rss_delta_mb"] = mem["peak_rss_mb"] - rss0
        conn.send(("result", _payload(result), mem))
    except BaseException as e:  # noqa: BLE001 - everything goes back to the parent as a message
        conn.send(("error", f"{type(e).__name__}: {e}", traceback.format_exc()))
    finally:
        conn.close()


def run_forked(rec, cfg, progress: Callable[[int, int, str], None]) -> tuple[dict, dict]:
    import multiprocessing as mp
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    p = ctx.Process(target=_worker, args=(child, rec, cfg), daemon=True)
    p.start()
    child.close()
    try:
        while True:
            if parent.poll(0.2):
                try:
                    msg = parent.recv()
                except EOFError:
                    msg = None
                if msg is None:
                    p.join()
                    raise RuntimeError(f"the worker process exited with code {p.exitcode} without a result")
                if msg[0] == "progress":
                    progress(msg[1], msg[2], msg[3])
                    continue
                if msg[0] == "error":
                    raise WorkerError(msg[1], msg[2])
                return msg[1], msg[2]
            if not p.is_alive() and not parent.poll(0):
                code = p.exitcode
                why = " (killed by a signal: out of memory?)" if code is not None and code < 0 else ""
                raise RuntimeError(f"the worker process died with exit code {code}{why}")
    finally:
        parent.close()
        p.join(timeout=10)
        if p.is_alive():
            p.kill()
            p.join()


class WorkerError(RuntimeError):
    def __init__(self, message: str, tb: str) -> None:
        super().__init__(message)
        self.tb = tb


def run_inprocess(rec, cfg, progress) -> tuple[dict, dict]:
    import tracemalloc
    from sonarslam.pipeline.run import map_recording
    tracemalloc.start()
    try:
        result = map_recording(rec, cfg, progress)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return _payload(result), {"tracemalloc_peak_mb": peak / 1e6}


def memory_method(use_fork: bool) -> str:
    """How the peak memory of a run is measured, for the report."""
    return ("ru_maxrss of a forked worker process per run (peak_rss_mb includes the parent's pages "
            "at fork; peak_rss_delta_mb is what the run added)" if use_fork else
            "tracemalloc peak in-process (Python and numpy allocations only)")
