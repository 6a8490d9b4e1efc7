"""Every command on small data, and the bad-input rules at the command line (exit 2, one clear line,
no output written)."""
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from sonarslam.cli import app

runner = CliRunner()


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    r = runner.invoke(app, ["simulate", "thesis-hallway", "-o", str(d / "run.mcap"), "--seed", "3",
                            "--duration-s", "40"])
    assert r.exit_code == 0, r.output
    return d


def _command_paths(group, prefix=()):
    """Every command and sub-command of the click tree typer builds, as argv prefixes."""
    yield list(prefix)
    for name, cmd in getattr(group, "commands", {}).items():
        yield from _command_paths(cmd, (*prefix, name))


def test_help_on_every_command():
    import typer.main
    paths = list(_command_paths(typer.main.get_command(app)))
    names = {" ".join(p) for p in paths}
    # the tree walk found the commands (so a command cannot drop out of this test unnoticed)
    assert names >= {"", "simulate", "map", "inspect", "evaluate", "demo", "compare", "config", "config dump",
                     "robot", "robot status", "robot run", "robot gains", "robot fault", "robot stop",
                     "robot watch", "robot record"}, names
    for cmd in paths:
        r = runner.invoke(app, cmd + ["--help"], prog_name="sonarslam")
        assert r.exit_code == 0, (cmd, r.output)
        usage = " ".join(["Usage:", "sonarslam", *cmd])
        assert usage in " ".join(r.output.split()), (cmd, r.output)


def test_version_is_the_package_version():
    import tomllib
    from importlib.metadata import version

    from conftest import REPO
    import sonarslam
    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0
    want = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["version"]
    assert r.output.strip() == f"sonarslam {want}"
    assert sonarslam.__version__ == version("sonarslam") == want


def test_internal_error_is_reported_as_a_bug(small_run, tmp_path, monkeypatch):
    """A KeyError inside a back-end is our bug, not the user's file: exit 1, the traceback, the bug line."""
    from sonarslam.pipeline import backends

    def broken(rec, config, progress=None):
        raise KeyError("no_such_key")
    monkeypatch.setitem(backends.BACKENDS, "odometry", broken)
    r = runner.invoke(app, ["map", str(small_run / "run.mcap"), "--backend", "odometry", "-o", str(tmp_path / "o")])
    assert r.exit_code == 1, r.output
    assert "Traceback (most recent call last)" in r.output and "in broken" in r.output
    assert "KeyError: 'no_such_key'" in r.output
    assert "this is a bug in sonarslam, please report it" in r.output
    assert not (tmp_path / "o").exists()
    # with the same broken back-end, a bad file is still the user's: exit 2, one line, no traceback
    (tmp_path / "garbage.mcap").write_bytes(b"\x00" * 100)
    r = runner.invoke(app, ["map", str(tmp_path / "garbage.mcap"), "--backend", "odometry", "-o", str(tmp_path / "o")])
    assert r.exit_code == 2, r.output
    assert r.output.strip().count("\n") == 0 and r.output.startswith("error: ")
    assert "bug" not in r.output and "Traceback" not in r.output


def test_output_path_that_cannot_be_a_folder_is_bad_input(small_run, tmp_path):
    """The OS error of creating an output folder under a file becomes one line naming the path."""
    (tmp_path / "afile").write_text("x")
    r = runner.invoke(app, ["map", str(small_run / "run.mcap"), "--backend", "odometry",
                            "-o", str(tmp_path / "afile" / "out")])
    assert r.exit_code == 2, r.output
    assert r.output.strip().count("\n") == 0
    assert "output folder" in r.output and str(tmp_path / "afile" / "out") in r.output
    r = runner.invoke(app, ["simulate", "loop", "--duration-s", "2", "-o", str(tmp_path / "afile" / "x.mcap")])
    assert r.exit_code == 2, r.output
    assert r.output.strip().count("\n") == 0 and "afile" in r.output


@pytest.mark.parametrize("backend", ["odometry", "thesis", "graph"])
def test_map_and_evaluate(small_run, backend):
    out = small_run / f"out-{backend}"
    r = runner.invoke(app, ["map", str(small_run / "run.mcap"), "--backend", backend, "-o", str(out)])
    assert r.exit_code == 0, r.output
    for f in ("map.yaml", "map.pgm", "map.png", "trajectory.tum", "summary.json", "config.yaml", "result.mcap"):
        assert (out / f).stat().st_size > 0, f
    s = json.loads((out / "summary.json").read_text())
    assert s["backend"] == backend
    assert s["readings"]["used"] > 0
    assert set(s["readings"]["rejected"]) >= {"no_echo", "below_min_range", "above_max_range"}
    assert s["config"]["backend"] == backend
    r = runner.invoke(app, ["evaluate", str(out), "--truth", str(small_run / "run.mcap")])
    assert r.exit_code == 0, r.output
    m = json.loads((out / "metrics.json").read_text())
    assert 0 <= m["ate_rmse_m"] < 1.0 and 0 <= m["f1"] <= 1
    # the trajectory has a pose at every odometry stamp, with >= 6 decimals
    first = [ln for ln in (out / "trajectory.tum").read_text().splitlines() if not ln.startswith("#")][0]
    assert len(first.split()[0].split(".")[1]) >= 6
    if backend == "graph":   # the optimised pose graph, as GTSAM's own reader reads it
        import gtsam
        graph, initial = gtsam.readG2o(str(out / "graph.g2o"), False)
        assert initial.size() == s["backend_details"]["nodes"] and graph.size() >= initial.size() - 1
    else:
        assert not (out / "graph.g2o").exists()


