"""Environment profiles: named partial configurations tuned on one kind of place, and a rule that suggests
one from a log's features (``pipeline.inspect_log.log_features``, measured without SLAM).

The presets live in ``evaluation/profiles/NAME.yaml``; each is a partial config file for
``sonarslam map LOG -c PATH`` (keys not in it keep their defaults; ``map`` without ``-c`` runs the
defaults). ``evaluation/profiles/rule.yaml`` holds the suggestion rule: the features' mean and standard
deviation over the fitting logs and one centroid per profile; ``suggest(features)`` returns the profile
whose centroid is nearest in standardised features (nearest centroid).

Both are written by ``python -m sonarslam.evaluation.profiles fit`` (nothing in them is typed by hand):

- per simulated scenario kind (``SCENARIO_PROFILES``), ``sonarslam tune`` on its fitting seeds
  (``FIT_SEEDS``) with the built-in space; the best trial's values are the profile;
- ``--real-tuned DIR``: a ``tune`` output on the Freiburg logs (intel, aces, fr079) gives the ``office``
  profile, its centroid the features of those three logs (``--datasets``);
- the rule's centroids: the features of the fitting seeds (and of the Freiburg logs);
- the check: on other seeds (``CHECK_SEEDS``) of every scenario, the profile suggested, and the graph
  back-end's ATE with the defaults, with the suggested profile and with the scenario's own profile (on
  the first check seed with every profile); with ``--real-tuned``, which profile each Freiburg log gets
  from a rule fitted without it (``check.json`` in the output folder; docs/experiments.md quotes it).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np

from sonarslam.errors import SonarslamError
from sonarslam.pipeline.inspect_log import FEATURES

PROFILE_DIR = Path(__file__).parent / "profiles"
RULE_FILE = "rule.yaml"
SCENARIO_PROFILES = {"thesis-hallway": "corridor", "thesis-room": "room", "loop": "loop", "open-hall": "open-hall"}
REAL_PROFILE = "office"
REAL_LOGS = ("intel", "aces", "fr079")
FIT_SEEDS = (0, 1, 2)
CHECK_SEEDS = (3, 4)


class ProfileError(SonarslamError):
    """An unknown profile name, or a profile / rule file that cannot be used."""


def profile_names(folder: Path = PROFILE_DIR) -> list[str]:
    """The presets shipped (every ``*.yaml`` of the folder but the rule)."""
    return sorted(p.stem for p in folder.glob("*.yaml") if p.name != RULE_FILE)


def profile_path(name: str, folder: Path = PROFILE_DIR) -> Path:
    p = folder / f"{name}.yaml"
    if name == Path(RULE_FILE).stem or not p.is_file():
        raise ProfileError(f"unknown environment profile {name!r}: the profiles are "
                           f"{', '.join(profile_names(folder)) or '(none)'}")
    return p


def load_profile(name: str, folder: Path = PROFILE_DIR):
    """The full Config of a profile: the defaults with the preset's keys."""
    from sonarslam.pipeline.config import load_config
    return load_config(profile_path(name, folder))


FAR = 2.0   # a log farther than FAR x the farthest fitting log from its centroid is unlike every profile


@dataclass(frozen=True)
class Rule:
    features: tuple[str, ...]
    mean: np.ndarray
    std: np.ndarray
    centroids: dict[str, np.ndarray]
    radius: float = float("inf")        # the largest distance of a fitting log to its own centroid

    def distances(self, features: dict[str, float]) -> dict[str, float]:
        missing = [k for k in self.features if k not in features]
        if missing:
            raise ProfileError(f"features {missing} are missing (the rule uses {list(self.features)})")
        z = (np.array([features[k] for k in self.features]) - self.mean) / self.std
        return {n: float(np.linalg.norm(z - (c - self.mean) / self.std)) for n, c in self.centroids.items()}


