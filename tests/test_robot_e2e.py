"""End to end: robot-server --sim on the thesis hallway, driven from the Python client over loopback TCP.

The thesis demonstration in one test: the hallway run in accelerated time, a 10 % left wheel-radius loss
injected half way, the EKF bank isolating it, the run's MCAP recording fetched over the protocol, mapped with
``sonarslam map --backend graph`` and scored against the simulator's truth (ATE) and the world raster (F1).
The hallway run has the board in the loop: the server feeds its world model's true ranges to
``board_sim --feed`` on a FIFO and records the firmware's packets that come back on a pseudo-terminal.
Also: the board simulator streaming a fixed CSV's packets on a pseudo-terminal into the server's serial
reader, and a server killed with -9 mid-run leaving a recording that reads (and maps) up to the kill.

The binary is robot-server/build/robot-server; if absent it is built with ``bash robot-server/test.sh
--build-only``. The board simulator is firmware/build/host/board_sim, built from firmware/ if absent.
"""
from __future__ import annotations

import contextlib
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sonarslam.pipeline.mcap_io import read_recording
from sonarslam.pipeline.robot_client import RobotClient

ROOT = Path(__file__).resolve().parents[1]
SERVER = ROOT / "robot-server" / "build" / "robot-server"
WORLD = ROOT / "evaluation" / "sim" / "worlds" / "thesis-hallway.yaml"
BOARD_SIM = ROOT / "firmware" / "build" / "host" / "board_sim"
CONTROL = "ctl-e2e-0123456789abcdef"
MONITOR = "mon-e2e-0123456789abcdef"
# The Python simulator's thesis-hallway path (evaluation/sim/scenarios.py): branch A along +x to the
# crossing corridor at x = 14.2 m, right turn, the crossing corridor to y = -26.6 m; A starts at the origin.
HALLWAY = [[0.0, 0.0], [14.2, 0.0], [14.2, -26.6]]


def _server_binary() -> Path:
    if not SERVER.exists():
        subprocess.run(["bash", str(ROOT / "robot-server" / "test.sh"), "--build-only"], check=True)
    return SERVER


def _board_sim() -> Path:
    if not BOARD_SIM.exists():
        b = ROOT / "robot-server" / "build" / "firmware-host"
        subprocess.run(["cmake", "-S", str(ROOT / "firmware"), "-B", str(b), "-DFIRMWARE_FUZZ=OFF"], check=True,
                       capture_output=True)
        subprocess.run(["cmake", "--build", str(b), "-j2", "--target", "board_sim"], check=True, capture_output=True)
        return b / "board_sim"
    return BOARD_SIM


