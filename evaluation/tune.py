"""``sonarslam tune``: fit configuration keys to a suite's logs with ray.tune and Optuna's TPE.

``tune_suite(suite, space, trials)`` runs ``trials`` trials (ray.tune, one CPU each; the search is
``ray.tune.search.optuna.OptunaSearch``, a TPE sampler seeded with ``seed``). A trial maps every log of the
fit set with one back-end (default ``graph``) under the suite's configuration plus the trial's values, and
scores it. The objective, lower is better:

    mean over logs of  error(log) / odometry error(log)

where the error is the Kuemmerle relation error (translation mean) for a log with a relation file and the
ATE RMSE after SE(2) alignment otherwise (simulated logs), and the odometry error is the same measure of
the log's raw odometry: a ratio of 1 is "as good as odometry", and no log dominates by its size. Logs with
neither ground truth nor relations are left out (with a message). A run that fails scores ``FAIL_RATIO``.

``leave_one_out(suite, ...)``: for every group of logs (a simulated scenario, all its seeds together, since
seeds of one scenario are near-copies; a file log alone) tune on the other groups and score the held-out
group with the best configuration found; next to it, the group's score under the configuration fitted on
every log. ``write_tuned`` writes TUNED/: config.yaml (the best, for ``sonarslam map -c``), trials.csv,
trials.json and report.html (``evaluation.tune_report``).

``objective="self"`` (``sonarslam tune --objective self``): the search minimises the held-out readings'
score instead (``HELDOUT_TEXT``; ``evaluation.self_score``), which needs no ground truth, so every log that
loads is scored, with or without truth; the true objective is still reported for the logs that have one
(NaN for a trial mean over a log without). Its Spearman rho with the true objective over 20 trials: 0.83
on four simulated logs, 0.45 on the three Freiburg logs (README, "Cluster runs and tuning").

Seeding: with one trial at a time (``max_concurrent=1``) a seed gives the same trials; with several at once
the sampler sees results in the order they finish, so the trials depend on timing as well.
"""
from __future__ import annotations

import math
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Optional

import numpy as np

from sonarslam.errors import SonarslamError
from sonarslam.pipeline.config import Config, apply_overrides

from .suite_schema import FileSource, LogSpec, SimSource, Suite, SuiteError
from .tune_space import Dimension, overrides

try:                                       # ray[tune] is the `cluster` extra; the module imports without it
    from ray.tune import Callback as _TuneCallback
except ImportError:                        # pragma: no cover - tune_suite then fails on `import ray`
    _TuneCallback = object

FAIL_RATIO = 100.0        # the score of a log whose run failed: far worse than any working configuration
FAIL_HELDOUT = 100.0      # [nats per reading] the held-out score of a failed run (a working one: |x| < ~5)
OBJECTIVE_TEXT = ("mean over logs of error / odometry error (relation error, translation mean, for logs with "
                  "relations; ATE RMSE after SE(2) alignment otherwise)")

SELF_TEXT = ("no ground truth: mean over logs of the map's mean cell entropy / the odometry map's "
             "(evaluation.self_score); reported, not optimised")
HELDOUT_TEXT = ("no ground truth: mean over logs of the odometry's held-out log-likelihood minus the run's "
                "(nats per held-out reading; even time blocks predicted from the odd ones' map and back, "
                "evaluation.self_score.heldout_log_likelihood); lower is better, 0 = as odometry")

ProgressFn = Callable[[int, int, str], None]


def self_rank_correlation(result: "TuneResult", score: str = "self_objective") -> float:
    """Spearman's rho between a no-ground-truth score (the Trial field ``score``: ``self_objective``, the
    entropy ratio, or ``heldout_objective``) and the objective over the trials (NaN if < 3 or constant)."""
    from scipy.stats import spearmanr
    a = np.array([getattr(t, score) for t in result.trials])
    b = np.array([t.objective for t in result.trials])
    if len(a) < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return float("nan")
    return float(spearmanr(a, b).statistic)


class TuneError(SonarslamError):
    """A tuning run that cannot start: nothing to score, too few groups for leave-one-out."""


@dataclass
class Trial:
    number: int
    params: dict[str, Any]
    objective: float
    ratios: dict[str, float]           # by log name
    errors: dict[str, float]           # [m]
    self_objective: float = float("nan")       # the no-ground-truth score (evaluation.self_score), mean
    self_ratios: dict[str, float] = field(default_factory=dict)
    heldout_objective: float = float("nan")    # mean over logs of the held-out likelihood loss (HELDOUT_TEXT)
    heldout: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


