"""`sonarslam tune`: the space parser's rules, and tiny tuning runs on one local Ray runtime (2 CPUs, shut
down at the end of the module).

The runs: 2 trials on one short simulated log (loop, 4 % of its path) through the CLI, one trial at a time
with a fixed seed; and leave-one-out over two scenarios (loop and thesis-room, 3 %), 2 trials a fold.
"""
from __future__ import annotations

import csv
import json
import math

import pytest
import yaml

from sonarslam.evaluation.tune_space import DEFAULT_SPACE, SpaceError, load_space, overrides, parse_space
from sonarslam.pipeline.config import Config, load_config


# --- the space parser ----------------------------------------------------------------------------------
@pytest.mark.parametrize("space, message", [
    ({"graph.loops.nope": {"uniform": [0.1, 0.2]}}, "key graph.loops.nope: unknown key 'nope' in graph.loops"),
    ({"grahp.loops.min_score": {"uniform": [0.1, 0.2]}}, "unknown key 'grahp' in the top level"),
    ({"graph.loops": {"uniform": [0.1, 0.2]}}, "key graph.loops: is a section"),
    ({"graph.loops.min_score.x": {"uniform": [0.1, 0.2]}}, "graph.loops.min_score is a value, not a section"),
    ({"graph.loops.min_inlier_fraction": {"uniform": [0.4, 1.5]}}, "the high end 1.5 is refused by the config"),
    ({"graph.loops.min_inlier_fraction": {"uniform": [0.8, 0.4]}}, "needs finite low < high, got [0.8, 0.4]"),
    ({"graph.loops.min_inlier_fraction": {"uniform": [0.4]}}, "uniform needs [low, high]"),
    ({"graph.loops.kernel_scale": {"loguniform": [0.0, 2.0]}}, "loguniform needs 0 < low"),
    ({"graph.lines.neighbours": {"randint": [1.5, 4]}}, "randint needs integers"),
    ({"graph.lines.neighbours": {"randint": [0, 4]}}, "the low end 0 is refused by the config"),
    ({"graph.loops.kernel": {"choice": ["cauchy", "huber"]}}, "choice 'huber' is refused by the config"),
    ({"graph.loops.kernel": {"choice": ["cauchy", "cauchy"]}}, "a choice is listed twice"),
    ({"graph.loops.kernel_scale": {"normal": [0.0, 1.0]}}, "needs one of {uniform: ..., loguniform: ..."),
    ({"graph.loops.kernel_scale": [0.5, 2.0]}, "needs one of"),
    ({"backend": {"choice": ["graph", "thesis"]}}, "the back-end is chosen with --backend"),
    ({}, "a space is a non-empty mapping"),
])
def test_space_errors_name_the_file_and_key(space, message):
    with pytest.raises(SpaceError) as e:
        parse_space(space, "my-space.yaml")
    assert str(e.value).startswith("my-space.yaml: ") and message in str(e.value)


def test_space_file_and_builtin_space(tmp_path):
    p = tmp_path / "space.yaml"
    p.write_text("graph.lines.neighbours: {randint: [1, 5]}\ngraph.loops.kernel: {choice: [cauchy, gnc]}\n"
                 "graph.odometry.xy_var_m2_per_m: {loguniform: [1.0e-4, 2.0e-3]}\n")
    dims = load_space(p)
    assert [(d.key, d.kind, d.values) for d in dims] == [
        ("graph.lines.neighbours", "randint", (1, 5)), ("graph.loops.kernel", "choice", ("cauchy", "gnc")),
        ("graph.odometry.xy_var_m2_per_m", "loguniform", (1e-4, 2e-3))]
    assert [d.key for d in load_space(None)] == list(DEFAULT_SPACE)
    # every built-in range holds the default value, so the defaults are a point of the search
    defaults = Config()
    for d in load_space(None):
        v = defaults
        for part in d.key.split("."):
            v = getattr(v, part)
        assert (v in d.values) if d.kind == "choice" else d.values[0] <= v <= d.values[1], d.key
    bad = tmp_path / "bad.yaml"
    bad.write_text("graph.loops.min_score: {uniform: [0.5, 0.9]\n")
    with pytest.raises(SpaceError, match="bad.yaml"):
        load_space(bad)


def test_overrides_nest_the_dotted_keys():
    assert overrides({"graph.loops.kernel": "gnc", "graph.loops.min_score": 0.7, "grid.cell_size_m": 0.05}) == {
        "graph": {"loops": {"kernel": "gnc", "min_score": 0.7}}, "grid": {"cell_size_m": 0.05}}


# --- tiny runs on Ray ----------------------------------------------------------------------------------
ray = pytest.importorskip("ray")
pytest.importorskip("optuna")

