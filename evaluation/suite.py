"""Evaluation suites: which logs, which back-ends, which configuration; and the runner that scores them.

A suite is a YAML file (or a built-in name: ``sim``, ``real``, the files in ``evaluation/suites/``)::

    name: my-suite                  # optional, default: the file's stem
    description: free text          # optional, shown in the report
    datasets_root: ../data          # optional, relative to this file (see "Paths" below)
    backends: [odometry, thesis, graph]    # registered back-end names (pipeline.backends.BACKENDS)
    config:                         # optional: overrides of pipeline.config.Config for every run
      grid: {cell_size_m: 0.05}
    backend_config:                 # optional: overrides per back-end, applied after ``config``
      graph: {graph: {...}}
    logs:
      - name: loop-a                # optional; default: "<scenario>-s<seed>" or the file name up to its first dot
        sim:                        # a simulated log (evaluation.sim.simulate) ...
          scenario: loop            #   one of evaluation.sim.SCENARIOS
          seed: 0                   #   or ``seeds: [0, 1, 2]``: one log per seed, named "<name>-s<seed>"
          duration_scale: 1.0       #   (0, 1]: drive that fraction of the path
          ring: pioneer-front8      #   optional ring preset or ring YAML (default: the scenario's)
          overrides: {speed_mps: 0.3}   # optional SimParams overrides
      - name: intel
        path: freiburg/intel/intel.orig.bag   # ... or a log file (any format pipeline.readers reads)
        ring: pioneer-front8        # optional: ring preset or ring YAML (a laser log -> virtual ring)
        format: null                # optional: reader name, if the file name does not tell it
        options: {}                 # optional: reader options (pipeline/formats/*), e.g. {flaser_angles: span}
        relations: freiburg/intel/intel.relations   # optional: Kuemmerle relation file
        backends: [odometry, graph] # optional: a subset of the suite's back-ends for this log
      (no per-log `config`: a setting fitted to one log would be judged on that log; settings go in the
      suite-wide `config` or `backend_config`)

The key ``backend`` is not allowed inside any ``config``: the suite sets it for each run.

Paths: a log ``path`` or ``relations`` that is absolute is used as is; one starting with ``./`` or ``../``
is relative to the suite file's folder; any other relative path is relative to the datasets root, which is
(first match) the ``datasets_root`` argument of ``load_suite`` (``--datasets``), the environment variable
``SONARSLAM_DATASETS``, the suite's ``datasets_root`` key, or ``../shared/datasets`` next to the working
directory or next to the repository. A ring YAML path is relative to the suite file's folder.
A log file that does not exist is skipped with a message (in the report and on the console), not an error;
a malformed suite raises ``SuiteError`` naming the file and the key before anything runs.

Runner (``run_suite``): each log is loaded once; each (log, back-end) runs in a forked worker process so
that its peak memory can be measured (``peak_rss_mb``: the worker's ``ru_maxrss`` high-water mark, which
includes the forked parent with the loaded log; ``peak_rss_delta_mb``: that peak minus the worker's resident
set at the start of the run, i.e. what the run itself added). Where ``fork`` is unavailable the run happens
in-process and the peak comes from ``tracemalloc`` (Python and numpy allocations only; stated in the
results). Metrics are computed in the parent: ATE RMSE after SE(2) alignment and RPE over 1 m and 5 m where
the log has ground truth; the relation error where a relation file is given; map precision / recall / F1
(1-cell tolerance), mean nearest-occupied distances, cross-entropy on observed cells and coverage where the
recording carries its world (simulated logs); wall time per stage (``BackendResult.timings_s``) and
readings per second. The same suite gives the same numbers, except the timings and memory.
"""
from __future__ import annotations

import math
import os
import re
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np
import yaml
from pydantic import Field, ValidationError, model_validator

from sonarslam.gridmap.config import StrictModel
from sonarslam.pipeline.backends import BACKENDS
from sonarslam.pipeline.backends.base import ProgressFn, progress_or_null
from sonarslam.pipeline.config import Config, ConfigError, apply_overrides

from . import metrics
from .relations import Relations, RelationsError, load_relations, relation_errors
from sonarslam.errors import SonarslamError

SUITES_DIR = Path(__file__).resolve().parent / "suites"
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")

LogFn = Callable[[str], None]


class SuiteError(SonarslamError):
    """A suite file that cannot be used; the message names the file and the key."""


