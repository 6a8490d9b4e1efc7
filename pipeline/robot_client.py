"""Client of the robot server's network protocol (spec/robot_protocol.md, version 1).

Frames: a 4-byte big-endian payload length, then one UTF-8 JSON object. The first message is ``hello``
with the protocol version, the role (``control`` or ``monitor``) and the role's token; the server answers
``welcome`` (limits, the sonar ring, the fault hypotheses) or an ``error`` and closes.

:class:`RobotClient` is the protocol; the ``sonarslam robot`` commands that use it
(``status | run TRAJECTORY | gains | fault | stop | watch | record``) are in ``sonarslam.cli.robot``.
Tokens come from ``--token`` or the environment (``SONARSLAM_ROBOT_TOKEN``), or from the server's access
file (``--access FILE``, :func:`read_access_file`).

A control session must keep talking: the server's watchdog stops the motors when the control client is
silent for longer than ``limits.watchdog_s``, and a control client that disconnects mid-run stops the robot.
:meth:`RobotClient.wait_until` therefore pings while it waits.
"""
from __future__ import annotations

import base64
import json
import math
import os
import socket
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

from sonarslam.errors import SonarslamError, user_path

PROTOCOL_VERSION = 1
DEFAULT_PORT = 7654
MAX_REPLY_BYTES = 1 << 20


class RobotProtocolError(SonarslamError):
    """The server answered with an error, closed the connection, or broke the protocol."""

    def __init__(self, code: str, message: str):
        super().__init__(f"{code}: {message}")
        self.code = code


class RobotInputError(SonarslamError):
    """A bad access file, host address, trajectory file or live stream."""


def encode_frame(msg: dict) -> bytes:
    """One frame: 4-byte big-endian length + compact UTF-8 JSON."""
    body = json.dumps(msg, separators=(",", ":"), allow_nan=False).encode("utf-8")
    return struct.pack(">I", len(body)) + body


def read_access_file(path: str | Path) -> dict[str, str]:
    """``key = value`` lines of the server's access file (``#`` comments)."""
    out: dict[str, str] = {}
    with user_path(path, "access file"):
        text = Path(path).read_text()
    for n, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        if "=" not in line:
            raise RobotInputError(f"{path}:{n}: expected 'key = value'")
        k, v = line.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def parse_host(host: str) -> tuple[str, int]:
    """``HOST`` or ``HOST:PORT`` -> (host, port)."""
    if host.count(":") == 1:
        h, p = host.split(":")
        if not p.isdigit() or not 0 < int(p) < 65536:
            raise RobotInputError(f"host {host!r}: port {p!r} is not a number in 1..65535")
        return h, int(p)
    return host, DEFAULT_PORT


