"""`sonarslam compare`: suite validation, the runner, and the report on a tiny real suite.

The tiny suite: two short simulated logs (loop and thesis-room, 5 % of their paths: ~27 s each) and one
simulated log written to MCAP and read back as a file log with a relation file made from its ground truth,
plus one log whose file does not exist; back-ends odometry and thesis. It runs in a few seconds.
"""
from __future__ import annotations

import csv
import json
import math
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
import yaml
from PIL import Image

from sonarslam.evaluation.relations import load_relations
from sonarslam.evaluation.suite import run_suite
from sonarslam.evaluation.suite_metrics import NONDETERMINISTIC_PREFIXES
from sonarslam.evaluation.suite_schema import SuiteError, builtin_suites, load_suite
from sonarslam.evaluation.report import write_report
from sonarslam.pipeline.backends import BACKENDS
from sonarslam.factors.se2 import between, interpolate_poses

TINY = {
    "name": "tiny",
    "description": "two short sim logs, one file log with relations, one missing log",
    "backends": ["odometry", "thesis"],
    "config": {"grid": {"cell_size_m": 0.05}},
    "backend_config": {"thesis": {"grid": {"cell_size_m": 0.04}}},
    "logs": [
        {"sim": {"scenario": "loop", "seed": 0, "duration_scale": 0.05}},
        {"name": "room", "sim": {"scenario": "thesis-room", "seeds": [1], "duration_scale": 0.05}},
        {"name": "hallway-file", "path": "./hall.mcap", "relations": "./hall.relations"},
        {"name": "gone", "path": "nowhere/missing.bag", "relations": "nowhere/missing.relations"},
    ],
}


def _write_file_log(folder: Path) -> int:
    """A simulated hallway as MCAP, and relations between truth poses every ~2 s (hand-built: the exact
    relative motion of the truth, so the truth trajectory itself would score 0)."""
    from sonarslam.evaluation.sim import simulate
    from sonarslam.pipeline.mcap_io import write_recording
    rec = simulate("thesis-hallway", seed=2, duration_scale=0.04)
    write_recording(rec, folder / "hall.mcap")
    t = rec.truth_t
    t1 = np.arange(rec.odom_t[0] + 0.1, rec.odom_t[-1] - 2.0, 0.8)
    t2 = t1 + 1.5
    d = between(interpolate_poses(t1, t, rec.truth_pose), interpolate_poses(t2, t, rec.truth_pose))
    lines = [f"{a:.6f} {b:.6f} {m[0]:.9f} {m[1]:.9f} 0 0 0 {m[2]:.9f}" for a, b, m in zip(t1, t2, d)]
    # one relation ending after the log: not scored, counted as outside
    lines.append(f"{rec.odom_t[-1] - 0.5:.6f} {rec.odom_t[-1] + 5.0:.6f} 1 0 0 0 0 0")
    (folder / "hall.relations").write_text("\n".join(lines) + "\n")
    return len(lines) - 1


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tiny")
    n_rel = _write_file_log(folder)
    (folder / "tiny.yaml").write_text(yaml.safe_dump(TINY, sort_keys=False))
    suite = load_suite(folder / "tiny.yaml", datasets_root=folder / "datasets")
    messages: list[str] = []
    stages: list[tuple[int, int, str]] = []
    result = run_suite(suite, log=messages.append, progress=lambda d, t, s: stages.append((d, t, s)))
    out = folder / "REPORT"
    write_report(result, out)
    return {"folder": folder, "suite": suite, "result": result, "out": out, "messages": messages,
            "stages": stages, "n_rel": n_rel}