# --- schema --------------------------------------------------------------------------------------------
class _Strict(StrictModel):
    """Suite sections follow the config rules (gridmap.config.StrictModel): strict types, finite floats,
    no unknown keys."""


class _SimModel(_Strict):
    scenario: str
    seed: Optional[int] = Field(default=None, ge=0)
    seeds: Optional[list[int]] = Field(default=None, min_length=1)
    duration_scale: float = Field(1.0, gt=0.0)
    ring: Optional[str] = None
    overrides: dict[str, Any] = Field(default_factory=dict)


class _LogModel(_Strict):
    name: Optional[str] = None
    description: str = ""
    sim: Optional[_SimModel] = None
    path: Optional[str] = None
    ring: Optional[str] = None
    format: Optional[str] = None
    options: dict[str, Any] = Field(default_factory=dict)
    relations: Optional[str] = None
    backends: Optional[list[str]] = Field(default=None, min_length=1)

    @model_validator(mode="before")
    @classmethod
    def _no_per_log_settings(cls, data: Any) -> Any:
        # A setting fitted to one log is judged on that log only: the defaults (or the suite's `config`,
        # the same for every log) are what is measured.
        if isinstance(data, dict) and "config" in data:
            raise ValueError("per-log `config` is not allowed: a log names its file, ring, reader options and "
                             "ground truth; settings go in the suite's `config` (the same for every log)")
        return data


class _SuiteModel(_Strict):
    name: Optional[str] = None
    description: str = ""
    datasets_root: Optional[str] = None
    backends: list[str] = Field(min_length=1)
    config: dict[str, Any] = Field(default_factory=dict)
    backend_config: dict[str, dict[str, Any]] = Field(default_factory=dict)
    logs: list[_LogModel] = Field(min_length=1)


def _loc(loc: tuple) -> str:
    out = ""
    for x in loc:
        out += f"[{x}]" if isinstance(x, int) else (f".{x}" if out else str(x))
    return out


# --- resolved suite ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SimSource:
    scenario: str
    seed: int
    duration_scale: float
    ring: Optional[str]
    overrides: dict[str, Any]


@dataclass(frozen=True)
class FileSource:
    path: Path              # resolved
    path_text: str          # as written in the suite
    ring: Optional[str]
    format: Optional[str]
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class LogSpec:
    name: str
    key: str                        # where it is in the suite file, e.g. "logs[3]"
    description: str
    source: SimSource | FileSource
    relations: Optional[Path]
    relations_text: Optional[str]
    config: dict[str, Any]
    backends: tuple[str, ...]

    @property
    def kind(self) -> str:
        return "sim" if isinstance(self.source, SimSource) else "file"

    def describe(self) -> str:
        s = self.source
        if isinstance(s, SimSource):
            extra = f", duration_scale {s.duration_scale:g}" if s.duration_scale != 1.0 else ""
            extra += f", ring {s.ring}" if s.ring else ""
            extra += f", overrides {s.overrides}" if s.overrides else ""
            return f"simulated {s.scenario}, seed {s.seed}{extra}"
        return s.path_text + (f" (ring {s.ring})" if s.ring else "")


@dataclass(frozen=True)
class Suite:
    name: str
    source: str                     # the file (or "built-in sim (path)")
    description: str
    base_dir: Path
    datasets_root: Path
    backends: tuple[str, ...]
    config: dict[str, Any]
    backend_config: dict[str, dict[str, Any]]
    logs: tuple[LogSpec, ...]

    def overrides_for(self, log: LogSpec, backend: str) -> dict[str, Any]:
        """The merged overrides of a run: suite config, then per back-end, then per log; backend last."""
        return _merge(_merge(_merge(self.config, self.backend_config.get(backend, {})), log.config),
                      {"backend": backend})

    def config_for(self, log: LogSpec, backend: str) -> Config:
        return apply_overrides(Config(), self.overrides_for(log, backend),
                               f"{self.source}: {log.key} with backend {backend}")


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def builtin_suites() -> list[str]:
    """Names of the suites shipped in ``evaluation/suites/``."""
    return sorted(p.stem for p in SUITES_DIR.glob("*.yaml"))


