"""Leave-one-log-out check of the odometry noise model fitted to relation files.

The model (``factors.odometry.OdometryNoise``, GraphConfig's ``odometry_*`` keys): over a stretch of path
``d`` [m] with summed absolute rotation ``r`` [rad],

    var_x = var_y = floor_xy^2 + a * d            var_yaw = floor_yaw^2 + b * d + c * r

Samples: every relation of a log's relation file whose stamps lie inside the odometry and that spans less
than ``max_path_m`` (3 m) of odometry path gives one error, ref^-1 (odo(t1)^-1 odo(t2)), the odometry's
relative motion against the relation's; ``d`` and ``r`` are measured along the (despiked) odometry between
the two stamps.

Fit: maximum likelihood with each error Gaussian and zero mean (the squared xy error is var_xy times a
chi-square with 2 degrees of freedom, the squared yaw error var_yaw times one with 1), by iteratively
reweighted least squares on the squared errors (the Fisher scoring of a gamma GLM with identity link),
every coefficient >= 0 (the best of the fits with each subset of the coefficients held at 0) and the
floors >= 1e-5 (m, rad).

Leave one log out: for each log, the model is fitted on the others and scored on it by the normalised
error NEES = e^T Sigma^-1 e (3 degrees of freedom; mean 3 and 95 % within 7.815 when the model is right),
next to the fit on all logs (in-sample for the held-out log), the current defaults (``OdometryNoise()``) and
the values fitted on intel in evaluation/suites/real.yaml. Beside it, the systematic heading drift
(``yaw_drift``, deg per metre of path) of each log and the one fitted on the others: the noise model takes
errors as zero-mean, so a drift shows up as variance there. ``folds`` is the generic leave-one-out loop
(any fit, any score) for other numbers fitted to logs.

``python -m sonarslam.evaluation.loo`` prints the table for the Freiburg logs (intel, aces, fr079 under
the datasets root: ``--datasets``, else ``$SONARSLAM_DATASETS``; README.md, "Datasets").
"""
from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from sonarslam.factors.odometry import OdometryNoise, path_increments
from sonarslam.factors.se2 import between, interpolate_poses, wrap_angle

from .reference import despiked
from .relations import Relations
from sonarslam.errors import SonarslamError

CHI2_95_3DOF = 7.814727903251178      # chi-square 0.95 quantile, 3 degrees of freedom
FLOOR_MIN = 1e-5                      # smallest floor sigma a fit returns [m or rad]
# evaluation/suites/real.yaml's odometry block, fitted on intel.relations (2026-12-13), floors at the defaults
REAL_YAML_INTEL = OdometryNoise(xy_var_m2_per_m=2.5e-3, yaw_var_rad2_per_m=4.0e-4, yaw_var_rad2_per_rad=7.0e-3)


class LooError(SonarslamError):
    """Inputs the fit or the leave-one-out report cannot use."""


@dataclass(frozen=True)
class OdometrySamples:
    """Odometry-against-relation errors of one log: (K, 3) [m, m, rad], path (K,) [m], rotation (K,) [rad]."""
    name: str
    error: np.ndarray
    path_m: np.ndarray
    rot_rad: np.ndarray

    def __len__(self) -> int:
        return len(self.path_m)


def relation_samples(rel: Relations, odom_t: np.ndarray, odom_pose: np.ndarray, max_path_m: float = 3.0,
                     despike: bool = True, name: Optional[str] = None) -> OdometrySamples:
    """The odometry's error on every relation spanning less than ``max_path_m`` of odometry path."""
    t = np.asarray(odom_t, dtype=float).reshape(-1)
    p = np.asarray(odom_pose, dtype=float)
    if p.shape != (len(t), 3) or len(t) < 2 or np.any(np.diff(t) <= 0):
        raise LooError(f"{rel.source}: odometry must be (M,) strictly increasing stamps and (M, 3) poses, M >= 2")
    if despike:
        t, p = despiked(t, p)
    cum_d, cum_r = path_increments(p)
    inside = (np.minimum(rel.t1, rel.t2) >= t[0]) & (np.maximum(rel.t1, rel.t2) <= t[-1])
    d = np.abs(np.interp(rel.t2, t, cum_d) - np.interp(rel.t1, t, cum_d))
    r = np.abs(np.interp(rel.t2, t, cum_r) - np.interp(rel.t1, t, cum_r))
    k = np.flatnonzero(inside & (d < max_path_m))
    z = between(interpolate_poses(rel.t1[k], t, p), interpolate_poses(rel.t2[k], t, p))
    e = between(rel.motion[k], z)
    return OdometrySamples(name or rel.source, e, d[k], r[k])