def test_online_flag_runs_the_isam2_mode(small_run, tmp_path):
    out = tmp_path / "online"
    r = runner.invoke(app, ["map", str(small_run / "run.mcap"), "--online", "-o", str(out)])
    assert r.exit_code == 0, r.output
    s = json.loads((out / "summary.json").read_text())
    assert s["backend"] == "graph" and s["config"]["graph"]["solver"]["online"] is True
    assert s["backend_details"]["online"] is True
    # ISAM2 cannot run GNC: refused as a config error naming both keys, before the run
    (tmp_path / "gnc.yaml").write_text("graph: {loops: {kernel: gnc}}\n")
    r = runner.invoke(app, ["map", str(small_run / "run.mcap"), "--online", "-c", str(tmp_path / "gnc.yaml"),
                            "-o", str(tmp_path / "gnc")])
    assert r.exit_code == 2 and r.output.strip().count("\n") == 0, r.output
    assert "graph.loops.kernel gnc" in r.output and "graph.solver.online" in r.output


def test_config_dump_round_trip(tmp_path):
    r = runner.invoke(app, ["config", "dump"])
    assert r.exit_code == 0 and "cell_size_m" in r.output
    p = tmp_path / "c.yaml"
    p.write_text(r.output)
    r2 = runner.invoke(app, ["config", "dump", "-c", str(p)])
    assert r2.exit_code == 0 and r2.output == r.output


def test_demo_small(tmp_path):
    r = runner.invoke(app, ["demo", "-o", str(tmp_path / "d"), "--duration-s", "30"])
    assert r.exit_code == 0, r.output
    res = json.loads((tmp_path / "d" / "results.json").read_text())
    assert {row["backend"] for row in res["rows"]} >= {"odometry", "thesis"}
    assert all(np.isfinite(row["ate_rmse_m"]) for row in res["rows"])


@pytest.mark.parametrize("args, words", [
    (["simulate", "moon-base", "-o", "{d}/x.mcap"], "unknown scenario"),
    (["simulate", "loop", "-o", "{d}/x.mcap", "--ring", "nope"], "unknown ring"),
    (["map", "{d}/missing.mcap", "-o", "{d}/out"], "does not exist"),
    (["map", "{run}", "-o", "{d}/out", "--backend", "magic"], "backend"),
    (["map", "{run}", "-o", "{d}/out", "--config", "{d}/bad.yaml"], "cell_size_m"),
    (["map", "{d}/notes.txt", "-o", "{d}/out"], "needs a description"),
    (["map", "{d}/notes.bin", "-o", "{d}/out"], "--format"),
    (["map", "{run}", "-o", "{d}/out", "--reader-option", "novalue"], "expected key=value"),
    (["map", "{d}/garbage.mcap", "-o", "{d}/out"], "not an MCAP file"),
])
def test_bad_input_exits_2_and_writes_nothing(small_run, tmp_path, args, words):
    (tmp_path / "bad.yaml").write_text("grid: {cell_size_m: -0.1}\n")
    (tmp_path / "notes.txt").write_text("hello\n")
    (tmp_path / "notes.bin").write_bytes(b"\x01\x02")
    (tmp_path / "garbage.mcap").write_bytes(b"\x00" * 100)
    argv = [a.format(d=tmp_path, run=small_run / "run.mcap") for a in args]
    r = runner.invoke(app, argv)
    assert r.exit_code == 2, r.output
    assert "error" in r.output and words in r.output
    assert not (tmp_path / "out").exists() and not (tmp_path / "x.mcap").exists()


def test_inspect(small_run):
    r = runner.invoke(app, ["inspect", str(small_run / "run.mcap")])
    assert r.exit_code == 0, r.output
    assert "/sonar/0" in r.output and "thesis-ez0-5" in r.output
    r = runner.invoke(app, ["inspect", str(small_run / "run.mcap"), "--json"])
    assert json.loads(r.output)["format"] == "mcap"


@pytest.mark.parametrize("args, words", [
    (["robot", "run", "{d}/traj.yaml", "--token", "t", "--fault", "radius_loss:left"], "KIND:WHEEL:AT_FRACTION"),
    (["robot", "run", "{d}/missing.yaml", "--token", "t"], "trajectory file"),
    (["robot", "status", "127.0.0.1:1", "--token", "t"], "robot server 127.0.0.1:1"),
    (["robot", "status", "127.0.0.1:99999", "--token", "t"], "port"),
    (["robot", "status", "127.0.0.1:1", "--access", "{d}/no-access"], "access file"),
])
def test_robot_bad_input_is_one_line(tmp_path, args, words):
    (tmp_path / "traj.yaml").write_text("waypoints: [[0, 0], [1, 0]]\n")
    r = runner.invoke(app, [a.format(d=tmp_path) for a in args])
    assert r.exit_code == 2, r.output
    assert r.output.strip().count("\n") == 0 and r.output.startswith("error: ") and words in r.output


def test_console_script_reports_a_bug_after_the_library_call(small_run, tmp_path, monkeypatch, capsys):
    """The console entry (sonarslam.cli:main) applies the rule to a command's own printing too."""
    import sys

    from sonarslam.cli import commands as cli_main
    out = tmp_path / "o"
    assert runner.invoke(app, ["map", str(small_run / "run.mcap"), "-b", "odometry", "-o", str(out)]).exit_code == 0

    def broken_table(m, output):
        raise IndexError("table row")
    monkeypatch.setattr(cli_main, "_metrics_table", broken_table)
    monkeypatch.setattr(sys, "argv", ["sonarslam", "evaluate", str(out), "--truth", str(small_run / "run.mcap")])
    with pytest.raises(SystemExit) as e:
        cli_main.main()
    assert e.value.code == 1
    err = capsys.readouterr().err
    assert "IndexError: table row" in err and "this is a bug in sonarslam, please report it" in err
    assert (out / "metrics.json").exists()       # the library call itself had finished