SPACE = {"graph.loops.min_inlier_fraction": {"uniform": [0.4, 0.8]},
         "graph.submaps.max_distance_m": {"uniform": [1.5, 4.0]},
         "graph.lines.enabled": {"choice": [True, False]}}


@pytest.fixture(scope="module")
def ray_runtime():
    from sonarslam.evaluation.threads import THREAD_ENV
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, runtime_env={"env_vars": dict(THREAD_ENV)})
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def tuned(ray_runtime, tmp_path_factory):
    from typer.testing import CliRunner

    from sonarslam.cli.commands import app
    folder = tmp_path_factory.mktemp("tune")
    (folder / "suite.yaml").write_text(yaml.safe_dump(
        {"backends": ["odometry", "graph"], "logs": [{"sim": {"scenario": "loop", "seed": 0, "duration_scale": 0.04}}]}))
    (folder / "space.yaml").write_text(yaml.safe_dump(SPACE))
    outs = []
    for k in range(2):
        out = folder / f"TUNED{k}"
        res = CliRunner().invoke(app, ["tune", str(folder / "suite.yaml"), "--space", str(folder / "space.yaml"),
                                       "--trials", "2", "--seed", "7", "--concurrent", "1", "-o", str(out)])
        assert res.exit_code == 0, res.output
        outs.append(out)
    return outs


def test_tune_writes_trials_report_and_a_loadable_best_config(tuned):
    out = tuned[0]
    for f in ("config.yaml", "trials.csv", "trials.json", "report.html", "objective.png", "parameters.png"):
        assert (out / f).is_file(), f
    js = json.loads((out / "trials.json").read_text())
    rows = list(csv.DictReader((out / "trials.csv").open()))
    assert len(rows) == len(js["trials"]) == 2
    for row, t in zip(rows, js["trials"]):
        assert float(row["objective"]) == t["objective"] == t["ratios"]["loop-s0"]
        assert float(row["error_m/loop-s0"]) / js["odometry_error_m"]["loop-s0"] == pytest.approx(t["objective"])
        assert 0.4 <= t["params"]["graph.loops.min_inlier_fraction"] <= 0.8
        assert 1.5 <= t["params"]["graph.submaps.max_distance_m"] <= 4.0
        assert float(row["self_objective"]) == t["self_objective"] > 0
        assert float(row["heldout_objective"]) == t["heldout_objective"] == t["heldout"]["loop-s0"]
        assert math.isfinite(t["heldout_objective"]) and abs(t["heldout_objective"]) < 5
    best = min(js["trials"], key=lambda t: t["objective"])
    assert js["best"]["objective"] == best["objective"] and math.isfinite(best["objective"])
    cfg = load_config(out / "config.yaml")
    assert cfg.backend == "graph"
    assert cfg.graph.loops.min_inlier_fraction == best["params"]["graph.loops.min_inlier_fraction"]
    assert cfg.graph.submaps.max_distance_m == best["params"]["graph.submaps.max_distance_m"]
    assert cfg.graph.lines.enabled == best["params"]["graph.lines.enabled"]
    page = (out / "report.html").read_text()
    assert 'src="objective.png"' in page and 'src="parameters.png"' in page and "Spearman" in page


def test_a_seed_repeats_its_trials_one_at_a_time(tuned):
    a, b = (json.loads((out / "trials.json").read_text())["trials"] for out in tuned)
    assert [t["params"] for t in a] == [t["params"] for t in b]
    assert [t["objective"] for t in a] == [t["objective"] for t in b]


def test_leave_one_out_holds_out_a_scenario_with_its_seeds(ray_runtime, tmp_path):
    from sonarslam.evaluation.suite_schema import suite_from_dict
    from sonarslam.evaluation.tune import leave_one_out, score_log, tune_suite, write_tuned
    suite = suite_from_dict({"backends": ["graph"], "logs": [
        {"name": "loop", "sim": {"scenario": "loop", "seeds": [0, 1], "duration_scale": 0.03}},
        {"name": "room", "sim": {"scenario": "thesis-room", "seed": 0, "duration_scale": 0.03}}]}, "loo", tmp_path)
    space = parse_space(SPACE)
    full = tune_suite(suite, space, 2, seed=1, max_concurrent=1)
    assert full.logs == ["loop-s0", "loop-s1", "room"]
    folds = leave_one_out(suite, space, 2, full, seed=1, max_concurrent=1)
    assert [(f.group, f.held_out) for f in folds] == [("loop", ["loop-s0", "loop-s1"]), ("thesis-room", ["room"])]
    by_name = {lg.name: lg for lg in suite.logs}
    for f in folds:
        assert f.in_sample_ratio == pytest.approx(sum(full.best.ratios[n] for n in f.held_out) / len(f.held_out))
        again = [score_log(suite, by_name[n], "graph", overrides(f.best_params))["ratio"] for n in f.held_out]
        assert f.held_out_ratio == pytest.approx(sum(again) / len(again))
    write_tuned(tmp_path / "T", suite, space, full, folds)
    assert "Leave one out" in (tmp_path / "T" / "report.html").read_text()
    assert len(json.loads((tmp_path / "T" / "trials.json").read_text())["leave_one_out"]) == 2