def fit_rule(samples: dict[str, Sequence[dict[str, float]]]) -> Rule:
    """Nearest-centroid rule of feature samples by profile name (at least one sample each)."""
    if not samples or any(not v for v in samples.values()):
        raise ProfileError("a rule needs at least one feature sample per profile")
    allx = np.array([[s[k] for k in FEATURES] for v in samples.values() for s in v])
    std = allx.std(axis=0)
    std = np.where(std > 0, std, 1.0)
    cents = {n: np.array([[s[k] for k in FEATURES] for s in v]).mean(axis=0) for n, v in samples.items()}
    rule = Rule(FEATURES, allx.mean(axis=0), std, cents)
    radius = max(rule.distances(s)[n] for n, v in samples.items() for s in v)
    return Rule(FEATURES, rule.mean, std, cents, float(radius))


def rule_to_dict(rule: Rule) -> dict[str, Any]:
    return {"features": list(rule.features), "mean": [float(x) for x in rule.mean],
            "std": [float(x) for x in rule.std],
            "centroids": {n: [float(x) for x in c] for n, c in rule.centroids.items()},
            "radius": float(rule.radius)}


def load_rule(folder: Path = PROFILE_DIR) -> Rule:
    from sonarslam.pipeline.yaml_file import load_yaml_file
    p = folder / RULE_FILE
    d = load_yaml_file(p, "profile rule", ProfileError)
    try:
        feats = tuple(d["features"])
        rule = Rule(feats, np.array(d["mean"], dtype=float), np.array(d["std"], dtype=float),
                    {str(n): np.array(c, dtype=float) for n, c in d["centroids"].items()}, float(d["radius"]))
    except (KeyError, TypeError, ValueError) as e:
        raise ProfileError(f"{p}: needs features, mean, std, centroids (lists of {len(FEATURES)}), radius: "
                           f"{e}") from None
    if feats != FEATURES or any(len(v) != len(feats) for v in (rule.mean, rule.std, *rule.centroids.values())):
        raise ProfileError(f"{p}: the rule must use the features {list(FEATURES)}, one value each")
    return rule


def suggest(features: dict[str, float], rule: Optional[Rule] = None, folder: Path = PROFILE_DIR) -> dict[str, Any]:
    """The nearest profile: {name, path, distances (by profile, nearest first), features, radius, far}; ``far``:
    the log is more than FAR x ``radius`` (the farthest fitting log from its own centroid) from every
    profile, so it is unlike all of them and the suggestion says little."""
    rule = rule or load_rule(folder)
    dist = dict(sorted(rule.distances(features).items(), key=lambda kv: kv[1]))
    name = next(iter(dist))
    return {"name": name, "path": str(profile_path(name, folder)), "distances": dist,
            "features": {k: float(features[k]) for k in rule.features}, "radius": rule.radius,
            "far": bool(dist[name] > FAR * rule.radius)}


def suggest_for_recording(rec, folder: Path = PROFILE_DIR) -> dict[str, Any]:
    from sonarslam.pipeline.inspect_log import log_features
    return suggest(log_features(rec), folder=folder)


# --- fitting (the measurements behind the shipped files) -----------------------------------------------
def _profile_yaml(name: str, params: dict[str, Any], header: list[str]) -> str:
    import yaml

    from .tune_space import overrides
    return "".join(f"# {h}\n" for h in header) + yaml.safe_dump(overrides(params), sort_keys=True)


def _ate(rec, cfg) -> float:
    from sonarslam.pipeline.run import map_recording

    from .scoring import score_result
    res = map_recording(rec, cfg)
    return float(score_result(rec, np.asarray(res.t), np.asarray(res.poses)).ate.rmse_m)