def default_datasets_root() -> Path:
    """``$SONARSLAM_DATASETS``, else ``../shared/datasets`` next to the working directory or the repository."""
    env = os.environ.get("SONARSLAM_DATASETS")
    if env:
        return Path(env).expanduser()
    cands = [Path.cwd().parent / "shared" / "datasets",
             Path(__file__).resolve().parents[1].parent / "shared" / "datasets"]
    return next((c for c in cands if c.is_dir()), cands[-1])


def resolve_suite_path(name_or_path: str | Path) -> Path:
    """A built-in suite name or the path of a suite YAML file."""
    p = Path(name_or_path)
    if p.suffix.lower() in (".yaml", ".yml") or p.exists():
        if not p.exists():
            raise SuiteError(f"suite file {p} does not exist")
        return p
    builtin = SUITES_DIR / f"{name_or_path}.yaml"
    if builtin.exists():
        return builtin
    raise SuiteError(f"unknown suite {str(name_or_path)!r}: not a file, and the built-in suites are "
                     f"{', '.join(builtin_suites())}")


def load_suite(name_or_path: str | Path, datasets_root: Optional[str | Path] = None) -> Suite:
    """Read and validate a suite (file path or built-in name)."""
    p = resolve_suite_path(name_or_path)
    from sonarslam.pipeline.yaml_file import load_yaml_file
    d = load_yaml_file(p, "suite file", SuiteError)
    if not isinstance(d, dict):
        raise SuiteError(f"suite file {p}: the top level must be a mapping, got {type(d).__name__}")
    return suite_from_dict(d, str(p), p.resolve().parent, datasets_root, default_name=p.stem)