class _Links(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.refs: list[tuple[str, str]] = []
        self.ids: set[str] = set()

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids.add(a["id"])
        for k in ("href", "src"):
            if k in a:
                self.refs.append((tag, a[k]))


def test_report_html_links_and_images_resolve(tiny):
    out = tiny["out"]
    page = (out / "index.html").read_text()
    p = _Links()
    p.feed(page)
    assert p.refs, "the report links nothing"
    imgs = [v for tag, v in p.refs if tag == "img"]
    assert len(imgs) == 3 * 3          # maps, trajectories, error over distance for each of the 3 logs run
    for tag, ref in p.refs:
        if ref.startswith("#"):
            assert ref[1:] in p.ids, f"anchor {ref} has no target"
            continue
        assert not re.match(r"^[a-z]+:", ref) and not ref.startswith("/"), f"{ref} is not a relative link"
        assert (out / ref).is_file(), f"{tag} -> {ref} does not exist"
    for ref in imgs:
        with Image.open(out / ref) as im:
            im.verify()
        with Image.open(out / ref) as im:
            assert im.format == "PNG" and im.size[0] > 200 and im.size[1] > 100
    for f in out.glob("runs/*/*/map.png"):
        with Image.open(f) as im:
            im.load()


def test_results_json_and_csv_agree(tiny):
    out = tiny["out"]
    js = json.loads((out / "results.json").read_text())
    rows = list(csv.DictReader((out / "results.csv").open()))
    by_run = {(lg["name"], r["backend"]): r for lg in js["logs"] for r in lg["runs"]}
    run_rows = [r for r in rows if r["run_status"]]
    assert {(r["log"], r["backend"]) for r in run_rows} == set(by_run)
    assert len(run_rows) == 3 * 2
    n_compared = 0
    for row in run_rows:
        m = by_run[(row["log"], row["backend"])]["metrics"]
        for k, v in row.items():
            if k in ("log", "backend", "log_status", "run_status", "message"):
                continue
            if m.get(k) is None:
                assert v == "", f"{row['log']}/{row['backend']} {k}: csv {v!r}, json null"
            else:
                assert float(v) == m[k], f"{row['log']}/{row['backend']} {k}: csv {v}, json {m[k]}"
                n_compared += 1
    assert n_compared > 60
    # the skipped log has one row per back-end, no numbers
    gone = [r for r in rows if r["log"] == "gone"]
    assert [r["backend"] for r in gone] == ["odometry", "thesis"] and all(r["log_status"] == "skipped" for r in gone)


def test_metrics_present_where_they_apply(tiny):
    logs = {lg.spec.name: lg for lg in tiny["result"].logs}
    assert set(logs) == {"loop-s0", "room-s1", "hallway-file", "gone"}
    for name in ("loop-s0", "room-s1"):
        for r in logs[name].runs:
            assert r.status == "ok", r.message
            for k in ("ate_rmse_m", "rpe_1m_trans_m", "map_f1", "map_coverage", "map_cross_entropy",
                      "time_total_s", "readings_per_s", "peak_rss_mb"):
                assert r.metrics[k] is not None and math.isfinite(r.metrics[k]), (name, r.backend, k)
            assert "rel_trans_mean_m" not in r.metrics
            assert r.metrics["readings_per_s"] == pytest.approx(
                logs[name].info["readings"] / r.metrics["time_total_s"])
            assert r.metrics["peak_rss_mb"] >= r.metrics["rss_start_mb"] > 0
    f = logs["hallway-file"]
    assert f.info["ground_truth"] and f.info["world"]          # the MCAP keeps truth and world
    for r in f.runs:
        assert r.metrics["rel_n"] == tiny["n_rel"] > 10 and r.metrics["rel_n_outside"] == 1
        assert 0 <= r.metrics["rel_trans_mean_m"] < 1.0
    # config layering: suite 0.05, thesis back-end 0.04 (no per-log settings)
    cell = {(lg.spec.name, r.backend): r.config["grid"]["cell_size_m"] for lg in logs.values() for r in lg.runs}
    assert cell[("loop-s0", "odometry")] == 0.05 and cell[("loop-s0", "thesis")] == 0.04
    assert cell[("hallway-file", "thesis")] == 0.04 and cell[("hallway-file", "odometry")] == 0.05
    # progress counted every run, ending at total
    d, t, _ = tiny["stages"][-1]
    assert d == t == 8


def test_relation_metric_of_file_log_matches_direct_computation(tiny):
    from sonarslam.evaluation.relations import relation_errors
    lg = next(x for x in tiny["result"].logs if x.spec.name == "hallway-file")
    rel = load_relations(tiny["folder"] / "hall.relations")
    for r in lg.runs:
        s = relation_errors(rel, r.t, r.poses).summary()
        assert r.metrics["rel_trans_mean_m"] == s["trans_mean_m"]
        assert r.metrics["rel_rot_std_deg"] == s["rot_std_deg"]


def test_missing_dataset_is_skipped_with_a_clear_message(tiny):
    gone = next(x for x in tiny["result"].logs if x.spec.name == "gone")
    assert gone.status == "skipped" and not gone.runs
    expect = str(tiny["folder"] / "datasets" / "nowhere" / "missing.bag")
    assert expect in gone.message and "absent" in gone.message
    assert any(m.startswith("gone: skipped:") and expect in m for m in tiny["messages"])
    page = (tiny["out"] / "index.html").read_text()
    assert "missing.bag is absent" in page


def test_same_suite_same_numbers(tiny):
    again = run_suite(tiny["suite"], logs=["loop-s0", "hallway-file"])
    first = {(lg.spec.name, r.backend): r.metrics for lg in tiny["result"].logs for r in lg.runs}
    n = 0
    for lg in again.logs:
        for r in lg.runs:
            a, b = first[(lg.spec.name, r.backend)], r.metrics
            keys = [k for k in a if not k.startswith(NONDETERMINISTIC_PREFIXES) and k != "rss_start_mb"]
            assert set(keys) <= set(b)
            for k in keys:
                assert (a[k] == b[k]) or (a[k] != a[k] and b[k] != b[k]), (lg.spec.name, r.backend, k)
                n += 1
    assert n > 30


def test_failing_backend_fails_its_run_only(tmp_path, monkeypatch):
    def broken(rec, config, progress=None):
        raise RuntimeError("scan matcher exploded")
    monkeypatch.setitem(BACKENDS, "thesis", broken)
    (tmp_path / "s.yaml").write_text(yaml.safe_dump({
        "backends": ["odometry", "thesis"],
        "logs": [{"sim": {"scenario": "open-hall", "seed": 0, "duration_scale": 0.05}}]}))
    res = run_suite(load_suite(tmp_path / "s.yaml"))
    runs = {r.backend: r for r in res.logs[0].runs}
    assert runs["odometry"].status == "ok"
    assert runs["thesis"].status == "failed" and "scan matcher exploded" in runs["thesis"].message
    assert res.n_failed == 1
    write_report(res, tmp_path / "R")
    assert "scan matcher exploded" in (tmp_path / "R" / "index.html").read_text()


BAD = [
    ({"backends": ["odometry", "warp"], "logs": [{"sim": {"scenario": "loop"}}]},
     r"key backends\[1\]: unknown back-end 'warp'"),
    ({"backends": ["odometry"], "logs": [{"sim": {"scenario": "moon"}}]},
     r"key logs\[0\]\.sim\.scenario: unknown scenario 'moon'"),
    ({"backends": ["odometry"], "logs": [{"sim": {"scenario": "loop"}, "path": "a.bag"}]},
     r"key logs\[0\]: a log needs exactly one of `sim`"),
    ({"backends": ["odometry"], "logs": [{"name": "x"}]}, r"key logs\[0\]: a log needs exactly one"),
    ({"backends": ["odometry"], "config": {"grid": {"cell_size_m": -1}}, "logs": [{"path": "a.bag"}]},
     r"bad\.yaml: config: key grid\.cell_size_m"),
    ({"backends": ["odometry"], "config": {"gird": {}}, "logs": [{"path": "a.bag"}]}, r"config: key gird"),
    ({"backends": ["odometry"], "logs": [{"path": "a.bag", "config": {"grid": {"cell_size_m": 0.06}}}]},
     r"logs\[0\].*per-log `config` is not allowed"),
    ({"backends": ["odometry"], "backend_config": {"thesis": {}}, "logs": [{"path": "a.bag"}]},
     r"key backend_config\.thesis: 'thesis' is not one of the suite's back-ends"),
    ({"backends": ["odometry"], "logs": [{"path": "a.bag"}, {"path": "b/a.mcap"}]},
     r"key logs\[1\]\.name: log name 'a' is used twice \(also by logs\[0\]\)"),
    ({"backends": ["odometry"], "logs": [{"sim": {"scenario": "loop", "seed": 1, "seeds": [1, 2]}}]},
     r"key logs\[0\]\.sim: give `seed` or `seeds`"),
    ({"backends": ["odometry"], "logs": [{"sim": {"scenario": "loop", "overrides": {"warp_speed": 9}}}]},
     r"key logs\[0\]\.sim\.overrides: unknown simulation parameter"),
    ({"backends": ["odometry"], "logs": [{"sim": {"scenario": "loop", "duration_scale": 2}}]},
     r"key logs\[0\]\.sim\.duration_scale: must be in \(0, 1\]"),
    ({"backends": ["odometry"], "logs": [{"path": "a.bag", "ring": "no-such-ring"}]}, r"key logs\[0\]\.ring: "),
    ({"backends": ["odometry"], "logs": [{"path": "a.bag", "format": "punchcard"}]},
     r"key logs\[0\]\.format: unknown format 'punchcard'"),
    ({"backends": ["odometry"], "logs": [{"path": "a.bag"}], "colour": "red"}, r"key colour: Extra inputs"),
    ({"backends": ["odometry"], "logs": [{"path": "a.bag", "seed": 3}]}, r"key logs\[0\]\.seed: Extra inputs"),
    ({"backends": [], "logs": [{"path": "a.bag"}]}, r"key backends: List should have at least 1 item"),
    ({"backends": ["odometry"], "logs": [{"name": "a b", "path": "a.bag"}]},
     r"key logs\[0\]\.name: log name 'a b' may only hold"),
]


@pytest.mark.parametrize("doc, pattern", BAD)
def test_suite_validation_names_file_and_key(tmp_path, doc, pattern):
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(SuiteError, match=pattern) as e:
        load_suite(tmp_path / "bad.yaml")
    assert "bad.yaml" in str(e.value)


def test_suite_file_errors(tmp_path):
    with pytest.raises(SuiteError, match="unknown suite 'nope': not a file, and the built-in suites are"):
        load_suite("nope")
    with pytest.raises(SuiteError, match="does not exist"):
        load_suite(tmp_path / "absent.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(SuiteError, match="list.yaml: the top level must be a mapping"):
        load_suite(tmp_path / "list.yaml")
    (tmp_path / "broken.yaml").write_text("backends: [odometry\n")
    with pytest.raises(SuiteError, match="broken.yaml is not valid YAML"):
        load_suite(tmp_path / "broken.yaml")


def test_builtin_suites_load(tmp_path):
    from sonarslam.evaluation.sim import SCENARIOS
    assert {"sim", "real"} <= set(builtin_suites())
    if "graph" not in BACKENDS:
        with pytest.raises(SuiteError, match="unknown back-end 'graph'"):
            load_suite("sim")
        return
    sim = load_suite("sim")
    assert len(sim.logs) == 3 * len(SCENARIOS)
    assert {(lg.source.scenario, lg.source.seed) for lg in sim.logs} == {(s, k) for s in SCENARIOS for k in range(3)}
    real = load_suite("real", datasets_root=tmp_path)
    assert {"intel", "aces", "fr079"} <= {lg.name for lg in real.logs}
    for name in ("intel", "aces", "fr079"):
        lg = next(x for x in real.logs if x.name == name)
        assert lg.source.ring == "pioneer-front8" and lg.relations == tmp_path / "freiburg" / name / f"{name}.relations"
    # an empty datasets root: everything is skipped, nothing crashes, the report still renders
    res = run_suite(real)
    assert all(lg.status == "skipped" for lg in res.logs)
    write_report(res, tmp_path / "R")
    assert (tmp_path / "R" / "index.html").exists()


def test_cli_command(tmp_path):
    import typer
    from typer.testing import CliRunner
    from sonarslam.cli.compare import compare_command
    app = typer.Typer()
    app.command("compare")(compare_command)
    app.command("noop")(lambda: None)       # two commands, so "compare" is a sub-command as in the real app
    (tmp_path / "s.yaml").write_text(yaml.safe_dump({"backends": ["odometry"], "logs": [{"path": "gone.bag"}]}))
    r = CliRunner().invoke(app, ["compare", str(tmp_path / "s.yaml"), "-o", str(tmp_path / "R"),
                                 "--datasets", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "R" / "index.html").exists() and (tmp_path / "R" / "results.json").exists()
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump({"backends": ["warp"], "logs": [{"path": "x.bag"}]}))
    r = CliRunner().invoke(app, ["compare", str(tmp_path / "bad.yaml"), "-o", str(tmp_path / "R2")])
    assert r.exit_code == 2
    assert not (tmp_path / "R2").exists()


def test_a_graph_run_with_relations_reports_its_loop_precision(tmp_path):
    """A suite's graph run on a file log with relations (the simulated loop, one lap and a fifth, written to
    MCAP; relations from its truth) reports loop precision and recall, the same figures as scoring the
    run's loops against the reference placed through the log's odometry; the odometry run has none."""
    from sonarslam.evaluation.loops import score_loops
    from sonarslam.evaluation.reference import solve_reference
    from sonarslam.evaluation.sim import simulate
    from sonarslam.pipeline.config import Config
    from sonarslam.pipeline.mcap_io import write_recording
    from sonarslam.pipeline.readers import load_recording
    from sonarslam.pipeline.run import map_recording
    rec = simulate("loop", seed=0, duration_scale=0.6)
    write_recording(rec, tmp_path / "loop.mcap")
    t1 = np.arange(rec.odom_t[0] + 0.1, rec.odom_t[-1] - 2.0, 0.5)
    t2 = t1 + 1.0
    d = between(interpolate_poses(t1, rec.truth_t, rec.truth_pose), interpolate_poses(t2, rec.truth_t, rec.truth_pose))
    (tmp_path / "loop.relations").write_text("".join(f"{a:.6f} {b:.6f} {m[0]:.9f} {m[1]:.9f} 0 0 0 {m[2]:.9f}\n"
                                                     for a, b, m in zip(t1, t2, d)))
    spec = {"name": "loops", "backends": ["odometry", "graph"],
            "logs": [{"name": "loop-file", "path": "./loop.mcap", "relations": "./loop.relations"}]}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(spec, sort_keys=False))
    result = run_suite(load_suite(tmp_path / "s.yaml", datasets_root=tmp_path / "datasets"))
    odo, gr = result.logs[0].runs
    assert "loop_precision" not in odo.metrics
    m = gr.metrics
    assert m["loops_accepted"] >= 1 and 0.0 <= m["loop_precision"] <= 1.0 and 0.0 <= m["loop_recall"] <= 1.0
    back = load_recording(tmp_path / "loop.mcap")
    res = map_recording(back, Config())
    want = score_loops(res.extra, solve_reference(load_relations(tmp_path / "loop.relations"), back.odom_t,
                                                  back.odom_pose))
    assert (m["loop_precision"], m["loop_recall"], m["loops_accepted"]) == (want["precision"], want["recall"],
                                                                          want["accepted"])
    assert want["overlapping_pairs_in_reach"] >= 1 and m["loop_recall_in_reach"] == want["recall_in_reach"]
    write_report(result, tmp_path / "REPORT")
    assert "loop precision (true / scored accepted" in (tmp_path / "REPORT" / "index.html").read_text()
