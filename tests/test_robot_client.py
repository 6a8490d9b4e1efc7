"""The Python client of spec/robot_protocol.md against the real robot-server on loopback.

Framing golden bytes, the hello/welcome exchange, role refusals, error codes, telemetry with history
turned into a Recording (the ``record`` command's path), trajectory files, and the typer sub-app.
"""
from __future__ import annotations

import json
import socket
import struct

import numpy as np
import pytest
from typer.testing import CliRunner

from sonarslam.pipeline.mcap_io import read_recording, write_recording
from sonarslam.cli.robot import robot_app
from sonarslam.pipeline.robot_client import (RobotClient, RobotProtocolError, encode_frame, load_trajectory,
                                             parse_host, record_live)
from test_robot_e2e import MONITOR, WORLD, Server


@pytest.fixture
def server(tmp_path):
    s = Server(tmp_path, "--world", str(WORLD), time_scale=20.0)
    yield s
    s.close()


def test_frame_golden_bytes():
    # {"type":"ping"} is 15 bytes: length 00 00 00 0F, then the compact JSON.
    assert encode_frame({"type": "ping"}) == b"\x00\x00\x00\x0f" + b'{"type":"ping"}'
    with pytest.raises(ValueError):
        encode_frame({"x": float("nan")})   # JSON has no NaN: refused on the client side


def test_parse_host():
    assert parse_host("127.0.0.1") == ("127.0.0.1", 7654)
    assert parse_host("127.0.0.1:9") == ("127.0.0.1", 9)
    with pytest.raises(ValueError, match="port"):
        parse_host("127.0.0.1:x")


def test_welcome_roles_and_errors(server):
    with server.client("monitor") as m:
        assert m.welcome["protocol"] == 1 and m.welcome["role"] == "monitor"
        assert m.welcome["ring"]["name"] == "thesis-ez0-5"
        assert m.welcome["hypotheses"][0] == "nominal"
        assert m.status()["mode"] == "idle"
        with pytest.raises(RobotProtocolError) as e:
            m.run([[0, 0], [1, 0]])
        assert e.value.code == "forbidden"
    with pytest.raises(RobotProtocolError) as e:
        RobotClient("127.0.0.1", server.port, "control", MONITOR)
    assert e.value.code == "auth_failed"
    with server.client("control") as c:
        with pytest.raises(RobotProtocolError) as e:
            c.run([[0, 0]])
        assert e.value.code == "bad_request" and "waypoints" in str(e.value)
        with pytest.raises(RobotProtocolError) as e:
            c.inject_fault("flat_tyre", "left")
        assert e.value.code == "bad_request" and "kind" in str(e.value)
        with pytest.raises(RobotProtocolError) as e:
            server.client("control")
        assert e.value.code == "control_busy"
        assert c.gains(pi={"kp": 0.05})["type"] == "reply"
        # applied by the loop at its next period
        c.wait_until(lambda st: st["gains"]["pi"]["kp"] == pytest.approx(0.05), timeout_s=5)


def test_garbage_bytes_get_an_error_and_close(server):
    s = socket.create_connection(("127.0.0.1", server.port), timeout=5)
    s.sendall(struct.pack(">I", 4) + b"\xff\xfe{[")
    n = struct.unpack(">I", s.recv(4))[0]
    msg = json.loads(s.recv(n))
    assert msg["type"] == "error" and msg["code"] == "bad_json"
    assert s.recv(10) == b""      # closed: garbage before hello is not tolerated
    s.close()


def test_live_stream_becomes_a_recording(server, tmp_path):
    with server.client("control") as c, server.client("monitor") as m:
        rid = c.run([[0, 0], [1.5, 0]], speed_mps=0.1)["run_id"]
        live = record_live(m, rate_hz=20, stop_when=lambda t: t["run"]["id"] == rid and not t["run"]["active"]
                           and t["t_s"] > 1.0)
        rec = live.to_recording(m.welcome)
    assert live.lost == 0
    # one sample per 50 ms period, consecutive
    assert np.allclose(np.diff(rec.odom_t), 0.05)
    assert rec.n_readings == 5 * len(rec.odom_t)
    assert rec.truth_pose[-1, 0] == pytest.approx(1.5, abs=0.02)
    out = tmp_path / "live.mcap"
    write_recording(rec, out)
    back = read_recording(out)
    assert len(back.odom_t) == len(rec.odom_t) and back.ring.name == "thesis-ez0-5"


def test_trajectory_file_rules(tmp_path):
    p = tmp_path / "t.yaml"
    p.write_text("waypoints: [[0, 0], [1, 0]]\nspeed_mps: 0.1\n")
    assert load_trajectory(p)["speed_mps"] == 0.1
    p.write_text("waypoints: [[0, 0]]\n")
    with pytest.raises(ValueError, match="at least 2"):
        load_trajectory(p)
    p.write_text("waypoints: [[0, 0], [1, 0]]\nspeed: 3\n")
    with pytest.raises(ValueError, match="unknown field"):
        load_trajectory(p)


def test_cli_status_run_and_stop(server, tmp_path):
    runner = CliRunner()
    host = f"127.0.0.1:{server.port}"
    r = runner.invoke(robot_app, ["status", host, "--access", str(server.access)])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["mode"] == "idle"
    traj = tmp_path / "t.yaml"
    traj.write_text("waypoints: [[0, 0], [1, 0]]\nspeed_mps: 0.1\n")
    r = runner.invoke(robot_app, ["run", str(traj), "--host", host, "--access", str(server.access),
                                  "--fetch", str(tmp_path / "r.mcap")])
    assert r.exit_code == 0, r.output
    assert "finished: mode done" in r.output
    assert read_recording(tmp_path / "r.mcap").truth_t is not None
    r = runner.invoke(robot_app, ["stop", host, "--token", "wrong-token-0000000000"])
    assert r.exit_code == 2 and "auth_failed" in r.output
