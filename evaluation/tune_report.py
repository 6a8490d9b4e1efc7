"""TUNED/report.html: the tuning run in one page.

Figures (PNG beside the page): the objective of each trial in the order the trials started with the best so
far; each searched parameter against the objective. Tables: the best trial, each log's error and ratio
under it, the Spearman rank correlation of each parameter with the objective over the trials (a cheap
stand-in for an importance: it sees monotone effects only; a choice is ranked by its position in the list),
and for ``--cv leave-one-out`` the in-sample and held-out score of each group side by side.
"""
from __future__ import annotations

import html
import math
from pathlib import Path
from typing import Optional

import numpy as np

from .report_figures import _figure, _png
from .suite_schema import Suite
from .tune import HELDOUT_TEXT, OBJECTIVE_TEXT, SELF_TEXT, Fold, TuneResult, self_rank_correlation
from .tune_space import Dimension


def _numeric(d: Dimension, values: list) -> np.ndarray:
    if d.kind == "choice":
        index = {repr(v): k for k, v in enumerate(d.values)}
        return np.array([index[repr(v)] for v in values], dtype=float)
    return np.asarray(values, dtype=float)


def _optimised(result: TuneResult) -> np.ndarray:
    """What the search minimised, per trial: the objective, or the held-out score (``--objective self``)."""
    return np.array([t.heldout_objective if result.objective == "self" else t.objective for t in result.trials])


def _label(result: TuneResult) -> str:
    return ("held-out score (odometry's log-lik. - run's)" if result.objective == "self"
            else "objective (error / odometry error)")


def rank_correlations(space: list[Dimension], result: TuneResult) -> dict[str, float]:
    """Spearman's rho of each parameter with what the search minimised over the trials (NaN where a side
    is constant)."""
    from scipy.stats import spearmanr
    obj = _optimised(result)
    out = {}
    for d in space:
        x = _numeric(d, [t.params[d.key] for t in result.trials])
        out[d.key] = (float(spearmanr(x, obj).statistic) if len(obj) > 2 and np.ptp(x) > 0 and np.ptp(obj) > 0
                      else float("nan"))
    return out


def _objective_png(result: TuneResult) -> bytes:
    fig = _figure(7.0, 3.2)
    ax = fig.add_subplot()
    n = [t.number for t in result.trials]
    obj = _optimised(result)
    ax.plot(n, obj, "o", ms=4, color="#4e79a7", label="trial")
    ax.step(n, np.fmin.accumulate(obj), where="post", color="#e15759", label="best so far")
    ax.axhline(0.0 if result.objective == "self" else 1.0, color="0.5", lw=0.8, ls="--", label="odometry")
    ax.set_xlabel("trial (order started)")
    ax.set_ylabel(_label(result))
    ax.legend(loc="upper right", fontsize=8)
    return _png(fig)


def _params_png(space: list[Dimension], result: TuneResult) -> bytes:
    cols = min(3, len(space))
    rows = math.ceil(len(space) / cols)
    fig = _figure(3.0 * cols, 2.4 * rows)
    obj = _optimised(result)
    for k, d in enumerate(space):
        ax = fig.add_subplot(rows, cols, k + 1)
        x = _numeric(d, [t.params[d.key] for t in result.trials])
        ax.plot(x, obj, "o", ms=4, color="#59a14f")
        if d.kind == "loguniform":
            ax.set_xscale("log")
        if d.kind == "choice":
            ax.set_xticks(range(len(d.values)), [str(v) for v in d.values])
        ax.set_title(d.key, fontsize=8)
        ax.set_ylabel(_label(result), fontsize=7)
    return _png(fig)


def _fmt(v) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else (
        f"{v:.4g}" if isinstance(v, float) else html.escape(str(v)))


def _table(head: list[str], rows: list[list]) -> str:
    th = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    body = "".join("<tr>" + "".join(f"<td>{_fmt(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{th}</tr>{body}</table>"


def write_report(out: Path, suite: Suite, space: list[Dimension], result: TuneResult,
                 folds: Optional[list[Fold]] = None) -> None:
    (out / "objective.png").write_bytes(_objective_png(result))
    (out / "parameters.png").write_bytes(_params_png(space, result))
    best = result.best
    rho = rank_correlations(space, result)
    parts = [
        f"<h1>sonarslam tune: {html.escape(suite.name)}</h1>",
        f"<p>Back-end {html.escape(result.backend)}, {len(result.trials)} trials (Optuna TPE through ray.tune, "
        f"seed {result.seed}). Objective: {html.escape(OBJECTIVE_TEXT)}; lower is better.</p>",
        (f"<p>Searched with <code>--objective self</code>: the trials were ranked by the score without ground "
         f"truth, {html.escape(HELDOUT_TEXT)}; the figures and the best trial follow it.</p>"
         if result.objective == "self" else ""),
        "<h2>Best trial</h2>",
        _table(["trial", "objective", "held-out score"] + [d.key for d in space],
               [[best.number, best.objective, best.heldout_objective] + [best.params[d.key] for d in space]]),
        "<p>Its configuration: <a href=\"config.yaml\">config.yaml</a> (<code>sonarslam map LOG -c "
        "config.yaml</code>); every trial: <a href=\"trials.csv\">trials.csv</a>, "
        "<a href=\"trials.json\">trials.json</a>.</p>",
        _table(["log", "error [m]", "odometry error [m]", "ratio"],
               [[n, best.errors[n], result.odometry_errors[n], best.ratios[n]] for n in result.logs]),
        "<h2>Objective over trials</h2><img src=\"objective.png\" alt=\"objective over trials\">",
        "<h2>Each parameter against the objective</h2><img src=\"parameters.png\" alt=\"parameters\">",
        "<h2>Rank correlation with the objective</h2>",
        "<p>Spearman's rho over the trials (negative: larger values, lower error). Monotone effects only.</p>",
        _table(["parameter", "rho"], [[k, v] for k, v in rho.items()]),
    ]
    parts += ["<h2>Scores without ground truth</h2>",
              "<p>Spearman's rho of each with the objective over these trials (1: it ranks the trials as the "
              "true error does).</p>",
              _table(["score", "rho"], [[SELF_TEXT, self_rank_correlation(result)],
                                        [HELDOUT_TEXT, self_rank_correlation(result, "heldout_objective")]])]
    if folds:
        parts += ["<h2>Leave one out</h2>",
                  "<p>Each group (a scenario with all its seeds, or a log file) held out: tuned on the others "
                  "with the same number of trials, then scored. In-sample: the group under the configuration "
                  "fitted on every log.</p>",
                  _table(["held out", "logs", "in-sample ratio", "held-out ratio", "fold's fit objective"],
                         [[f.group, ", ".join(f.held_out), f.in_sample_ratio, f.held_out_ratio, f.fit_objective]
                          for f in folds])]
    style = ("body{font-family:sans-serif;max-width:1000px;margin:auto}table{border-collapse:collapse;"
             "margin:0.5em 0}td,th{border:1px solid #ccc;padding:2px 6px;font-size:13px}img{max-width:100%}")
    page = (f"<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>tune {html.escape(suite.name)}</title>"
            f"<style>{style}</style></head><body>{''.join(parts)}</body></html>\n")
    (out / "report.html").write_text(page)