class RobotClient:
    """One authenticated session with the robot server.

    ``RobotClient(host, port, role, token)`` connects and says hello; ``welcome`` holds the server's
    answer. Requests return the reply dict or raise :class:`RobotProtocolError`. Telemetry frames that
    arrive while waiting for a reply are queued and returned by :meth:`telemetry`.
    """

    def __init__(self, host: str, port: int, role: str, token: str, timeout_s: float = 10.0):
        self.sock = socket.create_connection((host, port), timeout=timeout_s)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._buf = b""
        self._next_id = 1
        self._queued: list[dict] = []
        self.timeout_s = timeout_s
        self.role = role
        self.welcome = self._request({"type": "hello", "protocol": PROTOCOL_VERSION, "role": role,
                                      "token": token}, expect="welcome")

    # --- framing -------------------------------------------------------------------------------
    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass

    def __enter__(self) -> "RobotClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def send(self, msg: dict) -> None:
        self.sock.sendall(encode_frame(msg))

    def _recv_exact(self, n: int, deadline: float) -> bytes:
        while len(self._buf) < n:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("no complete frame from the robot server in time")
            self.sock.settimeout(left)
            try:
                chunk = self.sock.recv(max(65536, n - len(self._buf)))
            except socket.timeout:
                raise TimeoutError("no complete frame from the robot server in time") from None
            if not chunk:
                raise RobotProtocolError("closed", "the server closed the connection")
            self._buf += chunk
        out, self._buf = self._buf[:n], self._buf[n:]
        return out

    def recv(self, timeout_s: Optional[float] = None) -> dict:
        """The next frame (any type)."""
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        (n,) = struct.unpack(">I", self._recv_exact(4, deadline))
        if n == 0 or n > MAX_REPLY_BYTES:
            raise RobotProtocolError("bad_frame", f"server frame length {n} not in [1, {MAX_REPLY_BYTES}]")
        msg = json.loads(self._recv_exact(n, deadline).decode("utf-8"))
        if not isinstance(msg, dict):
            raise RobotProtocolError("bad_frame", "server frame is not a JSON object")
        return msg

    def _request(self, msg: dict, expect: str = "reply") -> dict:
        msg = dict(msg)
        msg["id"] = rid = self._next_id
        self._next_id += 1
        self.send(msg)
        while True:
            rep = self.recv()
            if rep.get("type") == "telemetry":
                self._queued.append(rep)
                continue
            if rep.get("type") == "error" and rep.get("id") in (rid, None):
                raise RobotProtocolError(rep.get("code", "error"), rep.get("message", ""))
            if rep.get("id") == rid and rep.get("type") in (expect, "pong"):
                return rep

    # --- requests ------------------------------------------------------------------------------
    def ping(self) -> dict:
        return self._request({"type": "ping"}, expect="pong")

    def status(self) -> dict:
        """The robot's state: mode, poses, probabilities, faults, run, loop, sonar, clients."""
        return self._request({"type": "status"})["status"]

    def run(self, waypoints, speed_mps: float = 0.08, corner_radius_m: float = 0.5,
            accel_mps2: float = 0.05) -> dict:
        """Start a trajectory through ``waypoints`` [[x, y], ...] (metres, axle midpoint)."""
        wp = [[float(x), float(y)] for x, y in waypoints]
        return self._request({"type": "run", "waypoints": wp, "speed_mps": speed_mps,
                              "corner_radius_m": corner_radius_m, "accel_mps2": accel_mps2})

    def stop(self) -> dict:
        return self._request({"type": "stop"})

    def estop(self) -> dict:
        return self._request({"type": "estop"})

    def clear_stop(self) -> dict:
        return self._request({"type": "clear_stop"})

    def gains(self, pi: Optional[dict] = None, smc: Optional[dict] = None) -> dict:
        msg: dict[str, Any] = {"type": "gains"}
        if pi:
            msg["pi"] = pi
        if smc:
            msg["smc"] = smc
        return self._request(msg)

    def inject_fault(self, kind: str, wheel: str, magnitude: Optional[float] = None,
                     at_s: Optional[float] = None) -> dict:
        """Simulated fault from robot time ``at_s`` (default: now)."""
        msg: dict[str, Any] = {"type": "fault", "action": "inject", "kind": kind, "wheel": wheel}
        if magnitude is not None:
            msg["magnitude"] = magnitude
        if at_s is not None:
            msg["at_s"] = float(at_s)
        return self._request(msg)

    def clear_faults(self) -> dict:
        return self._request({"type": "fault", "action": "clear"})

    def subscribe(self, rate_hz: float = 10.0, history: bool = False) -> dict:
        return self._request({"type": "subscribe", "rate_hz": rate_hz, "history": history})

    def recordings(self) -> list[dict]:
        return self._request({"type": "recordings"})["recordings"]

    def fetch(self, name: str, dest: str | Path, chunk_bytes: int = 262144) -> Path:
        """Download recording ``name`` to ``dest`` (written to a temp file, then renamed)."""
        dest = Path(dest)
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest.with_name(f".{dest.name}.part")
        offset = 0
        with open(tmp, "wb") as f:
            while True:
                rep = self._request({"type": "fetch", "name": name, "offset": offset, "max_bytes": chunk_bytes})
                data = base64.b64decode(rep["data_b64"])
                f.write(data)
                offset += len(data)
                if rep["eof"]:
                    break
        os.replace(tmp, dest)
        return dest

    def telemetry(self, timeout_s: Optional[float] = None) -> dict:
        """The next telemetry frame (after :meth:`subscribe`)."""
        if self._queued:
            return self._queued.pop(0)
        while True:
            m = self.recv(timeout_s)
            if m.get("type") == "telemetry":
                return m
            if m.get("type") == "error":
                raise RobotProtocolError(m.get("code", "error"), m.get("message", ""))

    def wait_run(self, run_id: int, ended: bool, timeout_s: float) -> dict:
        """Wait until run ``run_id`` has started (the loop applies commands at its next period) or,
        with ``ended``, until its recording tail is over."""
        def ok(s: dict) -> bool:
            r = s["run"]
            return r["id"] == run_id and (not r["active"] if ended else True)
        return self.wait_until(ok, timeout_s, poll_s=0.02 if not ended else 0.1)

    def wait_until(self, predicate: Callable[[dict], bool], timeout_s: float, poll_s: float = 0.1) -> dict:
        """Poll ``status`` (which also feeds the control watchdog) until ``predicate(status)``."""
        deadline = time.monotonic() + timeout_s
        while True:
            st = self.status()
            if predicate(st):
                return st
            if time.monotonic() > deadline:
                raise TimeoutError(f"robot did not reach the awaited state in {timeout_s} s "
                                   f"(mode {st['mode']}, t {st['t_s']:.1f} s)")
            time.sleep(poll_s)


