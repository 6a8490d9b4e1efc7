"""Running an evaluation suite: each (log, back-end) mapped, measured and scored.

The suite file and its validation are in ``evaluation.suite_schema`` (``load_suite``); the numbers a run
reports are listed in ``evaluation.suite_metrics``. ``run_suite``: each log is loaded once; each
(log, back-end) runs in a forked worker process so that its peak memory can be measured
(``evaluation.isolation``; where ``fork`` is unavailable the run happens in-process and the peak comes
from ``tracemalloc``, stated in the results). Metrics are computed in the parent by
``evaluation.scoring.score_result``: ATE RMSE after SE(2) alignment and RPE over 1 m and 5 m where the log
has ground truth; the relation error where a relation file is given; map precision / recall / F1 (1-cell
tolerance), mean nearest-occupied distances, cross-entropy on observed cells and coverage where the
recording carries its world (simulated logs); wall time per stage (``BackendResult.timings_s``) and
readings per second. A log file that does not exist is skipped with a message (in the report and on the
console), not an error. The same suite gives the same numbers, except the timings and memory.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Optional

import numpy as np

from sonarslam.factors.odometry import path_length
from sonarslam.pipeline.backends.base import ProgressFn, progress_or_null
from sonarslam.pipeline.config import Config

from .isolation import WorkerError, fork_available, memory_method, run_forked, run_inprocess
from .relations import Relations, RelationsError, load_relations
from .scoring import MapEstimate, score_result
from .suite_schema import FileSource, LogSpec, SimSource, Suite, SuiteError

LogFn = Callable[[str], None]


@dataclass
class RunResult:
    """One (log, back-end) run: status, flat metrics, and the arrays the report draws."""
    backend: str
    status: str                                # "ok" or "failed"
    message: str = ""
    metrics: dict[str, Any] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)
    overrides: dict[str, Any] = field(default_factory=dict)
    config: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    t: Optional[np.ndarray] = None
    poses: Optional[np.ndarray] = None
    grid: Any = None
    # error over distance: (distance travelled [m], error [m]) for the plot
    err_dist: Optional[tuple[np.ndarray, np.ndarray]] = None
    err_kind: str = ""


@dataclass
class LogResult:
    spec: LogSpec
    status: str                                # "ok", "skipped" or "failed"
    message: str = ""
    info: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    runs: list[RunResult] = field(default_factory=list)
    truth: Optional[tuple[np.ndarray, np.ndarray]] = None
    world_segments: Optional[np.ndarray] = None
    odom: Optional[tuple[np.ndarray, np.ndarray]] = None


@dataclass
class SuiteResult:
    suite: Suite
    logs: list[LogResult]
    elapsed_s: float
    memory_method: str

    @property
    def n_failed(self) -> int:
        return sum(lg.status == "failed" for lg in self.logs) + sum(
            r.status == "failed" for lg in self.logs for r in lg.runs)


# --- running -------------------------------------------------------------------------------------------
class _Ticker:
    """Progress over the suite's runs: ``done`` of ``total`` and what is happening."""

    def __init__(self, progress: Callable[[int, int, str], None], total: int) -> None:
        self.progress, self.total, self.done = progress, total, 0

    def show(self, stage: str) -> None:
        self.progress(self.done, self.total, stage)

    def advance(self, n: int, stage: str) -> None:
        self.done += n
        self.show(stage)


def _load(spec: LogSpec):
    from sonarslam.pipeline.rings import load_ring
    s = spec.source
    ring = load_ring(s.ring) if s.ring else None
    if isinstance(s, SimSource):
        from sonarslam.evaluation.sim import simulate
        return simulate(s.scenario, seed=s.seed, ring=ring, duration_scale=s.duration_scale, **s.overrides)
    from sonarslam.pipeline.readers import load_recording
    return load_recording(s.path, ring=ring, fmt=s.format, options=s.options or None)