def suite_from_dict(d: dict[str, Any], source: str, base_dir: Path,
                    datasets_root: Optional[str | Path] = None, default_name: str = "suite") -> Suite:
    """Validate a suite mapping; ``source`` names it in errors, ``base_dir`` anchors ``./`` paths."""
    from sonarslam.evaluation.sim import SCENARIOS, ScenarioError, sim_params
    from sonarslam.pipeline.readers import READERS
    from sonarslam.pipeline.rings import load_ring

    def err(key: str, msg: str) -> SuiteError:
        return SuiteError(f"{source}: key {key}: {msg}")

    try:
        m = _SuiteModel.model_validate(d)
    except ValidationError as e:
        raise SuiteError("; ".join(f"{source}: key {_loc(x['loc'])}: {x['msg']}" for x in e.errors())) from None

    if datasets_root is not None:
        root = Path(datasets_root).expanduser()
    elif os.environ.get("SONARSLAM_DATASETS"):
        root = Path(os.environ["SONARSLAM_DATASETS"]).expanduser()
    elif m.datasets_root is not None:
        root = (base_dir / m.datasets_root).resolve()
    else:
        root = default_datasets_root()

    def resolve(text: str) -> Path:
        q = Path(text).expanduser()
        if q.is_absolute():
            return q
        if text.startswith("./") or text.startswith("../"):
            return (base_dir / q).resolve()
        return root / q

    known = sorted(BACKENDS)
    for k, b in enumerate(m.backends):
        if b not in BACKENDS:
            raise err(f"backends[{k}]", f"unknown back-end {b!r}: registered back-ends are {', '.join(known)}")
    if len(set(m.backends)) != len(m.backends):
        raise err("backends", f"a back-end is listed twice: {m.backends}")
    for b in m.backend_config:
        if b not in m.backends:
            raise err(f"backend_config.{b}", f"{b!r} is not one of the suite's back-ends {m.backends}")

    def check_config(key: str, over: dict[str, Any]) -> None:
        if "backend" in over:
            raise err(f"{key}.backend", "the suite sets the back-end of each run; list it under backends")
        try:
            apply_overrides(Config(), over, f"{source}: {key}")
        except ConfigError as e:
            raise SuiteError(str(e)) from None

    check_config("config", m.config)
    for b, over in m.backend_config.items():
        check_config(f"backend_config.{b}", over)

    def check_ring(key: str, ring: Optional[str]) -> Optional[str]:
        if ring is None:
            return None
        q = Path(ring)
        text = str((base_dir / q).resolve()) if q.suffix.lower() in (".yaml", ".yml") and not q.is_absolute() else ring
        try:
            load_ring(text)
        except ValueError as e:
            raise err(key, str(e)) from None
        return text

    logs: list[LogSpec] = []
    for k, lg in enumerate(m.logs):
        key = f"logs[{k}]"
        backends = tuple(lg.backends) if lg.backends else tuple(m.backends)
        for n, b in enumerate(backends):
            if b not in m.backends:
                raise err(f"{key}.backends[{n}]", f"{b!r} is not one of the suite's back-ends {m.backends}")
        if (lg.sim is None) == (lg.path is None):
            raise err(key, "a log needs exactly one of `sim` (a simulated scenario) or `path` (a log file)")
        rel_path = resolve(lg.relations) if lg.relations else None
        specs: list[tuple[str, SimSource | FileSource]] = []
        if lg.sim is not None:
            s = lg.sim
            if lg.ring is not None or lg.format is not None or lg.options:
                raise err(key, "`ring`, `format` and `options` belong to file logs; a simulated log takes "
                               "sim.ring and sim.overrides")
            if s.scenario not in SCENARIOS:
                raise err(f"{key}.sim.scenario", f"unknown scenario {s.scenario!r}: known are {', '.join(SCENARIOS)}")
            if s.seed is not None and s.seeds is not None:
                raise err(f"{key}.sim", "give `seed` or `seeds`, not both")
            if not (math.isfinite(s.duration_scale) and 0.0 < s.duration_scale <= 1.0):
                raise err(f"{key}.sim.duration_scale", f"must be in (0, 1], got {s.duration_scale}")
            if s.seeds is not None and any(x < 0 for x in s.seeds):
                raise err(f"{key}.sim.seeds", f"seeds must be non-negative, got {s.seeds}")
            try:
                sim_params(s.scenario, **s.overrides)
            except (ScenarioError, TypeError) as e:
                raise err(f"{key}.sim.overrides", str(e)) from None
            ring = check_ring(f"{key}.sim.ring", s.ring)
            seeds = s.seeds if s.seeds is not None else [s.seed if s.seed is not None else 0]
            base = lg.name or s.scenario
            for seed in seeds:
                name = f"{base}-s{seed}" if (s.seeds is not None or lg.name is None) else base
                specs.append((name, SimSource(s.scenario, int(seed), float(s.duration_scale), ring,
                                              dict(s.overrides))))
        else:
            if lg.format is not None and lg.format not in READERS:
                raise err(f"{key}.format", f"unknown format {lg.format!r}: known formats are "
                                           f"{', '.join(sorted(READERS))}")
            ring = check_ring(f"{key}.ring", lg.ring)
            name = lg.name or Path(lg.path).name.split(".")[0]
            specs.append((name, FileSource(resolve(lg.path), lg.path, ring, lg.format, dict(lg.options))))
        for name, src in specs:
            if not _NAME_RE.match(name):
                raise err(f"{key}.name", f"log name {name!r} may only hold letters, digits, '.', '_', '-' "
                                         f"(it names files of the report)")
            logs.append(LogSpec(name, key, lg.description, src, rel_path, lg.relations, {}, backends))
    seen: dict[str, str] = {}
    for lg in logs:
        if lg.name in seen:
            raise err(f"{lg.key}.name", f"log name {lg.name!r} is used twice (also by {seen[lg.name]})")
        seen[lg.name] = lg.key
    suite = Suite(m.name or default_name, source, m.description, base_dir, root, tuple(m.backends),
                  dict(m.config), {k: dict(v) for k, v in m.backend_config.items()}, tuple(logs))
    for lg in logs:          # every level was valid alone; the merged configs must be valid too
        for b in lg.backends:
            try:
                suite.config_for(lg, b)
            except ConfigError as e:
                raise SuiteError(str(e)) from None
    return suite


# --- metrics -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MetricDef:
    key: str
    label: str
    group: str
    better: Optional[str]     # "low", "high" or None (no best)
    fmt: str = "{:.3f}"