@dataclass
class LiveRecording:
    """Accumulates history telemetry (``subscribe(history=True)``) into the arrays of a Recording."""

    samples: list = field(default_factory=list)
    readings: list = field(default_factory=list)
    lost: int = 0

    def add(self, telemetry: dict) -> None:
        self.samples.extend(telemetry.get("samples", []))
        self.readings.extend(telemetry.get("readings", []))
        self.lost += int(telemetry.get("samples_lost", 0))

    def to_recording(self, welcome: dict, metadata: Optional[dict] = None):
        """The Recording (odometry of A, truth when the server has it, sonar ranges; NaN = no echo)."""
        from .recording import Recording, Ring, Sensor
        if len(self.samples) < 2:
            raise RobotInputError("live recording: fewer than 2 odometry samples received")
        s = np.array([row[:7] for row in self.samples], dtype=float)
        ring_d = welcome["ring"]
        ring = Ring(ring_d["name"], tuple(Sensor(**{k: float(v) if k != "radiation_type" else int(v)
                                                     for k, v in d.items()}) for d in ring_d["sensors"]))
        if self.readings:
            r = np.array([[row[0], row[1], math.nan if row[2] is None else row[2]] for row in self.readings],
                         dtype=float)
            order = np.lexsort((r[:, 1], r[:, 0]))
            r = r[order]
            range_t, range_sensor, range_m = r[:, 0], r[:, 1].astype(int), r[:, 2]
        else:
            range_t, range_sensor, range_m = np.zeros(0), np.zeros(0, dtype=int), np.zeros(0)
        meta = {"source": "robot-server live stream", "samples_lost": self.lost, **(metadata or {})}
        return Recording(s[:, 0], s[:, 1:4], range_t, range_sensor, range_m, ring, s[:, 0], s[:, 4:7], meta)


def load_trajectory(path: str | Path) -> dict:
    """A trajectory file: YAML/JSON with ``waypoints: [[x, y], ...]`` and optional ``speed_mps``,
    ``corner_radius_m``, ``accel_mps2``."""
    from .yaml_file import load_yaml_file
    d = load_yaml_file(path, "trajectory file", RobotInputError)
    if not isinstance(d, dict) or "waypoints" not in d:
        raise RobotInputError(f"{path}: a trajectory file needs 'waypoints: [[x_m, y_m], ...]'")
    wp = d["waypoints"]
    if not isinstance(wp, list) or len(wp) < 2 or not all(isinstance(p, list) and len(p) == 2 for p in wp):
        raise RobotInputError(f"{path}: field waypoints must be a list of at least 2 [x_m, y_m] pairs")
    unknown = set(d) - {"waypoints", "speed_mps", "corner_radius_m", "accel_mps2"}
    if unknown:
        raise RobotInputError(f"{path}: unknown field(s) {sorted(unknown)}")
    return d


def record_live(c: RobotClient, duration_s: float = 0.0, rate_hz: float = 10.0,
                stop_when: Optional[Callable[[dict], bool]] = None) -> LiveRecording:
    """Collect history telemetry until ``duration_s`` wall seconds pass, or (0) the active run ends."""
    c.subscribe(rate_hz, history=True)
    live = LiveRecording()
    t0 = time.monotonic()
    seen_active = False
    last_ping = t0
    while True:
        m = c.telemetry(timeout_s=10.0)
        live.add(m)
        seen_active |= bool(m["run"]["active"])
        if stop_when is not None and stop_when(m):
            break
        if duration_s > 0 and time.monotonic() - t0 >= duration_s:
            break
        if duration_s <= 0 and stop_when is None and seen_active and not m["run"]["active"]:
            break
        if time.monotonic() - last_ping > 5.0:   # keep the idle limit away
            c.send({"type": "ping"})
            last_ping = time.monotonic()
    return live


__all__ = ["PROTOCOL_VERSION", "RobotClient", "RobotInputError", "RobotProtocolError", "LiveRecording",
           "encode_frame", "load_trajectory", "parse_host", "read_access_file", "record_live"]