def fit(out_dir: Path, trials: int = 12, seed: int = 0, folder: Path = PROFILE_DIR,
        real_tuned: Optional[Path] = None, datasets: Optional[Path] = None,
        say: Callable[[str], None] = print, commit: Optional[str] = None) -> dict[str, Any]:
    """Tune a profile per scenario kind, fit the rule, check it on other seeds (module docstring); writes
    the presets and the rule into ``folder`` and tune outputs and check.json into ``out_dir``."""
    import json
    import subprocess
    import time

    from sonarslam.evaluation.sim import simulate
    from sonarslam.pipeline.config import Config, load_config
    from sonarslam.pipeline.inspect_log import log_features

    from .ray_runner import init_ray
    from .tune import run_tune
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    folder.mkdir(parents=True, exist_ok=True)
    try:
        commit = commit or subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).parent,
                                capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    import ray
    started = init_ray(None, None)
    t0 = time.perf_counter()
    report: dict[str, Any] = {"trials": trials, "seed": seed, "fit_seeds": list(FIT_SEEDS),
                              "check_seeds": list(CHECK_SEEDS), "commit": commit, "profiles": {}}
    try:
        for sc, name in SCENARIO_PROFILES.items():
            logs = [f"{sc}-s{s}" for s in FIT_SEEDS]
            done = out_dir / f"tune-{name}" / "trials.json"
            if not (done.is_file() and json.loads(done.read_text())["logs"] == logs
                    and len(json.loads(done.read_text())["trials"]) == trials):
                run_tune("sim", out_dir / f"tune-{name}", None, trials, "graph", seed, None, None, None,
                         None, 1, None, say, logs)
            js = json.loads(done.read_text())        # a finished tune of the same logs and trials is reused
            b = js["best"]
            (folder / f"{name}.yaml").write_text(_profile_yaml(name, b["params"], [
                f"Environment profile {name!r}: the graph back-end tuned on the simulated scenario {sc!r}",
                f"(seeds {', '.join(map(str, FIT_SEEDS))}; `sonarslam tune`, built-in space, {trials} trials, "
                f"seed {seed}, at commit {commit}).",
                f"Best trial {b['trial']}: error / odometry error {b['objective']:.3f} in-sample (1 = as odometry).",
                "Written by `python -m sonarslam.evaluation.profiles fit`. Use: sonarslam map LOG -c THIS_FILE"]))
            report["profiles"][name] = {"scenario": sc, "objective": b["objective"], "params": b["params"],
                                        "tune_elapsed_s": js["elapsed_s"]}
            say(f"profile {name}: objective {b['objective']:.3f} over {logs}")
        if started:
            ray.shutdown()
            started = False
        samples: dict[str, list[dict[str, float]]] = {
            name: [log_features(simulate(sc, seed=s)) for s in FIT_SEEDS] for sc, name in SCENARIO_PROFILES.items()}
        if real_tuned is not None:
            from sonarslam.pipeline.readers import load_recording
            from sonarslam.pipeline.rings import load_ring

            from .datasets import default_datasets_root
            js = json.loads((Path(real_tuned) / "trials.json").read_text())
            b = js["best"]
            (folder / f"{REAL_PROFILE}.yaml").write_text(_profile_yaml(REAL_PROFILE, b["params"], [
                f"Environment profile {REAL_PROFILE!r}: the graph back-end tuned on the Freiburg office logs "
                f"{', '.join(js['logs'])}",
                f"through the pioneer-front8 virtual ring (`sonarslam tune real`, {len(js['trials'])} trials, "
                f"seed {js['seed']}).",
                f"Best trial {b['trial']}: relation error / odometry's {b['objective']:.3f} in-sample.",
                "Written by `python -m sonarslam.evaluation.profiles fit`. Use: sonarslam map LOG -c THIS_FILE"]))
            root = Path(datasets) if datasets else default_datasets_root()
            ring = load_ring("pioneer-front8")
            samples[REAL_PROFILE] = [log_features(load_recording(root / "freiburg" / n / f"{n}.orig.bag", ring=ring))
                                     for n in REAL_LOGS]
            report["profiles"][REAL_PROFILE] = {"logs": js["logs"], "objective": b["objective"],
                                                "params": b["params"]}
        rule = fit_rule(samples)
        import yaml
        (folder / RULE_FILE).write_text(
            "# The suggestion rule of `sonarslam inspect`: nearest centroid in standardised features\n"
            "# (pipeline.inspect_log.log_features); centroids = the mean features of each profile's fitting logs.\n"
            f"# Written by `python -m sonarslam.evaluation.profiles fit` at commit {commit}.\n"
            + yaml.safe_dump(rule_to_dict(rule), sort_keys=False))
        report["samples"] = samples
        report["rule"] = rule_to_dict(rule)
        check = []
        defaults = Config()
        for sc, own in SCENARIO_PROFILES.items():
            for s in CHECK_SEEDS:
                rec = simulate(sc, seed=s)
                sug = suggest(log_features(rec), rule, folder)
                row = {"scenario": sc, "seed": s, "own_profile": own, "suggested": sug["name"],
                       "distances": sug["distances"], "ate_defaults_m": _ate(rec, defaults),
                       "ate_suggested_m": _ate(rec, load_config(folder / f"{sug['name']}.yaml"))}
                row["ate_own_m"] = (row["ate_suggested_m"] if own == sug["name"]
                                    else _ate(rec, load_config(folder / f"{own}.yaml")))
                if s == CHECK_SEEDS[0]:          # every profile on the first check seed: what a wrong pick costs
                    row["ate_by_profile_m"] = {
                        n: (row["ate_suggested_m"] if n == sug["name"] else _ate(rec, load_config(folder / f"{n}.yaml")))
                        for n in rule.centroids}
                check.append(row)
                say(f"{sc} seed {s}: suggested {sug['name']} (own {own}); ATE defaults {row['ate_defaults_m']:.3f} m, "
                    f"suggested {row['ate_suggested_m']:.3f} m")
        if real_tuned is not None:
            for k, n in enumerate(REAL_LOGS):     # each Freiburg log against a rule without it
                others = dict(samples)
                others[REAL_PROFILE] = [x for i, x in enumerate(samples[REAL_PROFILE]) if i != k]
                sug = suggest(samples[REAL_PROFILE][k], fit_rule(others), folder)
                check.append({"log": n, "own_profile": REAL_PROFILE, "suggested": sug["name"],
                              "distances": sug["distances"]})
                say(f"{n} (rule fitted without it): suggested {sug['name']}")
        report["check"] = check
    finally:
        if started:
            ray.shutdown()
    import os
    report["elapsed_s"] = time.perf_counter() - t0
    report["loadavg_end"] = list(os.getloadavg())
    (out_dir / "check.json").write_text(json.dumps(report, indent=1, default=float) + "\n")
    return report