def score_run(rec, run: RunResult, cfg: Config, relations: Optional[Relations],
              raster: Optional[tuple[np.ndarray, tuple[int, int]]], loops: Optional[dict] = None,
              reference: Optional[Callable[[], Any]] = None) -> None:
    """Fill ``run.metrics`` (and the error-over-distance curve) from its trajectory and map; with the
    back-end's ``loops`` (anchors and loops, ``isolation.LOOP_KEYS``) and ``reference`` (a function giving
    the log's relations reference, ``evaluation.reference``), the loop precision and recall too."""
    grid = run.grid
    estimate = None
    if raster is not None and grid is not None and not grid.empty:
        estimate = MapEstimate(grid.thresholded(cfg.grid.occupied_prob, cfg.grid.free_prob), grid.offset,
                               cfg.grid.cell_size_m, grid.probability())
    sc = score_result(rec, run.t, run.poses, estimate, relations, raster)
    run.metrics.update(sc.flat())
    run.notes.extend(sc.notes)
    if sc.err_dist is not None:
        run.err_dist, run.err_kind = sc.err_dist, sc.err_kind
    if loops and reference is not None and len(loops.get("anchor_t", [])) >= 2:
        from .loops import score_loops
        lp = score_loops(loops, reference(), source=f"{run.backend} run")
        run.metrics.update({"loop_precision": lp["precision"], "loop_recall": lp["recall"],
                            "loops_accepted": lp["accepted"], "loops_false_accepted": lp["false_accepted"]})
        if "recall_in_reach" in lp:
            run.metrics["loop_recall_in_reach"] = lp["recall_in_reach"]


def plan_runs(suite: Suite, backends: Optional[list[str]] = None, logs: Optional[list[str]] = None
              ) -> list[tuple[LogSpec, list[str]]]:
    """The (log, back-end names) pairs a run covers, for the optional subsets of names; a name the suite
    does not have is a SuiteError (shared by the local and the Ray runner)."""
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


def run_suite(suite: Suite, backends: Optional[list[str]] = None, logs: Optional[list[str]] = None,
              progress: Optional[ProgressFn] = None, log: Optional[LogFn] = None,
              isolate: Optional[bool] = None) -> SuiteResult:
    """Run every (log, back-end) of the suite and score it.

    ``backends`` / ``logs``: optional subsets (names); ``progress(done, total, stage)`` counts runs;
    ``log(message)`` receives skips and failures as they happen; ``isolate``: run each back-end in a forked
    worker (default: where fork exists) - needed for a real peak-memory figure.
    """
    say = log or (lambda s: None)
    plan = plan_runs(suite, backends, logs)
    ticks = _Ticker(progress_or_null(progress), sum(len(bs) for _, bs in plan))
    use_fork = fork_available() if isolate is None else bool(isolate)
    t_start = time.perf_counter()
    out = [_run_log(suite, spec, bnames, use_fork, ticks, say) for spec, bnames in plan]
    return SuiteResult(suite, out, time.perf_counter() - t_start, memory_method(use_fork))


def _run_log(suite: Suite, spec: LogSpec, bnames: list[str], use_fork: bool, ticks: _Ticker,
             say: LogFn) -> LogResult:
    """Load one log (skip it if its file is absent, fail it if it does not load) and run its back-ends."""
    lr = LogResult(spec, "ok")
    if isinstance(spec.source, FileSource) and not spec.source.path.exists():
        lr.status = "skipped"
        lr.message = (f"dataset {spec.source.path} is absent (datasets root {suite.datasets_root}; "
                      f"set SONARSLAM_DATASETS or --datasets)")
        say(f"{spec.name}: skipped: {lr.message}")
        ticks.advance(len(bnames), f"{spec.name}: skipped")
        return lr
    ticks.show(f"{spec.name}: loading")
    t0 = time.perf_counter()
    try:
        rec = _load(spec)
    except Exception as e:  # noqa: BLE001 - any reader failure: the log fails, the suite goes on
        lr.status, lr.message = "failed", f"could not load: {type(e).__name__}: {e}"
        say(f"{spec.name}: {lr.message}")
        ticks.advance(len(bnames), f"{spec.name}: failed")
        return lr
    _describe_log(lr, rec, time.perf_counter() - t0)
    relations = None
    if spec.relations is not None:
        if not spec.relations.exists():
            lr.notes.append(f"relation file {spec.relations} is absent: no relation error")
            say(f"{spec.name}: {lr.notes[-1]}")
        else:
            try:
                relations = load_relations(spec.relations)
            except RelationsError as e:     # bad input: the log fails loudly rather than lose its metric
                lr.status, lr.message = "failed", str(e)
                say(f"{spec.name}: failed: {e}")
                ticks.advance(len(bnames), f"{spec.name}: failed")
                return lr
            lr.info["relations_total"] = len(relations)
    world = None
    if "world" in rec.metadata:
        from sonarslam.evaluation.sim.world import World
        world = World.from_metadata(rec.metadata["world"])
        lr.world_segments = np.asarray(rec.metadata["world"]["segments"], dtype=float).reshape(-1, 4)
    rasters: dict[float, tuple[np.ndarray, tuple[int, int]]] = {}      # one per cell size
    refs: list = []

    def reference_for():
        # the relations reference placed through the log's odometry, solved once per log when a run has loops
        if not refs:
            from .reference import solve_reference
            refs.append(solve_reference(relations, rec.odom_t, rec.odom_pose))
        return refs[0]

    def raster_for(cell_size_m: float) -> Optional[tuple[np.ndarray, tuple[int, int]]]:
        # made after the run (not in the parent before the worker forks, where it would count in its peak)
        if world is None:
            return None
        if cell_size_m not in rasters:
            rasters[cell_size_m] = world.raster(cell_size_m)
        return rasters[cell_size_m]
    for b in bnames:
        lr.runs.append(_run_backend(suite, spec, b, rec, relations, raster_for, use_fork, ticks, say,
                                    reference_for if relations is not None else None))
    return lr