def _concat(samples: Sequence[OdometrySamples]) -> OdometrySamples:
    if not samples or sum(len(s) for s in samples) == 0:
        raise LooError("no samples to fit (no relation spans less than the path limit inside the odometry)")
    return OdometrySamples("+".join(s.name for s in samples), np.concatenate([s.error for s in samples]),
                           np.concatenate([s.path_m for s in samples]),
                           np.concatenate([s.rot_rad for s in samples]))


def _irls(X: np.ndarray, y: np.ndarray, iters: int = 100) -> np.ndarray:
    """Fisher scoring for E[y] = X beta with Var(y) proportional to (X beta)^2 (gamma GLM, identity link)."""
    v_min = FLOOR_MIN ** 2
    beta = np.linalg.lstsq(X, y, rcond=None)[0]
    for _ in range(iters):
        v = np.maximum(X @ beta, v_min)
        w = 1.0 / v
        new = np.linalg.lstsq(X * w[:, None], y * w, rcond=None)[0]
        if np.allclose(new, beta, rtol=1e-10, atol=1e-14):
            beta = new
            break
        beta = new
    return beta


def _nll(v: np.ndarray, y: np.ndarray, dof: int) -> float:
    """Negative log-likelihood (constants dropped) of y = s / dof with s / v ~ chi-square(dof)."""
    return float(0.5 * dof * np.sum(np.log(v) + y / v))


def _fit_variance(X: np.ndarray, y: np.ndarray, dof: int) -> np.ndarray:
    """Maximum-likelihood beta >= 0 (column 0 the floor, >= FLOOR_MIN^2) of var = X beta."""
    v_min = FLOOR_MIN ** 2
    best, best_nll = None, math.inf
    cols = range(1, X.shape[1])
    for r in range(len(cols) + 1):
        for free in itertools.combinations(cols, r):
            for floor_free in (True, False):
                use = ([0] if floor_free else []) + list(free)
                beta = np.zeros(X.shape[1])
                if not floor_free:
                    beta[0] = v_min
                if use:
                    beta[use] = _irls(X[:, use], y - X[:, 0] * beta[0])
                if np.any(beta[1:] < 0) or beta[0] < v_min * (1 - 1e-9):
                    continue
                v = X @ beta
                if np.any(v <= 0):
                    continue
                nll = _nll(v, y, dof)
                if nll < best_nll - 1e-9:
                    best, best_nll = beta, nll
    if best is None:
        raise LooError("the variance fit found no non-negative solution")
    return best


def fit_noise(samples: OdometrySamples | Sequence[OdometrySamples]) -> OdometryNoise:
    """The maximum-likelihood ``OdometryNoise`` of the samples (module docstring)."""
    s = _concat([samples] if isinstance(samples, OdometrySamples) else list(samples))
    ones = np.ones(len(s))
    bxy = _fit_variance(np.c_[ones, s.path_m], (s.error[:, 0] ** 2 + s.error[:, 1] ** 2) / 2.0, 2)
    byaw = _fit_variance(np.c_[ones, s.path_m, s.rot_rad], wrap_angle(s.error[:, 2]) ** 2, 1)
    return OdometryNoise(floor_xy_m=float(math.sqrt(bxy[0])), xy_var_m2_per_m=float(bxy[1]),
                         floor_yaw_rad=float(math.sqrt(byaw[0])), yaw_var_rad2_per_m=float(byaw[1]),
                         yaw_var_rad2_per_rad=float(byaw[2]))