METRICS: tuple[MetricDef, ...] = (
    MetricDef("ate_rmse_m", "ATE RMSE [m]", "trajectory", "low"),
    MetricDef("ate_max_m", "ATE max [m]", "trajectory", "low"),
    MetricDef("rpe_1m_trans_m", "RPE 1 m, translation RMSE [m]", "trajectory", "low"),
    MetricDef("rpe_1m_rot_deg", "RPE 1 m, rotation RMSE [deg]", "trajectory", "low", "{:.2f}"),
    MetricDef("rpe_5m_trans_m", "RPE 5 m, translation RMSE [m]", "trajectory", "low"),
    MetricDef("rpe_5m_rot_deg", "RPE 5 m, rotation RMSE [deg]", "trajectory", "low", "{:.2f}"),
    MetricDef("rel_trans_mean_m", "relation error, translation mean [m]", "relations", "low", "{:.4f}"),
    MetricDef("rel_trans_std_m", "relation error, translation std [m]", "relations", None, "{:.4f}"),
    MetricDef("rel_rot_mean_deg", "relation error, rotation mean [deg]", "relations", "low", "{:.2f}"),
    MetricDef("rel_rot_std_deg", "relation error, rotation std [deg]", "relations", None, "{:.2f}"),
    MetricDef("rel_n", "relations scored", "relations", None, "{:.0f}"),
    MetricDef("rel_n_outside", "relations outside the estimate's time span", "relations", None, "{:.0f}"),
    MetricDef("map_precision", "map precision (1 cell)", "map", "high"),
    MetricDef("map_recall", "map recall (1 cell)", "map", "high"),
    MetricDef("map_f1", "map F1 (1 cell)", "map", "high"),
    MetricDef("map_nearest_truth_m", "mean distance, map wall -> nearest true wall [m]", "map", "low", "{:.3f}"),
    MetricDef("map_nearest_map_m", "mean distance, true wall -> nearest map wall [m]", "map", "low", "{:.3f}"),
    MetricDef("map_cross_entropy", "cross-entropy on observed cells [nats]", "map", "low"),
    MetricDef("map_coverage", "coverage of true walls", "map", "high"),
    MetricDef("readings_used", "readings used", "cost", None, "{:.0f}"),
    MetricDef("time_total_s", "wall time, total [s]", "cost", "low", "{:.2f}"),
    MetricDef("readings_per_s", "readings per second", "cost", "high", "{:.0f}"),
    MetricDef("peak_rss_mb", "peak memory (worker RSS) [MB]", "cost", "low", "{:.0f}"),
    MetricDef("peak_rss_delta_mb", "peak memory added by the run [MB]", "cost", "low", "{:.0f}"),
    MetricDef("tracemalloc_peak_mb", "peak traced memory (tracemalloc) [MB]", "cost", "low", "{:.0f}"),
    MetricDef("rss_start_mb", "worker memory at the start of the run [MB]", "cost", None, "{:.0f}"),
)
METRIC_BY_KEY = {m.key: m for m in METRICS}
# keys whose values vary from run to run (everything else is deterministic)
NONDETERMINISTIC_PREFIXES = ("time_", "readings_per_s", "peak_rss", "tracemalloc")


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
def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def _maxrss_mb() -> float:
    import resource
    # Linux reports KiB (1024 bytes); MB here are 1e6 bytes, as in _rss_mb (dividing KiB by 1e3 under-read
    # the peak by 2.4 % and made it fall below the start RSS of a small run).
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e6


def _fork_available() -> bool:
    import multiprocessing as mp
    return "fork" in mp.get_all_start_methods() and os.path.exists("/proc/self/statm")


def _payload(result) -> dict[str, Any]:
    return {"t": np.asarray(result.t), "poses": np.asarray(result.poses), "grid": result.grid,
            "counts": dict(result.counts), "timings_s": {k: float(v) for k, v in result.timings_s.items()}}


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


def _run_forked(rec, cfg, progress: Callable[[int, int, str], None]) -> tuple[dict, dict]:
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
                    raise _WorkerError(msg[1], msg[2])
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


class _WorkerError(RuntimeError):
    def __init__(self, message: str, tb: str) -> None:
        super().__init__(message)
        self.tb = tb


def _run_inprocess(rec, cfg, progress) -> tuple[dict, dict]:
    import tracemalloc
    from sonarslam.pipeline.run import map_recording
    tracemalloc.start()
    try:
        result = map_recording(rec, cfg, progress)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return _payload(result), {"tracemalloc_peak_mb": peak / 1e6}


def _load(spec: LogSpec):
    if isinstance(spec.source, SimSource):
        from sonarslam.evaluation.sim import simulate
        from sonarslam.pipeline.rings import load_ring
        s = spec.source
        return simulate(s.scenario, seed=s.seed, ring=load_ring(s.ring) if s.ring else None,
                        duration_scale=s.duration_scale, **s.overrides)
    from sonarslam.pipeline.readers import load_recording
    from sonarslam.pipeline.rings import load_ring
    s = spec.source
    return load_recording(s.path, ring=load_ring(s.ring) if s.ring else None, fmt=s.format,
                          options=s.options or None)