def _describe_log(lr: LogResult, rec, load_s: float) -> None:
    spec = lr.spec
    lr.info = {"source": spec.describe(), "ring": rec.ring.name, "sensors": len(rec.ring),
               "readings": int(rec.n_readings), "odometry_messages": int(len(rec.odom_t)),
               "duration_s": float(rec.duration_s),
               "odometry_path_m": float(path_length(rec.odom_pose)[-1]),
               "ground_truth": rec.truth_t is not None, "world": "world" in rec.metadata,
               "relations": spec.relations_text, "time_load_s": load_s}
    lr.odom = (rec.odom_t, rec.odom_pose)
    if rec.truth_t is not None:
        lr.truth = (rec.truth_t, rec.truth_pose)


def _run_backend(suite: Suite, spec: LogSpec, b: str, rec, relations: Optional[Relations],
                 raster_for: Callable[[float], Optional[tuple[np.ndarray, tuple[int, int]]]], use_fork: bool,
                 ticks: _Ticker, say: LogFn, reference_for: Optional[Callable[[], Any]] = None) -> RunResult:
    """One (log, back-end): map (in a worker where ``use_fork``), record the cost, score."""
    overrides = suite.overrides_for(spec, b)
    cfg = suite.config_for(spec, b)
    run = RunResult(b, "ok", overrides=overrides, config=cfg.model_dump(mode="json"))

    def inner(d: int, tot: int, stage: str) -> None:
        frac = d / tot if tot else 0.0
        ticks.show(f"{spec.name} / {b}: {stage} ({100 * frac:.0f}%)")
    ticks.show(f"{spec.name} / {b}")
    try:
        payload, mem = (run_forked if use_fork else run_inprocess)(rec, cfg, inner)
    except Exception as e:  # noqa: BLE001 - a failing back-end fails its run, not the suite
        run.status, run.message = "failed", f"{type(e).__name__}: {e}" if not isinstance(e, WorkerError) else str(e)
        say(f"{spec.name} / {b}: failed: {run.message}")
        ticks.advance(1, f"{spec.name} / {b}: failed")
        return run
    run.t, run.poses, run.grid = payload["t"], payload["poses"], payload["grid"]
    run.timings_s = payload["timings_s"]
    total_s = float(run.timings_s.get("total", float("nan")))
    run.metrics.update({
        "readings_used": int(payload["counts"].get("used", 0)),
        "time_total_s": total_s,
        "readings_per_s": rec.n_readings / total_s if total_s > 0 else float("nan"),
        **{f"time_{k}_s": float(v) for k, v in run.timings_s.items() if k != "total"},
        **mem})
    raster = raster_for(cfg.grid.cell_size_m)
    try:
        score_run(rec, run, cfg, relations, raster, payload.get("loops"), reference_for)
    except Exception as e:  # noqa: BLE001
        run.notes.append(f"scoring failed: {type(e).__name__}: {e}")
        say(f"{spec.name} / {b}: {run.notes[-1]}")
    ticks.advance(1, f"{spec.name} / {b}: done")
    return run
