"""`sonarslam live --robot` against the simulated robot-server (the setup of tests/test_robot_e2e.py):
the live map of the hallway drive scored against the simulator's truth, and the telemetry-frame parsing.

The server runs ``--sim`` on the hallway world at 50x real time, its readings either the beam-cone world
model read directly or, with the board in the loop as in test_robot_e2e, the firmware's packets from
``board_sim --feed`` on a pseudo-terminal; ``sonarslam live`` subscribes as a monitor with history before
the control client starts the run, and stops when the run ends; the input it received (``--record-input``)
mapped offline in online mode gives the same result."""
from __future__ import annotations

import contextlib
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from sonarslam.pipeline.live.robot import frame_chunk
from test_robot_e2e import HALLWAY, MONITOR, ROOT, WORLD, Server, board_in_loop


@contextlib.contextmanager
def _robot(tmp_path, board: bool):
    """The simulated robot server on the hallway world; with ``board``, its readings through the board."""
    if not board:
        srv = Server(tmp_path, "--world", str(WORLD), "--seed", "3", time_scale=50.0)
        try:
            yield srv
        finally:
            srv.close()
        return
    with board_in_loop(tmp_path) as (fifo, pty, _):
        srv = Server(tmp_path, "--world", str(WORLD), "--board-feed", str(fifo), "--sonar-serial", pty,
                     "--seed", "3", time_scale=50.0)
        try:
            yield srv
        finally:
            srv.close()


def test_telemetry_frame_to_chunk():
    frame = {"samples": [[1.0, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 1], [0.9, 9, 9, 9, 0, 0, 0, 1],
                         [1.01, 0.2, 0.2, 0.3, 0.1, 0.0, 0.0, 1]],
             "readings": [[1.005, 2, None], [1.0, 4, 1.5], [1.0, 1, 0.7]], "samples_lost": 3}
    c = frame_chunk(frame, 5.0, last_odom_t=0.5)
    # the sample at 0.9 s is not after 1.0 s: left out and counted
    assert c.odom_t.tolist() == [1.0, 1.01] and c.notes["odometry_not_increasing"] == 1
    assert c.odom_pose.tolist() == [[0.1, 0.2, 0.3], [0.2, 0.2, 0.3]]
    # readings in time then sensor order, null = no echo
    assert c.range_t.tolist() == [1.0, 1.0, 1.005] and c.range_sensor.tolist() == [1, 4, 2]
    assert c.range_m[:2].tolist() == [0.7, 1.5] and math.isnan(c.range_m[2])
    assert c.truth[0].tolist() == [1.0, 1.01] and c.t_end == 1.01 and c.due_wall == 5.0
    assert c.notes["samples_lost"] == 3


@pytest.mark.slow
@pytest.mark.parametrize("board", [False, True], ids=["world-model", "board-in-the-loop"])
def test_live_robot_hallway_map_ate(tmp_path, board):
    out = tmp_path / "live"
    live = None
    with _robot(tmp_path, board) as srv:
        try:
            live = subprocess.Popen([sys.executable, "-m", "sonarslam.cli", "live", "--robot",
                                     f"127.0.0.1:{srv.port}", "--token", MONITOR, "-o", str(out), "--no-foxglove",
                                     "--record-input", str(tmp_path / "input.mcap")],
                                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
            lines = []
            for line in live.stdout:
                lines.append(line)
                if "robot: subscribed" in line:
                    break
            assert any("robot: subscribed" in ln for ln in lines), "".join(lines)
            with srv.client("control") as c:
                rep = c.run(HALLWAY, speed_mps=0.08, corner_radius_m=1.0)
                c.wait_run(rep["run_id"], False, 10)
                st = c.wait_run(rep["run_id"], True, timeout_s=120)
                assert st["mode"] == "done"
                c.wait_until(lambda s: all(r["complete"] for r in c.recordings()), timeout_s=10)
                c.fetch("run-001.mcap", tmp_path / "hallway.mcap")
                if board:
                    son = st["sonar"]
                    assert son["source"] == "serial" and son["board_feed"] is True, son
            rest = live.communicate(timeout=120)[0]
        finally:
            if live is not None and live.poll() is None:
                live.kill()
    text = "".join(lines) + rest
    assert live.returncode == 0, text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["input"]["duration_s"] > 500.0
    assert summary["input"]["source"].startswith("robot-server 127.0.0.1:")
    r = subprocess.run([sys.executable, "-m", "sonarslam.cli", "evaluate", str(out), "--truth",
                        str(tmp_path / "hallway.mcap")], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    lv = summary["backend_details"]["live"]
    print(f"live --robot: ATE {m['ate_rmse_m']:.3f} m, {summary['backend_details']['submaps']} submaps, "
          f"lag max {lv['lag_max_s']:.2f} s, median {lv['lag_median_s']:.3f} s")
    # The live result is the offline online-mode run of the input it received (--record-input): what the
    # robot sends, not when it arrives, decides the map. The recording keeps stamps in whole nanoseconds and
    # ISAM2's relinearisation decisions amplify that: trajectories 3e-8 to 1.8e-4 m apart, maps identical in
    # four runs (2026-12-22); allowed: 1 mm, 0.1 % of the map's cells.
    cfg = tmp_path / "online.yaml"
    cfg.write_text("graph:\n  solver:\n    online: true\n")
    r = subprocess.run([sys.executable, "-m", "sonarslam.cli", "map", str(tmp_path / "input.mcap"), "-c", str(cfg),
                        "-o", str(tmp_path / "offline")], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    ma, mb = ((d / "map.pgm").read_bytes() for d in (out, tmp_path / "offline"))
    assert len(ma) == len(mb) and np.mean(np.frombuffer(ma, np.uint8) != np.frombuffer(mb, np.uint8)) <= 1e-3
    a, b = (np.loadtxt(d / "trajectory.tum") for d in (out, tmp_path / "offline"))
    assert a.shape == b.shape and np.allclose(a, b, rtol=0.0, atol=1e-3)
    # Which map a drive gives varies from drive to drive: the server runs on the wall clock, so each run's
    # input starts at another moment of the idle robot's sensor noise and is another drive. The hallway's
    # odometry is near exact (ATE 1.4 mm) and the online graph's line factors alone move the map: 19 runs on
    # the idle machine 0.015-0.067 m, fresh-clone CI runs under load up to 0.163 m (2026-12-22). What this
    # test pins is the equality above; the bound only refuses a live map that is no map (a frame or stamp
    # error gives metres).
    assert m["ate_rmse_m"] <= 0.30
