"""Running an evaluation suite on Ray: every (log, back-end) one Ray task, on this machine or a cluster.

``run_suite_ray(suite, address=None)`` gives the same ``SuiteResult`` as ``evaluation.suite.run_suite``
and every metric but the times and the memory is the same number (tests/test_ray_runner.py). Each task
runs the local runner's own code for one log and one back-end (``suite._run_log``: load, map, score), the
mapping in a process forked from the Ray worker, so that the peak memory is measured as the local runner
measures it (``evaluation.isolation``; ``tracemalloc`` in-process where there is no ``fork``). Ray does the scheduling: one CPU per task and a memory hint from the log's size
(``memory_hint_bytes``), so that a node does not take more big logs than it holds.

Where the logs are read: a simulated log, or a file of at most ``SHIP_MAX_BYTES``, is loaded (simulated)
once by a Ray task and shipped to its back-end tasks through the object store; a larger file is read by
each task's worker. Either way a file is read on a worker, from the path the suite resolves
(``FileSource.path``): on a cluster every node must see the datasets under the same absolute path (a
shared file system, or the same copy on each node).

Failures: a worker that dies during a task (killed, out of memory) has its task run again by Ray, up to
``max_retries`` times; a log that does not load or a back-end that raises is a failed run in the report
(the local runner's rule), and the rest of the suite completes. A task that still fails after its
retries is reported failed with Ray's message. The BLAS / OpenMP thread counts are pinned the same as in
the local runner (``evaluation.threads``).
"""
from __future__ import annotations

import contextlib
import copy
import ctypes
import os
import signal
import sys
import time
from dataclasses import replace
from typing import Any, Callable, Optional

from sonarslam.errors import SonarslamError
from sonarslam.pipeline.backends.base import ProgressFn, progress_or_null

from .isolation import fork_available, memory_method
from .suite import LogResult, RunResult, SuiteResult, plan_runs
from .suite_schema import FileSource, LogSpec, Suite
from .threads import THREAD_ENV

LogFn = Callable[[str], None]

# Memory hint of a task: a fixed part (interpreter, libraries, the grids of a run) and a multiple of the
# log file's size (the loaded recording, its derived arrays and the back-end's working set).
BASE_MEMORY_BYTES = 400 * 2**20
BYTES_PER_LOG_BYTE = 20
MAX_RETRIES = 3
SHIP_MAX_BYTES = 256 * 2**20      # logs up to this size are loaded once and shipped through the object store


class RayRunnerError(SonarslamError):
    """Ray is missing, or the cluster cannot be reached (a ValueError: the CLI shows it as one line)."""


def memory_hint_bytes(spec: LogSpec) -> int:
    """What one (log, back-end) task is expected to hold at its peak, for Ray's ``memory`` resource."""
    if isinstance(spec.source, FileSource) and spec.source.path.exists():
        return BASE_MEMORY_BYTES + BYTES_PER_LOG_BYTE * spec.source.path.stat().st_size
    return BASE_MEMORY_BYTES


def init_ray(address: Optional[str] = None, num_cpus: Optional[int] = None) -> bool:
    """Connect to the cluster at ``address`` (``auto``, ``ray://host:10001``), or start a local runtime on
    ``num_cpus`` cores (default: all of this machine's). Every worker gets ``THREAD_ENV``. Returns whether
    this call started the runtime (then the caller shuts it down)."""
    try:
        import ray
    except ImportError:
        raise RayRunnerError("--ray needs Ray: pip install 'sonarslam[cluster]'") from None
    if ray.is_initialized():
        return False
    runtime_env = {"env_vars": dict(THREAD_ENV)}
    try:
        if address:
            ray.init(address=address, runtime_env=runtime_env, log_to_driver=False)
        else:
            ray.init(num_cpus=num_cpus or os.cpu_count() or 1, runtime_env=runtime_env,
                     include_dashboard=False, log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise RayRunnerError(f"could not start or reach Ray at {address or 'a local runtime'}: {e}") from None
    return True


def _load_task(spec: LogSpec) -> tuple[Any, str, float]:
    """Load (or simulate) a log once on a worker for every back-end task of it: (recording or None, the
    local runner's failure message, load time [s])."""
    from .suite import _load
    t0 = time.perf_counter()
    try:
        return _load(spec), "", time.perf_counter() - t0
    except Exception as e:  # noqa: BLE001 - any reader failure: the log fails, the suite goes on
        return None, f"could not load: {type(e).__name__}: {e}", time.perf_counter() - t0


@contextlib.contextmanager
def _loaded_as(spec: LogSpec, rec):
    """Within the block, the local runner's loader returns ``rec`` for ``spec`` (a task runs one at a time
    in its worker), so that ``_run_log`` runs unchanged on a log shipped through the object store."""
    from . import suite as suite_module
    load = suite_module._load
    suite_module._load = lambda s: rec if s == spec else load(s)
    try:
        yield
    finally:
        suite_module._load = load


_PDEATHSIG = [False]
_PR_SET_PDEATHSIG = 1                  # linux/prctl.h


def _children_die_with_worker() -> None:
    """Make every process this Ray worker forks get SIGKILL when the worker dies (Linux). A forked mapping
    process holds copies of the worker's sockets: left alive, it hides the worker's death from Ray (in
    tests/test_ray_runner.py one run took 379 s with it, 20 s without)."""
    if _PDEATHSIG[0] or not sys.platform.startswith("linux"):
        return
    libc = ctypes.CDLL(None, use_errno=True)
    os.register_at_fork(after_in_child=lambda: libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0))
    _PDEATHSIG[0] = True


