"""The robot-server as a live source (spec/robot_protocol.md): telemetry with ``history: true``.

Readings come only in history telemetry (``subscribe`` with ``history: true``): every control period since
the previous frame, ``samples`` [[t, odom x, y, yaw, truth x, y, yaw, mode]] and ``readings`` [[t, sensor,
range | null]]. A subscriber that does not read loses whole telemetry frames (the server caps its output
buffer at 8 MiB), so a thread of its own drains the socket into an unbounded queue as frames arrive, and
the mapper takes them from the queue in order: when it falls behind, the queue grows and the lag (now
minus the arrival of the frame just mapped) says by how much; nothing is dropped. ``samples_lost`` (the
server's 20,000-period history overran) is counted and reported, never hidden.
"""
from __future__ import annotations

import math
import queue
import socket
import threading
import time
from pathlib import Path
from typing import Callable, Iterator, Optional

import numpy as np

from ..recording import Ring, Sensor
from ..robot_client import RobotClient, RobotProtocolError, parse_host, read_access_file
from .sources import Chunk, LiveSourceError

TELEMETRY_RATE_HZ = 20.0     # frames per wall second asked of the server
DRAIN_TIMEOUT_S = 60.0       # no telemetry frame for this long: the server is gone


def ring_of_welcome(welcome: dict) -> Ring:
    """The sonar ring the server announces in its welcome message."""
    d = welcome["ring"]
    return Ring(d["name"], tuple(Sensor(**{k: float(v) if k != "radiation_type" else int(v) for k, v in s.items()})
                                 for s in d["sensors"]))


class TelemetryDrain:
    """Reads telemetry frames in a thread into a queue of (arrival perf_counter, frame)."""

    def __init__(self, client: RobotClient) -> None:
        self.client = client
        self.frames: "queue.Queue[tuple[float, object]]" = queue.Queue()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="robot-telemetry", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        # No read timeout: a timeout inside a frame would lose its length prefix (RobotClient.recv), and
        # the server sends telemetry at TELEMETRY_RATE_HZ whatever the robot does; closing the socket
        # (``stop``) ends the read.
        while not self._stop.is_set():
            try:
                m = self.client.telemetry(timeout_s=DRAIN_TIMEOUT_S)
            except (RobotProtocolError, OSError, ValueError) as e:   # TimeoutError is an OSError
                if not self._stop.is_set():
                    self.frames.put((time.perf_counter(), e))
                return
            self.frames.put((time.perf_counter(), m))

    def stop(self) -> None:
        self._stop.set()
        try:
            self.client.sock.shutdown(socket.SHUT_RDWR)     # wakes the blocked read
        except OSError:
            pass
        self.client.close()


def frame_chunk(frame: dict, arrival: float, last_odom_t: float) -> Chunk:
    """A telemetry frame as a Chunk (readings sorted by time and sensor; odometry samples not after the
    previous one are left out and counted in ``notes['odometry_not_increasing']``)."""
    s = np.array([row[:7] for row in frame.get("samples", [])], dtype=float).reshape(-1, 7)
    keep = np.r_[s[:1, 0] > last_odom_t, np.diff(s[:, 0]) > 0] if len(s) else np.zeros(0, bool)
    dropped = int(len(s) - keep.sum())
    s = s[keep]
    rd = frame.get("readings", [])
    r = np.array([[row[0], row[1], math.nan if row[2] is None else row[2]] for row in rd], dtype=float).reshape(-1, 3)
    r = r[np.lexsort((r[:, 1], r[:, 0]))]
    truth = None
    if len(s) and np.all(np.isfinite(s[:, 4:7])):
        truth = (s[:, 0].copy(), s[:, 4:7].copy())
    t_end = float(max(s[-1, 0] if len(s) else -np.inf, r[-1, 0] if len(r) else -np.inf))
    return Chunk(s[:, 0], s[:, 1:4], r[:, 0], r[:, 1].astype(np.int64), r[:, 2], t_end, arrival, truth,
                 notes={"odometry_not_increasing": dropped, "samples_lost": int(frame.get("samples_lost", 0))})


def open_robot(host: str, token: Optional[str], access: Optional[Path], ring: Optional[Ring],
               duration_s: Optional[float], log: Callable[[str], None] = print
               ) -> tuple[Iterator[Chunk], Ring, dict]:
    """Connect as a monitor, subscribe with history; returns the chunks (until ``duration_s`` wall seconds,
    or the end of the robot's run once one was seen active), the ring (``ring`` or the welcome's) and the
    metadata for the outputs."""
    if token is None and access is not None:
        token = read_access_file(access).get("monitor_token")
    if not token:
        raise LiveSourceError("--robot needs a monitor token: --token, SONARSLAM_ROBOT_TOKEN or --access FILE")
    h, p = parse_host(host)
    try:
        client = RobotClient(h, p, "monitor", token)
    except OSError as e:
        raise LiveSourceError(f"--robot {host}: {e}") from None
    except RobotProtocolError as e:
        raise LiveSourceError(f"--robot {host}: {e}") from None
    ring_used = ring if ring is not None else ring_of_welcome(client.welcome)
    client.subscribe(TELEMETRY_RATE_HZ, history=True)
    log(f"robot: subscribed to {h}:{p} (history), ring {ring_used.name}")
    meta = {"source": f"robot-server {h}:{p} live", "server": f"{h}:{p}"}
    return _chunks(client, duration_s, log, meta), ring_used, meta


def _chunks(client: RobotClient, duration_s: Optional[float], log: Callable[[str], None],
            meta: dict) -> Iterator[Chunk]:
    drain = TelemetryDrain(client)
    t0 = time.monotonic()
    last_ping = t0
    seen_active = False
    last_t = -np.inf
    lost = not_increasing = 0
    try:
        while True:
            if duration_s is not None and time.monotonic() - t0 >= duration_s:
                break
            try:
                arrival, m = drain.frames.get(timeout=1.0)
            except queue.Empty:
                continue
            if isinstance(m, Exception):
                raise LiveSourceError(f"robot telemetry: {m}")
            chunk = frame_chunk(m, arrival, last_t)
            chunk.queued = drain.frames.qsize()
            if len(chunk.odom_t):
                last_t = float(chunk.odom_t[-1])
            if chunk.notes["samples_lost"]:
                lost += chunk.notes["samples_lost"]
                log(f"robot: the server's history overran, {chunk.notes['samples_lost']} control periods lost "
                    f"({lost} in all)")
            not_increasing += chunk.notes["odometry_not_increasing"]
            meta.update(samples_lost=lost, odometry_not_increasing=not_increasing)
            yield chunk
            active = bool(m.get("run", {}).get("active"))
            seen_active |= active
            if duration_s is None and seen_active and not active:
                break
            if time.monotonic() - last_ping > 5.0:      # the server's idle limit
                client.send({"type": "ping"})
                last_ping = time.monotonic()
    finally:
        drain.stop()
        client.close()
