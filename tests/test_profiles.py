"""Environment profiles: the shipped presets load as partial configs, the rule suggests each simulated
scenario's own profile on seeds the rule was not fitted on, and `sonarslam inspect` prints the suggestion
(a suggestion only: `map` without -c keeps the defaults)."""
from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from sonarslam.cli.commands import app
from sonarslam.evaluation.profiles import (CHECK_SEEDS, FIT_SEEDS, PROFILE_DIR, SCENARIO_PROFILES, ProfileError,
                                           fit_rule, load_profile, load_rule, profile_names, profile_path,
                                           suggest_for_recording)
from sonarslam.evaluation.sim import simulate
from sonarslam.pipeline.config import Config
from sonarslam.pipeline.inspect_log import FEATURES, log_features
from sonarslam.pipeline.mcap_io import write_recording

UNSEEN = 7          # a seed neither in FIT_SEEDS nor in CHECK_SEEDS


def test_every_profile_is_a_partial_config_that_loads():
    names = profile_names()
    assert set(SCENARIO_PROFILES.values()) <= set(names)
    defaults = Config().model_dump()
    for n in names:
        raw = yaml.safe_load(profile_path(n).read_text())
        assert set(raw) == {"graph"}, n                 # graph knobs only: every other key keeps its default
        cfg = load_profile(n)
        assert cfg.backend == "graph"
        dumped = cfg.model_dump()
        assert {k: v for k, v in dumped.items() if k != "graph"} == {k: v for k, v in defaults.items() if k != "graph"}
        assert dumped["graph"] != defaults["graph"], n   # a tuned profile differs from the defaults somewhere


def test_unknown_profile_and_bad_rule_are_named(tmp_path):
    with pytest.raises(ProfileError, match="unknown environment profile 'nope': the profiles are .*corridor"):
        profile_path("nope")
    with pytest.raises(ProfileError, match="unknown environment profile 'rule'"):
        profile_path("rule")
    (tmp_path / "rule.yaml").write_text("features: [echo_fraction]\nmean: [0]\nstd: [1]\ncentroids: {a: [0]}\n"
                                        "radius: 1.0\n")
    with pytest.raises(ProfileError, match="rule.yaml: the rule must use the features"):
        load_rule(tmp_path)


def test_nearest_centroid_by_hand():
    def f(*v):
        return dict(zip(FEATURES, v))
    rule = fit_rule({"a": [f(0, 0, 0, 0), f(0, 0, 0, 2)], "b": [f(1, 1, 1, 1)]})
    # mean over the three samples, std per feature (population): the last feature's std is sqrt(2/3)
    assert np.allclose(rule.mean, [1 / 3, 1 / 3, 1 / 3, 1.0]) and rule.std[3] == pytest.approx(np.sqrt(2 / 3))
    assert np.allclose(rule.centroids["a"], [0, 0, 0, 1])
    d = rule.distances(f(0.9, 0.9, 0.9, 1))
    assert d["b"] < d["a"]
    z = 0.1 / rule.std[0]
    assert d["b"] == pytest.approx(np.sqrt(3) * z)
    # the farthest fitting sample: a's two, each 1 / std[3] from their centroid
    assert rule.radius == pytest.approx(1 / rule.std[3])


@pytest.mark.parametrize("scenario", list(SCENARIO_PROFILES))
def test_the_rule_suggests_the_scenarios_own_profile_on_an_unseen_seed(scenario):
    assert UNSEEN not in FIT_SEEDS + CHECK_SEEDS
    s = suggest_for_recording(simulate(scenario, seed=UNSEEN))
    assert s["name"] == SCENARIO_PROFILES[scenario], s["distances"]
    assert list(s["distances"])[0] == s["name"] and set(s["features"]) == set(FEATURES) and not s["far"]


def test_a_log_unlike_every_profile_is_flagged():
    rule = load_rule()
    far = {k: float(v) for k, v in zip(FEATURES, rule.mean + 10 * rule.std)}
    from sonarslam.evaluation.profiles import suggest
    assert suggest(far, rule)["far"] and not suggest(dict(zip(FEATURES, rule.centroids["room"])), rule)["far"]


def test_features_are_measured_from_the_log():
    rec = simulate("open-hall", seed=UNSEEN)
    f = log_features(rec)
    assert f["echo_fraction"] == pytest.approx(float(np.isfinite(rec.range_m).mean()))
    hall = log_features(simulate("thesis-hallway", seed=UNSEEN))
    # the open hall is out of the sonars' reach most of the time; the hallway's walls are close
    assert f["echo_fraction"] < 0.3 < hall["echo_fraction"] and f["range_fraction"] > hall["range_fraction"]
    assert 0 < hall["free_fraction"] < 1


def test_inspect_prints_the_suggestion_and_map_keeps_the_defaults(tmp_path):
    p = tmp_path / "hall.mcap"
    write_recording(simulate("thesis-hallway", seed=UNSEEN), p)
    res = CliRunner().invoke(app, ["inspect", str(p)])
    assert res.exit_code == 0, res.output
    assert "environment profile (a suggestion; `map` runs the defaults): corridor" in res.output
    assert f"-c {PROFILE_DIR / 'corridor.yaml'}" in res.output and "echo fraction" in res.output
    assert "the fitting logs lie within" in res.output and "unlike every profile" not in res.output
    res = CliRunner().invoke(app, ["inspect", str(p), "--json"])
    assert json.loads(res.output)["profile"]["name"] == "corridor"
    res = CliRunner().invoke(app, ["inspect", str(p), "--no-profile"])
    assert res.exit_code == 0 and "environment profile" not in res.output
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["map", str(p), "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert yaml.safe_load((out / "config.yaml").read_text()) == Config().model_dump(mode="json")