def nees_stats(samples: OdometrySamples, noise: OdometryNoise) -> dict:
    """Normalised error of the samples under a noise model: mean NEES (3 dof, ideal 3), its xy (ideal 2)
    and yaw (ideal 1) parts, the fraction within the 95 % chi-square bound (ideal 0.95), mean NLL."""
    vxy = noise.floor_xy_m ** 2 + noise.xy_var_m2_per_m * samples.path_m
    vyaw = (noise.floor_yaw_rad ** 2 + noise.yaw_var_rad2_per_m * samples.path_m
            + noise.yaw_var_rad2_per_rad * samples.rot_rad)
    nxy = (samples.error[:, 0] ** 2 + samples.error[:, 1] ** 2) / vxy
    nyaw = wrap_angle(samples.error[:, 2]) ** 2 / vyaw
    nees = nxy + nyaw
    nll = 0.5 * (nees + 2 * np.log(vxy) + np.log(vyaw) + 3 * math.log(2 * math.pi))
    return {"n": int(len(nees)), "nees_mean": float(nees.mean()), "nees_xy_mean": float(nxy.mean()),
            "nees_yaw_mean": float(nyaw.mean()), "within_95": float(np.mean(nees <= CHI2_95_3DOF)),
            "nll_mean": float(nll.mean())}


def yaw_drift(samples: OdometrySamples | Sequence[OdometrySamples]) -> float:
    """The systematic heading drift [rad per metre of path] of the odometry: the least-squares slope
    through 0 of the yaw error (odometry minus relation) against the path. Not part of the noise model
    (which takes every error as zero-mean); reported so a drift that differs per log is seen."""
    s = _concat([samples] if isinstance(samples, OdometrySamples) else list(samples))
    d = s.path_m
    if not np.any(d > 0):
        return float("nan")
    return float(np.sum(wrap_angle(s.error[:, 2]) * d) / np.sum(d * d))


def folds(items: Sequence, fit, score, baselines: Optional[dict] = None) -> list[dict]:
    """Generic leave-one-out over ``items`` (one per log): for each, ``fit(the others)`` and
    ``score(item, model)`` for that fold's model, the model fitted on all items, and each baseline model.
    Returns one dict per item: ``{"held_out": index, "fit": model, "scores": {name: score}}``."""
    if len(items) < 2:
        raise LooError(f"leave-one-out needs at least 2 logs, got {len(items)}")
    all_fit = fit(list(items))
    out = []
    for k, held in enumerate(items):
        model = fit([x for i, x in enumerate(items) if i != k])
        scores = {"fold_fit": score(held, model), "all_logs_fit": score(held, all_fit)}
        scores.update({name: score(held, m) for name, m in (baselines or {}).items()})
        out.append({"held_out": k, "fit": model, "scores": scores})
    return out


def leave_one_out(logs: Sequence[OdometrySamples]) -> dict:
    """Per held-out log: the fit on the others and the NEES statistics on it of that fit, the fit on all
    logs, the defaults and real.yaml's intel fit; plus each log's own fit."""
    names = [s.name for s in logs]
    if len(set(names)) != len(names):
        raise LooError(f"log names must be unique, got {names}")
    base = {"defaults": OdometryNoise(), "real_yaml_intel": REAL_YAML_INTEL}
    noise = folds(logs, fit_noise, nees_stats, base)
    drift = folds(logs, yaw_drift, lambda held, b: {"own": yaw_drift(held), "model": b})
    out_folds = [{"held_out": logs[f["held_out"]].name, "n": len(logs[f["held_out"]]), "fit": asdict(f["fit"]),
                  "scores": f["scores"],
                  "yaw_drift_rad_per_m": {"held_out_own": d["scores"]["fold_fit"]["own"],
                                          "fitted_on_others": d["fit"]}}
                 for f, d in zip(noise, drift)]
    return {"all_logs_fit": asdict(fit_noise(logs)),
            "own_fit": {s.name: asdict(fit_noise(s)) for s in logs}, "folds": out_folds,
            "defaults": asdict(OdometryNoise()), "real_yaml_intel": asdict(REAL_YAML_INTEL)}


FREIBURG = ("intel", "aces", "fr079")