def _task(suite: Suite, spec: LogSpec, backend: str, loaded=None) -> LogResult:
    """One (log, back-end) on a Ray worker: the local runner's ``_run_log`` for that back-end alone, the
    mapping in a process forked from the worker as there (``evaluation.isolation``). ``loaded``: the
    ``_load_task`` result when the log was shipped through the object store (else it is read here)."""
    from .suite import _run_log, _Ticker
    _children_die_with_worker()
    ticks = _Ticker(lambda d, t, s: None, 1)
    if loaded is None:
        return _run_log(suite, spec, [backend], fork_available(), ticks, lambda s: None)
    rec, failure, load_s = loaded
    if rec is None:
        return LogResult(spec, "failed", failure)
    with _loaded_as(spec, copy.deepcopy(rec)):      # the object store's arrays are read-only
        out = _run_log(suite, spec, [backend], fork_available(), ticks, lambda s: None)
    out.info["time_load_s"] = load_s
    return out


def ships(spec: LogSpec) -> bool:
    """Whether a log is loaded once and shipped through the object store (simulated, or a file of at most
    ``SHIP_MAX_BYTES``) rather than read by every task's worker."""
    if isinstance(spec.source, FileSource):
        return spec.source.path.exists() and spec.source.path.stat().st_size <= SHIP_MAX_BYTES
    return True


def _skipped(suite: Suite, spec: LogSpec) -> Optional[LogResult]:
    """The local runner's skip of an absent file, decided here (the driver sees the same paths)."""
    if isinstance(spec.source, FileSource) and not spec.source.path.exists():
        return LogResult(spec, "skipped", (f"dataset {spec.source.path} is absent (datasets root "
                                           f"{suite.datasets_root}; set SONARSLAM_DATASETS or --datasets)"))
    return None


def _merge(spec: LogSpec, parts: list[LogResult]) -> LogResult:
    """One log's result from its per-back-end tasks (in the suite's back-end order)."""
    failed = [p for p in parts if p.status == "failed" and not p.runs]
    if failed:                      # the log itself did not load: the same failure from every task
        return replace(failed[0], runs=[])
    base = next((p for p in parts if p.info), parts[0])      # a task lost to Ray has no log description
    return replace(base, runs=[r for p in parts for r in p.runs], notes=list(base.notes))


def run_suite_ray(suite: Suite, backends: Optional[list[str]] = None, logs: Optional[list[str]] = None,
                  progress: Optional[ProgressFn] = None, log: Optional[LogFn] = None,
                  address: Optional[str] = None, num_cpus: Optional[int] = None,
                  max_retries: int = MAX_RETRIES) -> SuiteResult:
    """Run every (log, back-end) of ``suite`` as a Ray task and collect a ``SuiteResult``.

    ``backends`` / ``logs``: subsets by name; ``progress(done, total, stage)`` counts finished tasks;
    ``log(message)`` gets skips and failures; ``address``: an existing cluster (else a local runtime on
    ``num_cpus`` cores, shut down at the end); ``max_retries``: runs of a task whose worker died.
    """
    import ray
    say = log or (lambda s: None)
    show = progress_or_null(progress)
    plan = plan_runs(suite, backends, logs)
    started = init_ray(address, num_cpus)
    t_start = time.perf_counter()
    try:
        remote, load_remote = ray.remote(_task), ray.remote(_load_task)
        suite_ref = ray.put(suite)
        pending: dict[Any, tuple[int, str]] = {}
        results: dict[int, dict[str, LogResult]] = {}
        total = sum(len(bs) for _, bs in plan)
        done = 0
        for k, (spec, bnames) in enumerate(plan):
            skip = _skipped(suite, spec)
            if skip is not None:
                say(f"{spec.name}: skipped: {skip.message}")
                results[k] = {b: skip for b in bnames}
                done += len(bnames)
                continue
            hint = memory_hint_bytes(spec)
            loaded = (load_remote.options(num_cpus=1, memory=hint, max_retries=max_retries, retry_exceptions=False,
                                          name=f"sonarslam:{spec.name}/load").remote(spec) if ships(spec) else None)
            for b in bnames:
                ref = remote.options(num_cpus=1, memory=hint, max_retries=max_retries, retry_exceptions=False,
                                     name=f"sonarslam:{spec.name}/{b}").remote(suite_ref, spec, b, loaded)
                pending[ref] = (k, b)
        show(done, total, f"{len(pending)} task(s) on Ray")
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                k, b = pending.pop(ref)
                spec = plan[k][0]
                try:
                    part = ray.get(ref)
                except (ray.exceptions.RayError, OSError) as e:   # retries exhausted, or the task could not run
                    part = LogResult(spec, "ok", runs=[RunResult(b, "failed", f"Ray task failed: {e}")])
                for r in part.runs if part.runs else [part]:
                    if r.status == "failed":
                        say(f"{spec.name} / {b}: failed: {r.message}")
                results.setdefault(k, {})[b] = part
                done += 1
                show(done, total, f"{spec.name} / {b}: done")
    finally:
        if started:
            ray.shutdown()
    out = []
    for k, (spec, bnames) in enumerate(plan):
        parts = [results[k][b] for b in bnames]
        out.append(parts[0] if parts and parts[0].status == "skipped" else
                   _merge(spec, parts) if parts else LogResult(spec, "ok"))
    return SuiteResult(suite, out, time.perf_counter() - t_start, memory_method(fork_available()))