@contextlib.contextmanager
def board_in_loop(tmp_path: Path):
    """``board_sim --feed`` on a FIFO in ``tmp_path``: yields (the FIFO, the board's pty, its process); on
    exit waits for the board's run to end (the server closing the feed ends it), killing it after 15 s."""
    fifo = tmp_path / "board.feed"
    os.mkfifo(fifo)
    board = subprocess.Popen([str(_board_sim()), "--feed", str(fifo)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        pty = board.stdout.readline().strip()
        assert pty.startswith("/dev/"), pty
        yield fifo, pty, board
    finally:
        if board.poll() is None:
            try:
                board.wait(15)
            except subprocess.TimeoutExpired:
                board.kill()
                board.wait()


class Server:
    """robot-server --sim --serve in a subprocess on an ephemeral loopback port."""

    def __init__(self, tmp: Path, *extra: str, time_scale: float = 50.0):
        self.access = tmp / "access.conf"
        self.access.write_text(f"# test tokens\ncontrol_token = {CONTROL}\nmonitor_token = {MONITOR}\n")
        self.rec_dir = tmp / "rec"
        self.rec_dir.mkdir(exist_ok=True)
        self.log = open(tmp / "server.log", "w+")
        self.proc = subprocess.Popen(
            [str(_server_binary()), "--sim", "--serve", "--access", str(self.access), "--listen", "127.0.0.1:0",
             "--time-scale", str(time_scale), "--record-dir", str(self.rec_dir), *extra],
            stdout=subprocess.PIPE, stderr=self.log, text=True)
        line = self.proc.stdout.readline()
        m = re.search(r"listening on 127\.0\.0\.1:(\d+)", line)
        assert m, f"server did not start: {line!r} {Path(self.log.name).read_text()}"
        self.port = int(m.group(1))

    def client(self, role: str = "control") -> RobotClient:
        return RobotClient("127.0.0.1", self.port, role, CONTROL if role == "control" else MONITOR)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()


def _sonarslam(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sonarslam.cli", *args], capture_output=True, text=True,
                          cwd=ROOT)


@pytest.mark.slow
def test_hallway_fault_map_end_to_end(tmp_path):
    # Board in the loop: each control cycle the server writes the five true ranges of its beam-cone
    # world model to a FIFO; board_sim --feed runs the firmware's conductor (EZ0 sequencing, 1-inch
    # quantisation, ADC, spike filter, packet encoder) on that feed's clock and answers on a pty,
    # and the recorded readings are the packets decoded by the server's serial reader.
    with board_in_loop(tmp_path) as (fifo, pty, board):
        srv = Server(tmp_path, "--world", str(WORLD), "--board-feed", str(fifo), "--sonar-serial", pty,
                     "--seed", "3", time_scale=25.0)
        son = _hallway_run(srv, tmp_path)
    board_err = board.stderr.read()
    print(f"board: {board_err.strip()}; server sonar status {son}")
    assert board.returncode == 0, board_err
    assert son["source"] == "serial" and son["board_feed"] is True, son
    # one packet per 248 ms of board time over a run of about 520 s: > 2000; no corruption on a pty
    assert son["packets"] > 2000 and son["corrupt"] == 0, son
    assert son["feed_dropped"] <= son["feed_lines"] / 100, son
    _map_and_score(tmp_path / "hallway.mcap", tmp_path, ate_max_m=0.10, f1_min=F1_MIN_BOARD)


# Map F1 floor with the board in the loop (EZ0 1-inch steps, one packet per 248 ms, median/mean filter
# lag). The run is not bit-identical: which control cycle a packet arrives in depends on wall-clock
# scheduling. The run goes at 25x real time (21 s of wall clock for 520 s): at 50x, with three other
# processes on the 2 cores (2026-12-21, load 2.8), the map's F1 fell to 0.147 (ATE 0.050 m); at 25x under
# the same load it was 0.238 (ATE 0.028 m). Measured on this machine, seed 3, four runs: ATE 0.040 / 0.050 / 0.047 / 0.047 m, F1 0.275 /
# 0.258 / 0.255 / 0.261; the beam-cone world model read directly (no board) gave F1 0.382 and 0.290 in two
# runs. The floor sits below every board-in-the-loop measurement.
F1_MIN_BOARD = 0.20


def _hallway_run(srv: "Server", tmp_path: Path) -> dict:
    """The hallway run with a left radius loss half way; returns the final status's sonar block."""
    try:
        with srv.client("control") as c:
            rep = c.run(HALLWAY, speed_mps=0.08, corner_radius_m=1.0)
            assert rep["recording"] == "run-001.mcap"
            start, dur = c.wait_run(rep["run_id"], False, 10)["run"]["start_s"], rep["duration_s"]
            # 40.8 m less the corner fillet, at 80 mm/s with 0.05 m/s^2 ramps: about 510 s.
            assert 500 < dur < 530
            # Scheduled at a fixed robot time (not "now"), so the run is the same at any wall-clock pace.
            t_inject = start + 0.5 * dur
            c.inject_fault("radius_loss", "left", 0.10, at_s=t_inject)
            st = c.wait_run(rep["run_id"], True, timeout_s=60)
            assert st["mode"] == "done"
            assert st["watchdog_trips"] == 0
            # The EKF bank isolated exactly the injected fault and corrected the radius (README: < 10 s).
            assert [(f["kind"], f["wheel"], f["action"]) for f in st["faults"]] == \
                [("radius_loss", "left", "corrected radius")]
            delay = st["faults"][0]["t_isolate_s"] - t_inject
            print(f"radius loss injected at {t_inject:.2f} s, isolated {delay:.2f} s later")
            assert 0 < delay < 15.0
            c.wait_until(lambda s: all(r["complete"] for r in c.recordings()), timeout_s=10)
            c.fetch("run-001.mcap", tmp_path / "hallway.mcap")
            son = st["sonar"]
    finally:
        srv.close()
    return son


def _map_and_score(got: Path, tmp_path: Path, ate_max_m: float, f1_min: float) -> None:
    rec = read_recording(got)
    assert rec.ring.name == "thesis-ez0-5" and rec.truth_t is not None
    assert rec.metadata["world"]["segments"], "the world travels in the recording's metadata"
    assert rec.duration_s > 500.0
    odo_err = np.hypot(*(rec.odom_pose[-1, :2] - rec.truth_pose[-1, :2]))
    print(f"recording: {len(rec.odom_t)} odometry poses, {rec.n_readings} readings; final odometry error "
          f"{odo_err:.3f} m")
    backend = "graph"
    out = tmp_path / "map"
    r = _sonarslam("map", str(got), "-o", str(out), "--backend", backend)
    assert r.returncode == 0, r.stderr
    r = _sonarslam("evaluate", str(out), "--truth", str(got))
    assert r.returncode == 0, r.stderr
    import json
    m = json.loads((out / "metrics.json").read_text())
    print(f"{backend}: ATE RMSE {m['ate_rmse_m']:.3f} m, map F1 {m['f1']:.3f}")
    assert m["ate_rmse_m"] <= ate_max_m
    assert m["f1"] >= f1_min


def _wait_for(pred, timeout_s: float, what: str):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        v = pred()
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def test_board_simulator_over_pty_feeds_the_recording(tmp_path):
    # A CSV of known ranges: sonar i sees 0.5 + 0.25 i m (sonar 4: nothing in range -> the EZ0's maximum).
    csv = tmp_path / "ranges.csv"
    csv.write_text("time_s,s0_m,s1_m,s2_m,s3_m,s4_m\n0.0,0.5,0.75,1.0,1.25,nan\n")
    board = subprocess.Popen([str(_board_sim()), "--csv", str(csv), "--tail-s", "600", "--speed", "20",
                              "--corrupt-every", "7", "--seed", "1"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        pty = board.stdout.readline().strip()
        assert pty.startswith("/dev/"), pty
        srv = Server(tmp_path, "--sonar-serial", pty, time_scale=20.0)
        try:
            with srv.client("control") as c:
                rid = c.run([[0.0, 0.0], [2.0, 0.0]], speed_mps=0.1)["run_id"]
                st = c.wait_run(rid, True, timeout_s=30)
                son = st["sonar"]
                # The board fires its five EZ0 in sequence, 50 ms each: one packet per 250 ms of board
                # time; the run lasts about 24 s of simulated time.
                assert son["source"] == "serial" and son["packets"] > 30, son
                # every 7th packet had one byte changed: rejected and counted, never a reading
                assert son["corrupt"] > 0 and son["corrupt"] <= son["packets"] / 5
                c.wait_until(lambda s: all(r["complete"] for r in c.recordings()), timeout_s=10)
                got = c.fetch("run-001.mcap", tmp_path / "serial.mcap")
        finally:
            srv.close()
    finally:
        board.send_signal(signal.SIGTERM)
        board.wait(10)
    rec = read_recording(got)
    assert rec.n_readings > 100
    for i, want in enumerate([0.5, 0.75, 1.0, 1.25]):
        r = rec.range_m[rec.range_sensor == i]
        # the EZ0 quantises to whole inches and the ADC to counts (spec/sonar_packet.md): within 2.5 cm
        assert np.nanmedian(np.abs(r - want)) < 0.025, (i, np.nanmedian(r))
    r4 = rec.range_m[rec.range_sensor == 4]
    assert np.all(r4[np.isfinite(r4)] > 6.0)   # nothing in range: the EZ0's 254 in maximum


def test_kill_9_mid_run_leaves_a_readable_recording(tmp_path):
    srv = Server(tmp_path, "--world", str(WORLD), time_scale=50.0)
    try:
        with srv.client("control") as c:
            c.run(HALLWAY, speed_mps=0.08, corner_radius_m=1.0)
            c.wait_until(lambda s: s["t_s"] > 60.0, timeout_s=30)
            os.kill(srv.proc.pid, signal.SIGKILL)
            srv.proc.wait(5)
    finally:
        srv.close()
    path = srv.rec_dir / "run-001.mcap"
    with pytest.raises(ValueError):
        read_recording(path)                     # no footer: refused unless truncation is allowed
    rec = read_recording(path, allow_truncated=True)
    assert rec.rejected.get("truncated_file", 0) <= 1
    assert rec.duration_s > 55.0 and rec.n_readings > 1000
    # Map what is there (odometry back-end: fast, and enough to show the file is usable).
    from sonarslam.pipeline.config import Config
    from sonarslam.pipeline.run import map_recording
    cfg = Config()
    cfg.backend = "odometry"
    res = map_recording(rec, cfg)
    assert res.poses.shape == (len(rec.odom_t), 3)
    assert math.isfinite(float(res.poses[-1, 0]))


RECORDER_KILL = ROOT / "robot-server" / "build" / "test_recorder_kill"


@pytest.mark.slow
def test_recorder_killed_at_20_moments_reads_back_every_flushed_sample(tmp_path):
    """robot-server/tests/test_recorder_kill.cpp records known samples through the real Recorder in a child
    process and kills it with -9 at 20 seeded random moments (its own record-by-record check runs too); here
    every file goes through the project's reader with allow_truncated and must hold every sample the recorder
    had flushed before the kill: /odom the exact prefix of the samples pushed, the sonar readings with it."""
    if not RECORDER_KILL.exists():
        subprocess.run(["bash", str(ROOT / "robot-server" / "test.sh"), "--build-only"], check=True)
    r = subprocess.run([str(RECORDER_KILL)], env=dict(os.environ, ROBOT_KILL_KEEP_DIR=str(tmp_path)),
                       capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stdout[-3000:]
    rows = [line.split("\t") for line in (tmp_path / "kills.tsv").read_text().splitlines()]
    assert len(rows) == 20
    read = 0
    for name, flushed, pushed, _phase in rows:
        flushed, pushed = int(flushed), int(pushed)
        if flushed == 0:   # killed before the first flush: no odometry may have reached the file yet
            try:
                rec = read_recording(tmp_path / name, allow_truncated=True)
            except ValueError as e:
                assert "Odometry" in str(e), (name, str(e))
                continue
        else:
            rec = read_recording(tmp_path / name, allow_truncated=True)
        n = len(rec.odom_t)
        assert flushed <= n <= pushed, (name, flushed, n, pushed)
        np.testing.assert_allclose(rec.odom_t, np.arange(n) * 0.05, atol=1e-9)
        np.testing.assert_allclose(rec.odom_pose[:, 0], np.arange(n) * 0.001, atol=1e-12)
        assert rec.n_readings >= 5 * flushed, (name, rec.n_readings, flushed)
        read += 1
    assert read >= 15