def freiburg_samples(root: Path, names: Sequence[str] = FREIBURG, max_path_m: float = 3.0) -> list[OdometrySamples]:
    """Samples of the Freiburg logs under ``root`` (freiburg/NAME/NAME.orig.bag and NAME.relations)."""
    from sonarslam.pipeline.readers import load_recording
    from .relations import load_relations
    out = []
    for n in names:
        bag = root / "freiburg" / n / f"{n}.orig.bag"
        relp = root / "freiburg" / n / f"{n}.relations"
        for p in (bag, relp):
            if not p.exists():
                raise LooError(f"{p} is absent (set --datasets or SONARSLAM_DATASETS to the datasets folder)")
        rec = load_recording(bag)
        out.append(relation_samples(load_relations(relp), rec.odom_t, rec.odom_pose, max_path_m, name=n))
    return out


PARAMS = (("floor_xy_m", "{:.4f}"), ("xy_var_m2_per_m", "{:.2e}"), ("floor_yaw_rad", "{:.4f}"),
          ("yaw_var_rad2_per_m", "{:.2e}"), ("yaw_var_rad2_per_rad", "{:.2e}"))


def format_report(rep: dict) -> str:
    """The report as two plain-text tables: fitted parameters, then held-out scores."""
    lines = ["fitted odometry noise (var_xy = floor_xy^2 + a d, var_yaw = floor_yaw^2 + b d + c |rot|)",
             f"{'fit':<24}" + "".join(f"{k:>22}" for k, _ in PARAMS)]

    def prow(label: str, p: dict) -> None:
        lines.append(f"{label:<24}" + "".join(f"{f.format(p[k]):>22}" for k, f in PARAMS))
    for f in rep["folds"]:
        prow(f"without {f['held_out']}", f["fit"])
    prow("all logs", rep["all_logs_fit"])
    for name, p in rep["own_fit"].items():
        prow(f"{name} alone", p)
    prow("defaults", rep["defaults"])
    prow("real.yaml (intel fit)", rep["real_yaml_intel"])
    lines += ["", "held-out log: mean NEES (3 dof, ideal 3) / fraction within chi2 95 % (ideal 0.95) / mean NLL",
              f"{'held out':<10}{'n':>6}" + "".join(f"{c:>28}" for c in
                                                    ("fold fit", "all-logs fit", "defaults", "real.yaml (intel)"))]
    for f in rep["folds"]:
        cells = []
        for key in ("fold_fit", "all_logs_fit", "defaults", "real_yaml_intel"):
            s = f["scores"][key]
            cells.append(f"{s['nees_mean']:.2f} / {s['within_95']:.3f} / {s['nll_mean']:.2f}")
        lines.append(f"{f['held_out']:<10}{f['n']:>6}" + "".join(f"{c:>28}" for c in cells))
    lines += ["", "systematic heading drift (odometry minus relation, LS slope on path) [deg/m]: not in the model",
              f"{'log':<10}{'own':>10}{'fitted on the others':>24}"]
    for f in rep["folds"]:
        d = f["yaw_drift_rad_per_m"]
        lines.append(f"{f['held_out']:<10}{math.degrees(d['held_out_own']):>10.3f}"
                     f"{math.degrees(d['fitted_on_others']):>24.3f}")
    return "\n".join(lines) + "\n"


def main(argv: Optional[Sequence[str]] = None) -> int:
    import argparse
    import json
    import sys
    from .datasets import default_datasets_root
    ap = argparse.ArgumentParser(prog="python -m sonarslam.evaluation.loo", description=__doc__.split("\n")[0])
    ap.add_argument("--datasets", type=Path, default=None, help="datasets root (default $SONARSLAM_DATASETS; "
                                                                "README.md, \"Datasets\")")
    ap.add_argument("--max-path-m", type=float, default=3.0, help="use relations spanning less path [m]")
    ap.add_argument("--json", action="store_true", help="print the report as JSON")
    a = ap.parse_args(argv)
    try:
        if not a.max_path_m > 0:
            raise LooError(f"--max-path-m must be > 0, got {a.max_path_m}")
        rep = leave_one_out(freiburg_samples(a.datasets or default_datasets_root(), max_path_m=a.max_path_m))
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    rep["max_path_m"] = a.max_path_m
    print(json.dumps(rep, indent=2) if a.json else format_report(rep), end="" if not a.json else "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["LooError", "OdometrySamples", "fit_noise", "folds", "format_report", "freiburg_samples",
           "leave_one_out", "nees_stats", "relation_samples", "yaw_drift"]