def test_mean_map_entropy_by_hand():
    import numpy as np

    from sonarslam.evaluation.self_score import mean_map_entropy
    # l = +-ln 3 -> p = 0.75 / 0.25 -> H = -(0.75 ln 0.75 + 0.25 ln 0.25) = 0.562335 nats; l = 0 is unknown
    # and left out; l = 40 -> p = 1 - 4e-18 -> H ~ 1.7e-16
    l = np.array([[math.log(3.0), -math.log(3.0), 0.0], [0.0, 40.0, 0.0]])
    assert mean_map_entropy(l) == pytest.approx((2 * 0.5623351446188083 + 0.0) / 3, abs=1e-12)
    assert math.isnan(mean_map_entropy(np.zeros((2, 2))))


def test_objective_self_scores_a_log_without_ground_truth(ray_runtime, tmp_path):
    import numpy as np

    from sonarslam.evaluation.sim import simulate
    from sonarslam.evaluation.suite_schema import suite_from_dict
    from sonarslam.evaluation.tune import TuneError, fit_logs, tune_suite
    from sonarslam.pipeline.mcap_io import write_recording
    rec = simulate("thesis-room", seed=0, duration_scale=0.04)
    rec.truth_t = rec.truth_pose = None                   # a user's own log: no ground truth
    write_recording(rec, tmp_path / "mine.mcap")
    suite = suite_from_dict({"backends": ["graph"], "logs": [
        {"name": "mine", "path": str(tmp_path / "mine.mcap")},
        {"name": "loop", "sim": {"scenario": "loop", "seed": 0, "duration_scale": 0.04}}]}, "own", tmp_path)
    said = []
    assert fit_logs(suite, say=said.append) == ["loop"] and "--objective self scores it" in said[0]
    assert fit_logs(suite, objective="self") == ["mine", "loop"]
    with pytest.raises(TuneError, match="--objective 'nope': one of truth, self"):
        tune_suite(suite, parse_space(SPACE), 1, objective="nope")
    res = tune_suite(suite, parse_space(SPACE), 3, seed=2, max_concurrent=1, objective="self")
    assert res.objective == "self" and res.logs == ["mine", "loop"]
    for t in res.trials:
        assert math.isnan(t.ratios["mine"]) and math.isfinite(t.ratios["loop"]) and math.isnan(t.objective)
        assert t.heldout_objective == pytest.approx(np.mean([t.heldout["mine"], t.heldout["loop"]]))
    assert res.best.heldout_objective == min(t.heldout_objective for t in res.trials)
    from sonarslam.evaluation.tune import write_tuned
    write_tuned(tmp_path / "T", suite, parse_space(SPACE), res)
    js = json.loads((tmp_path / "T" / "trials.json").read_text())
    assert js["optimised"] == "self" and js["best"]["trial"] == res.best.number
    assert "--objective self" in (tmp_path / "T" / "report.html").read_text()


def test_heldout_likelihood_ranks_trajectories_as_their_error_does():
    """Truth, then truth with a growing heading drift (0.03 rad, 0.1 rad over the path): the held-out
    readings' likelihood falls as the ATE grows (no SLAM run: the trajectories are given). It saturates
    beyond (0.3 rad scored as 0.1 rad on this log: docs/experiments.md), so larger drifts are not asked."""
    import numpy as np

    from sonarslam.evaluation.metrics import ate
    from sonarslam.evaluation.self_score import heldout_log_likelihood
    from sonarslam.evaluation.sim import simulate
    from sonarslam.factors.se2 import between, compose
    from sonarslam.pipeline.config import Config
    rec = simulate("loop", seed=1, duration_scale=0.6)
    t, p = rec.truth_t, rec.truth_pose
    inc = between(p[:-1], p[1:])

    def drifted(rad_total: float) -> np.ndarray:      # every step turned a little more: a heading drift
        d = inc.copy()
        d[:, 2] += rad_total / len(d)
        q = [p[0]]
        for x in d:
            q.append(compose(q[-1], x))
        return np.array(q)
    trajs = [p, drifted(0.03), drifted(0.1)]
    lls = [heldout_log_likelihood(rec, t, q, Config()).mean_ll for q in trajs]
    errs = [ate(t, q, t, p).rmse_m for q in trajs]
    assert errs[0] < 1e-9 < 0.03 < errs[1] < errs[2]
    assert lls[0] > lls[1] + 0.1 > lls[2] + 0.2, lls