def main(argv: Optional[Sequence[str]] = None) -> int:
    import argparse
    import sys
    ap = argparse.ArgumentParser(prog="python -m sonarslam.evaluation.profiles", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("fit", help="tune the presets, fit the rule, check it on other seeds")
    f.add_argument("-o", "--output", type=Path, required=True, help="folder for the tune outputs and check.json")
    f.add_argument("--trials", type=int, default=12)
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--profiles", type=Path, default=PROFILE_DIR, help="where the presets and rule are written")
    f.add_argument("--real-tuned", type=Path, default=None, help="a `sonarslam tune real` output folder")
    f.add_argument("--datasets", type=Path, default=None)
    f.add_argument("--commit", default=None, help="the commit named in the files (default: git rev-parse HEAD)")
    a = ap.parse_args(argv)
    try:
        if a.trials < 1:
            raise ProfileError(f"--trials must be >= 1, got {a.trials}")
        fit(a.output, a.trials, a.seed, a.profiles, a.real_tuned, a.datasets, commit=a.commit)
    except SonarslamError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["CHECK_SEEDS", "FIT_SEEDS", "PROFILE_DIR", "ProfileError", "Rule", "SCENARIO_PROFILES", "fit",
           "fit_rule", "load_profile", "load_rule", "profile_names", "profile_path", "suggest",
           "suggest_for_recording"]