@dataclass
class TuneResult:
    backend: str
    seed: int
    logs: list[str]
    trials: list[Trial]
    odometry_errors: dict[str, float]
    objective: str = "truth"             # what the search minimised: "truth" (Trial.objective) or "self"

    @property
    def best(self) -> Trial:
        return min(self.trials, key=lambda t: (optimised(t, self.objective), t.number))


@dataclass
class Fold:
    group: str
    held_out: list[str]
    best_params: dict[str, Any]
    fit_objective: float                 # the fold's best on its own fit logs
    held_out_ratio: float                # the held-out logs under the fold's best
    in_sample_ratio: float               # the held-out logs under the best fitted on every log


# --- one log under one configuration -------------------------------------------------------------------
def log_group(spec: LogSpec) -> str:
    """The leave-one-out group: a simulated log's scenario (every seed together), else the log itself."""
    return spec.source.scenario if isinstance(spec.source, SimSource) else spec.name


OBJECTIVES = ("truth", "self")


def optimised(t: Trial, objective: str) -> float:
    """The value the search minimised for a trial: the true objective, or the held-out score."""
    v = t.heldout_objective if objective == "self" else t.objective
    return v if math.isfinite(v) else math.inf


def loads(spec: LogSpec) -> bool:
    """Whether the no-ground-truth objective can score the log: simulated, or its file exists."""
    return isinstance(spec.source, SimSource) or spec.source.path.exists()


def scorable(spec: LogSpec) -> bool:
    """Whether the objective can score the log: a relation file, or a simulated log (ground truth)."""
    if isinstance(spec.source, SimSource):
        return True
    return spec.relations is not None and spec.relations.exists() and spec.source.path.exists()


_CACHE: dict[tuple, tuple] = {}   # per worker process: (suite source, log) -> (rec, relations, odom error,
#                                   odom MME, odom held-out log-likelihood, is a file log)


def _error(sc) -> float:
    """The true error of a scored run; NaN for a log with neither relations nor ground truth (scored by
    ``--objective self`` only)."""
    if sc.relations is not None:
        return float(sc.relations.summary()["trans_mean_m"])
    if sc.ate is not None:
        return float(sc.ate.rmse_m)
    return float("nan")


def _prepared(suite: Suite, spec: LogSpec):
    """The log, its relations, the odometry's error, mean map entropy and held-out log-likelihood; simulated
    logs stay cached (a trial walks every log), of file logs only the last one."""
    key = (suite.source, spec.name)
    if key not in _CACHE:
        from sonarslam.pipeline.run import map_recording

        from .relations import load_relations
        from .scoring import score_result
        from .self_score import heldout_log_likelihood, mean_map_entropy
        from .suite import _load
        if isinstance(spec.source, FileSource):
            for k in [k for k, v in _CACHE.items() if v[5]]:
                del _CACHE[k]
        rec = _load(spec)
        rel = load_relations(spec.relations) if spec.relations is not None else None
        odom = _error(score_result(rec, rec.odom_t, rec.odom_pose, relations=rel))
        ocfg = suite.config_for(spec, "odometry")
        odom_map = map_recording(rec, ocfg).grid
        odom_ll = heldout_log_likelihood(rec, rec.odom_t, rec.odom_pose, ocfg).mean_ll
        _CACHE[key] = (rec, rel, odom, mean_map_entropy(odom_map.logodds), odom_ll,
                       isinstance(spec.source, FileSource))
    return _CACHE[key][:5]