def _path_length(poses: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poses[:, :2], axis=0).T))])


def score_run(rec, run: RunResult, cfg: Config, relations: Optional[Relations],
              raster: Optional[tuple[np.ndarray, tuple[int, int]]]) -> None:
    """Fill ``run.metrics`` (and the error-over-distance curve) from its trajectory and map."""
    m = run.metrics
    t, poses, grid = run.t, run.poses, run.grid
    if rec.truth_t is not None:
        try:
            a = metrics.ate(t, poses, rec.truth_t, rec.truth_pose)
            m["ate_rmse_m"], m["ate_max_m"] = a.rmse_m, a.max_m
            for d in (1.0, 5.0):
                r = metrics.rpe(t, poses, rec.truth_t, rec.truth_pose, delta_m=d)
                m[f"rpe_{d:.0f}m_trans_m"] = r.trans_rmse_m
                m[f"rpe_{d:.0f}m_rot_deg"] = math.degrees(r.rot_rmse_rad)
            ts, e, ref = metrics.associate(t, poses, rec.truth_t, rec.truth_pose)
            from sonarslam.factors.se2 import compose
            err = np.hypot(*(compose(np.array(a.alignment), e)[:, :2] - ref[:, :2]).T)
            run.err_dist, run.err_kind = (_path_length(ref), err), "position error after SE(2) alignment [m]"
        except metrics.MetricsError as ex:
            run.notes.append(f"trajectory metrics: {ex}")
    if relations is not None:
        try:
            re_ = relation_errors(relations, t, poses)
            s = re_.summary()
            m.update({"rel_trans_mean_m": s["trans_mean_m"], "rel_trans_std_m": s["trans_std_m"],
                      "rel_rot_mean_deg": s["rot_mean_deg"], "rel_rot_std_deg": s["rot_std_deg"],
                      "rel_n": s["n"], "rel_n_outside": s["n_outside"]})
            if re_.n:
                dist = np.interp(relations.t1[re_.index], rec.odom_t, _path_length(rec.odom_pose))
                o = np.argsort(dist, kind="stable")
                run.err_dist, run.err_kind = (dist[o], re_.trans_m[o]), "relation error, translation [m]"
        except RelationsError as ex:
            run.notes.append(f"relation error: {ex}")
    if raster is not None and grid is not None and not grid.empty:
        mm = metrics.map_prf(grid.thresholded(cfg.grid.occupied_prob, cfg.grid.free_prob), grid.offset,
                             raster[0], raster[1], tolerance_cells=1, cell_size_m=cfg.grid.cell_size_m,
                             probability=grid.probability())
        m.update({"map_precision": mm.precision, "map_recall": mm.recall, "map_f1": mm.f1,
                  "map_nearest_truth_m": mm.mean_nearest_occupied_m, "map_nearest_map_m": mm.mean_nearest_predicted_m,
                  "map_cross_entropy": mm.cross_entropy, "map_coverage": mm.coverage})


