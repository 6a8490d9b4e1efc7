"""Running an evaluation suite on Ray: every (log, back-end) one Ray task, on this machine or a cluster.

``run_suite_ray(suite, address=None)`` gives the same ``SuiteResult`` as ``evaluation.suite.run_suite``
and every metric but the times and the memory is the same number (tests/test_ray_runner.py). Each task
runs the local runner's own code for one log and one back-end (``suite._run_log``: load, map, score), the
mapping in a process forked from the Ray worker, so that the peak memory is measured as the local runner
measures it (``evaluation.isolation``; ``tracemalloc`` in-process where there is no ``fork``). Ray does the scheduling: one CPU per task and a memory hint from the log's size
(``memory_hint_bytes``), so that a node does not take more big logs than it holds.

Where the logs are read: on the worker, from the path the suite resolves (``FileSource.path``). On a
cluster every node must see the datasets under the same absolute path (a shared file system, or the same
copy on each node); simulated logs are simulated on the worker from their scenario and seed. Nothing is
shipped through the object store but the small suite description and the results.

Failures: a worker that dies during a task (killed, out of memory) has its task run again by Ray, up to
``max_retries`` times; a log that does not load or a back-end that raises is a failed run in the report
(the local runner's rule), and the rest of the suite completes. A task that still fails after its
retries is reported failed with Ray's message. The BLAS / OpenMP thread counts are pinned the same as in
the local runner (``evaluation.threads``).
"""
from __future__ import annotations

import os
import time
from dataclasses import replace
from typing import Any, Callable, Optional

from sonarslam.pipeline.backends.base import ProgressFn, progress_or_null

from .isolation import fork_available, memory_method
from .suite import LogResult, RunResult, SuiteResult
from .suite_schema import FileSource, LogSpec, Suite, SuiteError
from .threads import THREAD_ENV

LogFn = Callable[[str], None]

# Memory hint of a task: a fixed part (interpreter, libraries, the grids of a run) and a multiple of the
# log file's size (the loaded recording, its derived arrays and the back-end's working set).
BASE_MEMORY_BYTES = 400 * 2**20
BYTES_PER_LOG_BYTE = 20
MAX_RETRIES = 3


class RayRunnerError(ValueError):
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


def _task(suite: Suite, spec: LogSpec, backend: str) -> LogResult:
    """One (log, back-end) on a Ray worker: the local runner's ``_run_log`` for that back-end alone, the
    mapping in a process forked from the worker as there (``evaluation.isolation``)."""
    from .isolation import fork_available
    from .suite import _run_log, _Ticker
    ticks = _Ticker(lambda d, t, s: None, 1)
    return _run_log(suite, spec, [backend], fork_available(), ticks, lambda s: None)


def _plan(suite: Suite, backends: Optional[list[str]], logs: Optional[list[str]]) -> list[tuple[LogSpec, list[str]]]:
    if backends:
        bad = [b for b in backends if b not in suite.backends]
        if bad:
            raise SuiteError(f"{suite.source}: back-end(s) {bad} not in the suite's back-ends {list(suite.backends)}")
    if logs:
        names = {lg.name for lg in suite.logs}
        bad = [n for n in logs if n not in names]
        if bad:
            raise SuiteError(f"{suite.source}: log(s) {bad} not in the suite; its logs are {sorted(names)}")
    specs = [lg for lg in suite.logs if not logs or lg.name in logs]
    return [(lg, [b for b in lg.backends if not backends or b in backends]) for lg in specs]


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
    plan = _plan(suite, backends, logs)
    started = init_ray(address, num_cpus)
    t_start = time.perf_counter()
    try:
        remote = ray.remote(_task)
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
            for b in bnames:
                ref = remote.options(num_cpus=1, memory=hint, max_retries=max_retries, retry_exceptions=False,
                                     name=f"sonarslam:{spec.name}/{b}").remote(suite_ref, spec, b)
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