def score_log(suite: Suite, spec: LogSpec, backend: str, over: dict[str, Any]) -> dict[str, Any]:
    """Map ``spec`` with ``backend`` and the suite's config plus ``over``: its error and the odometry's,
    their ratio, and the no-ground-truth scores: the mean map entropy over the odometry map's, and the
    odometry's held-out log-likelihood minus the run's (``evaluation.self_score``)."""
    from sonarslam.pipeline.run import map_recording

    from .scoring import score_result
    from .self_score import heldout_log_likelihood, mean_map_entropy
    rec, rel, odom, odom_mme, odom_ll = _prepared(suite, spec)
    cfg = apply_overrides(suite.config_for(spec, backend), over, f"trial of {spec.name}")
    try:
        res = map_recording(rec, cfg)
        err = _error(score_result(rec, np.asarray(res.t), np.asarray(res.poses), relations=rel))
        mme = mean_map_entropy(res.grid.logodds)
        ll = heldout_log_likelihood(rec, np.asarray(res.t), np.asarray(res.poses), cfg).mean_ll
    except Exception as e:  # noqa: BLE001 - a configuration that breaks a run scores badly, the search goes on
        return {"error": float("nan"), "odometry_error": odom, "ratio": FAIL_RATIO, "self": FAIL_RATIO,
                "heldout": FAIL_HELDOUT, "note": f"{spec.name}: {type(e).__name__}: {e}"}
    if not math.isfinite(odom):          # no ground truth: no true error (NaN), the run itself worked
        ratio = float("nan")
    else:
        ratio = err / odom if odom > 0 and math.isfinite(err) else FAIL_RATIO
    self_ratio = mme / odom_mme if odom_mme > 0 and math.isfinite(mme) else FAIL_RATIO
    heldout = odom_ll - ll if math.isfinite(ll) and math.isfinite(odom_ll) else FAIL_HELDOUT
    return {"error": err, "odometry_error": odom, "ratio": float(ratio), "self": float(self_ratio),
            "heldout": float(heldout), "note": ""}


def score_logs(suite: Suite, names: list[str], backend: str, over: dict[str, Any]) -> dict[str, dict]:
    by_name = {lg.name: lg for lg in suite.logs}
    return {n: score_log(suite, by_name[n], backend, over) for n in names}


def _trainable(config: dict[str, Any], suite: Suite, names: list[str], backend: str) -> dict[str, Any]:
    from .threads import pin_threads
    pin_threads()
    scores = score_logs(suite, names, backend, overrides(config))
    out: dict[str, Any] = {"objective": float(np.mean([s["ratio"] for s in scores.values()])),
                           "self_objective": float(np.mean([s["self"] for s in scores.values()])),
                           "heldout_objective": float(np.mean([s["heldout"] for s in scores.values()]))}
    for n, s in scores.items():
        out[f"ratio/{n}"], out[f"error/{n}"], out[f"odometry/{n}"] = s["ratio"], s["error"], s["odometry_error"]
        out[f"self/{n}"], out[f"heldout/{n}"] = s["self"], s["heldout"]
    out["notes"] = "; ".join(s["note"] for s in scores.values() if s["note"])
    return out


# --- the search ----------------------------------------------------------------------------------------
def fit_logs(suite: Suite, logs: Optional[list[str]] = None, say: Callable[[str], None] = lambda s: None,
             objective: str = "truth") -> list[str]:
    """The logs the objective scores (a subset by name, else all), in suite order; others are reported.
    ``objective="self"`` scores every log that loads."""
    names = {lg.name for lg in suite.logs}
    bad = [n for n in logs or [] if n not in names]
    if bad:
        raise SuiteError(f"{suite.source}: log(s) {bad} not in the suite; its logs are {sorted(names)}")
    out = []
    for lg in suite.logs:
        if logs and lg.name not in logs:
            continue
        if scorable(lg) or (objective == "self" and loads(lg)):
            out.append(lg.name)
        else:
            why = ("its file is absent" if isinstance(lg.source, FileSource) and not lg.source.path.exists()
                   else "no relation file and no ground truth; --objective self scores it")
            say(f"{lg.name}: not scored by the objective ({why})")
    if not out:
        raise TuneError(f"{suite.source}: no log the objective can score (a simulated log, or a log file "
                        "with a relation file; with --objective self, any log file that exists)")
    return out


_PROGRESS: dict[int, tuple[ProgressFn, int, str]] = {}   # driver side: callback key -> (progress, total, label)


class _Progress(_TuneCallback):
    """A ray.tune callback counting finished trials into ``progress(done, total, stage)``. ray.tune pickles
    its callbacks with the run, so the callback holds a key into ``_PROGRESS``, not the function."""

    def __init__(self, progress: ProgressFn, total: int, label: str) -> None:
        self.key, self.done = len(_PROGRESS), 0
        _PROGRESS[self.key] = (progress, total, label)

    def on_trial_complete(self, iteration, trials, trial, **info):
        self.done += 1
        fn, tot, lab = _PROGRESS[self.key]
        fn(self.done, tot, f"{lab}: trial {self.done} of {tot}")

    def on_trial_error(self, iteration, trials, trial, **info):
        self.on_trial_complete(iteration, trials, trial)