def run_suite(suite: Suite, backends: Optional[list[str]] = None, logs: Optional[list[str]] = None,
              progress: Optional[ProgressFn] = None, log: Optional[LogFn] = None,
              isolate: Optional[bool] = None) -> SuiteResult:
    """Run every (log, back-end) of the suite and score it.

    ``backends`` / ``logs``: optional subsets (names); ``progress(done, total, stage)`` counts runs;
    ``log(message)`` receives skips and failures as they happen; ``isolate``: run each back-end in a forked
    worker (default: where fork exists) - needed for a real peak-memory figure.
    """
    prog = progress_or_null(progress)
    say = log or (lambda s: None)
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
    plan = [(lg, [b for b in lg.backends if not backends or b in backends]) for lg in specs]
    total = sum(len(bs) for _, bs in plan)
    use_fork = _fork_available() if isolate is None else bool(isolate)
    memory_method = ("ru_maxrss of a forked worker process per run (peak_rss_mb includes the parent's pages "
                     "at fork; peak_rss_delta_mb is what the run added)" if use_fork else
                     "tracemalloc peak in-process (Python and numpy allocations only)")
    t_start = time.perf_counter()
    done = 0
    out: list[LogResult] = []
    for spec, bnames in plan:
        lr = LogResult(spec, "ok")
        out.append(lr)
        if isinstance(spec.source, FileSource) and not spec.source.path.exists():
            lr.status = "skipped"
            lr.message = (f"dataset {spec.source.path} is absent (datasets root {suite.datasets_root}; "
                          f"set SONARSLAM_DATASETS or --datasets)")
            say(f"{spec.name}: skipped: {lr.message}")
            done += len(bnames)
            prog(done, total, f"{spec.name}: skipped")
            continue
        prog(done, total, f"{spec.name}: loading")
        t0 = time.perf_counter()
        try:
            rec = _load(spec)
        except Exception as e:  # noqa: BLE001 - any reader failure: the log fails, the suite goes on
            lr.status, lr.message = "failed", f"could not load: {type(e).__name__}: {e}"
            say(f"{spec.name}: {lr.message}")
            done += len(bnames)
            prog(done, total, f"{spec.name}: failed")
            continue
        load_s = time.perf_counter() - t0
        lr.info = {"source": spec.describe(), "ring": rec.ring.name, "sensors": len(rec.ring),
                   "readings": int(rec.n_readings), "odometry_messages": int(len(rec.odom_t)),
                   "duration_s": float(rec.duration_s),
                   "odometry_path_m": float(_path_length(rec.odom_pose)[-1]),
                   "ground_truth": rec.truth_t is not None, "world": "world" in rec.metadata,
                   "relations": spec.relations_text, "time_load_s": load_s}
        lr.odom = (rec.odom_t, rec.odom_pose)
        if rec.truth_t is not None:
            lr.truth = (rec.truth_t, rec.truth_pose)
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
                    done += len(bnames)
                    prog(done, total, f"{spec.name}: failed")
                    continue
                lr.info["relations_total"] = len(relations)
        rasters: dict[float, tuple[np.ndarray, tuple[int, int]]] = {}
        world = None
        if "world" in rec.metadata:
            from sonarslam.evaluation.sim.world import World
            world = World.from_metadata(rec.metadata["world"])
            lr.world_segments = np.asarray(rec.metadata["world"]["segments"], dtype=float).reshape(-1, 4)
        for b in bnames:
            overrides = suite.overrides_for(spec, b)
            cfg = suite.config_for(spec, b)
            run = RunResult(b, "ok", overrides=overrides, config=cfg.model_dump(mode="json"))
            lr.runs.append(run)

            def inner(d: int, tot: int, stage: str, _b=b) -> None:
                frac = d / tot if tot else 0.0
                prog(done, total, f"{spec.name} / {_b}: {stage} ({100 * frac:.0f}%)")
            prog(done, total, f"{spec.name} / {b}")
            try:
                payload, mem = (_run_forked if use_fork else _run_inprocess)(rec, cfg, inner)
            except Exception as e:  # noqa: BLE001 - a failing back-end fails its run, not the suite
                run.status, run.message = "failed", f"{type(e).__name__}: {e}" if not isinstance(e, _WorkerError) else str(e)
                say(f"{spec.name} / {b}: failed: {run.message}")
                done += 1
                prog(done, total, f"{spec.name} / {b}: failed")
                continue
            run.t, run.poses, run.grid = payload["t"], payload["poses"], payload["grid"]
            run.timings_s = payload["timings_s"]
            total_s = float(run.timings_s.get("total", float("nan")))
            run.metrics.update({
                "readings_used": int(payload["counts"].get("used", 0)),
                "time_total_s": total_s,
                "readings_per_s": rec.n_readings / total_s if total_s > 0 else float("nan"),
                **{f"time_{k}_s": float(v) for k, v in run.timings_s.items() if k != "total"},
                **mem})
            raster = None
            if world is not None:
                c = cfg.grid.cell_size_m
                if c not in rasters:
                    rasters[c] = world.raster(c)
                raster = rasters[c]
            try:
                score_run(rec, run, cfg, relations, raster)
            except Exception as e:  # noqa: BLE001
                run.notes.append(f"scoring failed: {type(e).__name__}: {e}")
                say(f"{spec.name} / {b}: {run.notes[-1]}")
            done += 1
            prog(done, total, f"{spec.name} / {b}: done")
        del rec
    return SuiteResult(suite, out, time.perf_counter() - t_start, memory_method)
