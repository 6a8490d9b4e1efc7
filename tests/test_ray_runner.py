"""`sonarslam compare --ray`: the Ray runner against the local one on a tiny suite.

The suite: two short simulated logs (loop and thesis-room, 5 % of their paths) with back-ends odometry,
thesis and graph, one log file that is not a log (bad input) and one that does not exist. One local Ray
runtime with 2 CPUs serves the module and is shut down at its end. During the Ray run, the worker process
running the graph task of the room log is killed (SIGKILL, found by the process title Ray gives a worker
running a named task); Ray runs that task again and every result still arrives.
"""
from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import pytest
import yaml

ray = pytest.importorskip("ray")

from sonarslam.evaluation.ray_runner import memory_hint_bytes, run_suite_ray  # noqa: E402
from sonarslam.evaluation.suite import run_suite  # noqa: E402
from sonarslam.evaluation.suite_metrics import NONDETERMINISTIC_PREFIXES  # noqa: E402
from sonarslam.evaluation.suite_schema import load_suite  # noqa: E402
from sonarslam.evaluation.threads import THREAD_ENV, pin_threads  # noqa: E402

SUITE = {
    "name": "tiny-ray",
    "backends": ["odometry", "thesis", "graph"],
    "logs": [
        {"sim": {"scenario": "loop", "seed": 0, "duration_scale": 0.05}},
        {"name": "room", "sim": {"scenario": "thesis-room", "seeds": [1], "duration_scale": 0.15}},
        {"name": "bad", "path": "./bad.mcap"},
        {"name": "gone", "path": "nowhere/missing.bag"},
    ],
}
VICTIM = "sonarslam:room-s1/graph"       # the task whose worker is killed


def _task_pids(name: str) -> list[int]:
    """PIDs of the Ray workers whose title is Ray's title for a worker running the task ``name`` (not the
    process each forks for the mapping, which inherits the title)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if cmd.startswith("ray::") and name in cmd:
            try:
                out[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
    return sorted(p for p, parent in out.items() if parent not in out)


class _Killer(threading.Thread):
    """Kills the first worker seen running ``name``, once, ``after_s`` into the task; then records every
    other worker seen running it (the retry)."""

    def __init__(self, name: str, after_s: float = 0.2, timeout_s: float = 300.0) -> None:
        super().__init__(daemon=True)
        self.name_, self.after_s, self.timeout_s = name, after_s, timeout_s
        self.killed: list[int] = []
        self.others: set[int] = set()
        self.stop = threading.Event()

    def run(self) -> None:
        t_end = time.monotonic() + self.timeout_s
        while not self.stop.is_set() and time.monotonic() < t_end:
            pids = _task_pids(self.name_)
            if pids and not self.killed:
                time.sleep(self.after_s)
                if pids[0] in _task_pids(self.name_):
                    os.kill(pids[0], signal.SIGKILL)
                    self.killed.append(pids[0])
            elif pids:
                self.others.update(p for p in pids if p not in self.killed)
            time.sleep(0.02)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ray")
    (folder / "bad.mcap").write_bytes(b"this is not an MCAP file\n" * 4)
    (folder / "suite.yaml").write_text(yaml.safe_dump(SUITE, sort_keys=False))
    suite = load_suite(folder / "suite.yaml", datasets_root=folder / "datasets")
    pin_threads()
    local = run_suite(suite)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": dict(THREAD_ENV)})
    try:
        killer = _Killer(VICTIM)
        killer.start()
        messages: list[str] = []
        stages: list[tuple[int, int, str]] = []
        remote = run_suite_ray(suite, log=messages.append, progress=lambda d, t, s: stages.append((d, t, s)))
        killer.stop.set()
        killer.join()
        assert ray.is_initialized()      # the runner leaves a runtime it did not start running
    finally:
        ray.shutdown()
    return {"suite": suite, "local": local, "ray": remote, "killed": killer.killed, "retried": killer.others,
            "messages": messages,
            "stages": stages}


def _deterministic(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if not k.startswith(NONDETERMINISTIC_PREFIXES)
            and k != "rss_start_mb"}


def test_a_worker_was_killed_and_every_result_arrived(runs):
    assert len(runs["killed"]) == 1, "the victim task was never seen running"
    assert runs["retried"], "no other worker ran the victim's task after the kill"
    logs = {lg.spec.name: lg for lg in runs["ray"].logs}
    assert list(logs) == ["loop-s0", "room-s1", "bad", "gone"]
    for name in ("loop-s0", "room-s1"):
        assert logs[name].status == "ok"
        assert [r.backend for r in logs[name].runs] == ["odometry", "thesis", "graph"]
        assert all(r.status == "ok" for r in logs[name].runs), [r.message for r in logs[name].runs]


def test_metrics_identical_to_the_local_runner(runs):
    n = 0
    for a, b in zip(runs["local"].logs, runs["ray"].logs):
        assert (a.spec.name, a.status) == (b.spec.name, b.status)
        assert a.info.keys() == b.info.keys()
        assert {k: v for k, v in a.info.items() if k != "time_load_s"} == \
               {k: v for k, v in b.info.items() if k != "time_load_s"}
        for x, y in zip(a.runs, b.runs, strict=True):
            assert x.backend == y.backend and x.status == y.status
            mx, my = _deterministic(x.metrics), _deterministic(y.metrics)
            assert mx == my, f"{a.spec.name} / {x.backend}"
            assert (x.poses == y.poses).all()
            n += len(mx)
    assert n > 40
    assert "ate_rmse_m" in runs["ray"].logs[1].runs[2].metrics


def test_bad_log_reported_missing_log_skipped(runs):
    logs = {lg.spec.name: lg for lg in runs["ray"].logs}
    assert logs["bad"].status == "failed" and "could not load" in logs["bad"].message
    assert logs["gone"].status == "skipped" and "absent" in logs["gone"].message
    assert runs["ray"].n_failed == 1
    assert any(m.startswith("bad: ") or m.startswith("bad / ") for m in runs["messages"])
    assert any(m.startswith("gone: skipped") for m in runs["messages"])


def test_progress_counts_finished_tasks(runs):
    done = [d for d, t, s in runs["stages"]]
    assert done == sorted(done) and done[-1] == runs["stages"][-1][1] == 4 * 3


def test_memory_hint_grows_with_the_log_file(runs, tmp_path):
    suite = runs["suite"]
    sim, bad = suite.logs[0], suite.logs[2]
    assert memory_hint_bytes(bad) - memory_hint_bytes(sim) == 20 * bad.source.path.stat().st_size > 0


def test_compare_cli_with_ray(tmp_path):
    import json

    from typer.testing import CliRunner

    from sonarslam.cli.commands import app
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(
        {"backends": ["odometry"], "logs": [{"sim": {"scenario": "open-hall", "seed": 0, "duration_scale": 0.03}}]}))
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)      # the command joins this runtime
    try:
        res = CliRunner().invoke(app, ["compare", str(tmp_path / "s.yaml"), "-o", str(tmp_path / "R"), "--ray"])
    finally:
        ray.shutdown()
    assert res.exit_code == 0, res.output
    js = json.loads((tmp_path / "R" / "results.json").read_text())
    assert [r["status"] for lg in js["logs"] for r in lg["runs"]] == ["ok"]
    assert (tmp_path / "R" / "index.html").is_file()