def tune_suite(suite: Suite, space: list[Dimension], trials: int, backend: str = "graph", seed: int = 0,
               logs: Optional[list[str]] = None, max_concurrent: Optional[int] = None,
               progress: Optional[ProgressFn] = None, say: Callable[[str], None] = lambda s: None,
               label: str = "tune", objective: str = "truth") -> TuneResult:
    """``trials`` trials of ``space`` on ``logs`` (default: every scorable log); Ray must be initialised
    (``evaluation.ray_runner.init_ray``)."""
    from ray import tune
    from ray.tune.search.optuna import OptunaSearch
    if trials < 1:
        raise TuneError(f"--trials must be >= 1, got {trials}")
    if backend not in suite.backends:
        raise SuiteError(f"{suite.source}: back-end {backend!r} is not one of the suite's {list(suite.backends)}")
    if objective not in OBJECTIVES:
        raise TuneError(f"--objective {objective!r}: one of {', '.join(OBJECTIVES)}")
    names = fit_logs(suite, logs, say, objective)
    storage = tempfile.mkdtemp(prefix="sonarslam-tune-")
    try:
        searcher = OptunaSearch(metric="heldout_objective" if objective == "self" else "objective",
                                mode="min", seed=seed)
        cb = [_Progress(progress, trials, label)] if progress else []
        tuner = tune.Tuner(
            tune.with_resources(tune.with_parameters(_trainable, suite=suite, names=names, backend=backend),
                                {"cpu": 1}),
            param_space={d.key: d.ray() for d in space},
            tune_config=tune.TuneConfig(search_alg=searcher, num_samples=trials, max_concurrent_trials=max_concurrent),
            run_config=tune.RunConfig(name="tune", storage_path=storage, verbose=0, callbacks=cb))
        grid = tuner.fit()
        out = []
        for r in grid:
            if r.error is not None or r.metrics is None or "objective" not in r.metrics:
                say(f"a trial failed: {r.error}")
                continue
            m = r.metrics
            out.append((len(out), Trial(
                0, {d.key: r.config[d.key] for d in space}, float(m["objective"]),
                {n: float(m[f"ratio/{n}"]) for n in names}, {n: float(m[f"error/{n}"]) for n in names},
                float(m["self_objective"]), {n: float(m[f"self/{n}"]) for n in names},
                float(m["heldout_objective"]), {n: float(m[f"heldout/{n}"]) for n in names},
                [m["notes"]] if m.get("notes") else [])))
            odometry = {n: float(m[f"odometry/{n}"]) for n in names}
    finally:
        shutil.rmtree(storage, ignore_errors=True)
    if not out:
        raise TuneError("every trial failed")
    for k, (_, t) in enumerate(out):       # the result grid lists the trials in the order they were created
        t.number = k
    return TuneResult(backend, seed, names, [t for _, t in out], odometry, objective)


def leave_one_out(suite: Suite, space: list[Dimension], trials: int, full: TuneResult, backend: str = "graph",
                  seed: int = 0, max_concurrent: Optional[int] = None, progress: Optional[ProgressFn] = None,
                  say: Callable[[str], None] = lambda s: None) -> list[Fold]:
    """One fold per group of ``full.logs``: tune on the others, score the group with that fold's best."""
    import ray
    by_name = {lg.name: lg for lg in suite.logs}
    groups: dict[str, list[str]] = {}
    for n in full.logs:
        groups.setdefault(log_group(by_name[n]), []).append(n)
    if len(groups) < 2:
        raise TuneError(f"leave-one-out needs logs of two groups at least (scenarios or files), got {list(groups)}")
    remote = ray.remote(num_cpus=1)(score_logs)
    best = full.best
    folds = []
    for g, held in groups.items():
        fit = [n for n in full.logs if n not in held]
        res = tune_suite(suite, space, trials, backend, seed, fit, max_concurrent, progress, say,
                         label=f"leave out {g}", objective=full.objective)
        b = res.best
        scores = ray.get(remote.remote(suite, held, backend, overrides(b.params)))
        folds.append(Fold(g, held, b.params, optimised(b, full.objective),
                          float(np.mean([s["ratio"] for s in scores.values()])),
                          float(np.mean([best.ratios[n] for n in held]))))
    return folds


# --- output --------------------------------------------------------------------------------------------
def best_config(suite: Suite, result: TuneResult) -> Config:
    """The suite's configuration for the tuned back-end with the best trial's values."""
    spec = next(lg for lg in suite.logs if lg.name == result.logs[0])
    return apply_overrides(suite.config_for(spec, result.backend), overrides(result.best.params), "best trial")


def write_tuned(out_dir, suite: Suite, space: list[Dimension], result: TuneResult,
                folds: Optional[list[Fold]] = None, elapsed_s: float = float("nan")) -> None:
    """TUNED/: config.yaml, trials.csv, trials.json, report.html (+ its PNG figures)."""
    import csv
    import json
    from pathlib import Path

    from sonarslam.pipeline.config import dump_config

    from .tune_report import write_report
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.yaml").write_text(dump_config(best_config(suite, result)))
    keys = [d.key for d in space]
    with (out / "trials.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["trial", "objective", "self_objective", "heldout_objective", *keys,
                    *(f"ratio/{n}" for n in result.logs), *(f"error_m/{n}" for n in result.logs),
                    *(f"self/{n}" for n in result.logs), *(f"heldout/{n}" for n in result.logs)])
        for t in result.trials:
            w.writerow([t.number, repr(t.objective), repr(t.self_objective), repr(t.heldout_objective),
                        *(t.params[k] for k in keys), *(repr(t.ratios[n]) for n in result.logs),
                        *(repr(t.errors[n]) for n in result.logs), *(repr(t.self_ratios[n]) for n in result.logs),
                        *(repr(t.heldout[n]) for n in result.logs)])
    doc = {"suite": suite.name, "suite_source": suite.source, "backend": result.backend, "seed": result.seed,
           "objective": OBJECTIVE_TEXT, "optimised": result.objective, "space": [{"key": d.key, d.kind: list(d.values)} for d in space],
           "logs": result.logs, "odometry_error_m": result.odometry_errors, "elapsed_s": elapsed_s,
           "best": {"trial": result.best.number, "objective": result.best.objective, "params": result.best.params},
           "self_objective": SELF_TEXT, "self_rank_correlation": self_rank_correlation(result),
           "heldout_objective": HELDOUT_TEXT,
           "heldout_rank_correlation": self_rank_correlation(result, "heldout_objective"),
           "trials": [{"trial": t.number, "objective": t.objective, "params": t.params, "ratios": t.ratios,
                       "errors_m": t.errors, "self_objective": t.self_objective, "self_ratios": t.self_ratios,
                       "heldout_objective": t.heldout_objective, "heldout": t.heldout,
                       "notes": t.notes} for t in result.trials],
           "leave_one_out": [vars(fd) for fd in folds] if folds else None}
    (out / "trials.json").write_text(json.dumps(doc, indent=1, default=str) + "\n")
    write_report(out, suite, space, result, folds)


def run_tune(suite_name: str, output, space_path=None, trials: int = 20, backend: str = "graph", seed: int = 0,
             cv: Optional[str] = None, address: Optional[str] = None, num_cpus: Optional[int] = None,
             datasets=None, max_concurrent: Optional[int] = None, progress: Optional[ProgressFn] = None,
             say: Callable[[str], None] = lambda s: None,
             logs: Optional[list[str]] = None, objective: str = "truth") -> tuple[TuneResult, Optional[list[Fold]]]:
    """The ``tune`` command as a library call: load, start or join Ray, tune (and cross-validate), write.
    ``logs``: a subset of the suite's logs by name."""
    import ray

    from .ray_runner import init_ray
    from .suite_schema import load_suite
    from .threads import pin_threads
    from .tune_space import load_space
    if cv not in (None, "leave-one-out"):
        raise TuneError(f"--cv {cv!r}: the only scheme is leave-one-out")
    if objective not in OBJECTIVES:
        raise TuneError(f"--objective {objective!r}: one of {', '.join(OBJECTIVES)}")
    space = load_space(space_path)
    suite = load_suite(suite_name, datasets_root=datasets)
    pin_threads()
    started = init_ray(address, num_cpus)
    t0 = time.perf_counter()
    try:
        full = tune_suite(suite, space, trials, backend, seed, logs, max_concurrent, progress, say,
                          objective=objective)
        folds = leave_one_out(suite, space, trials, full, backend, seed, max_concurrent, progress, say) if cv else None
    finally:
        if started:
            ray.shutdown()
    write_tuned(output, suite, space, full, folds, time.perf_counter() - t0)
    return full, folds


__all__ = ["FAIL_RATIO", "OBJECTIVES", "Fold", "Trial", "TuneError", "TuneResult", "leave_one_out", "log_group", "run_tune",
           "score_log", "tune_suite", "write_tuned"]
