"""`sonarslam live --replay ... --rate max` watched as a Foxglove client would: the WebSocket handshake with
the SDK's subprotocol, advertise, subscribe, message data, each decoded per its channel's encoding (JSON, or
CDR by the rosbags typestore's ROS 2 definitions); the map and trajectory checked against the files written
at the end.

The client is a few lines of RFC 6455 over a socket (no WebSocket package is a dependency of the project);
the Foxglove protocol itself is spoken by the server (foxglove-sdk) only."""
from __future__ import annotations

import base64
import hashlib
import json
import os
import re
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sonarslam.evaluation.sim import simulate
from sonarslam.gridmap.export import load_map_server
from sonarslam.pipeline.config import Config
from sonarslam.pipeline.mcap_io import typestore, write_recording

SUBPROTOCOL = "foxglove.sdk.v1"      # foxglove-sdk 0.30 (older servers: foxglove.websocket.v1)
GUID = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11"


class WsClient:
    """The client side of RFC 6455: handshake, masked text frames out, frames in."""

    def __init__(self, host: str, port: int, subprotocol: str, timeout_s: float = 30.0) -> None:
        self.sock = socket.create_connection((host, port), timeout=timeout_s)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                           f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                           f"Sec-WebSocket-Protocol: {subprotocol}\r\n\r\n").encode())
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ConnectionError("closed during the handshake")
            head += chunk
        head, self._buf = head.split(b"\r\n\r\n", 1)
        lines = head.decode().split("\r\n")
        assert lines[0].split()[1] == "101", lines[0]
        hdr = {k.strip().lower(): v.strip() for k, v in (ln.split(":", 1) for ln in lines[1:])}
        accept = base64.b64encode(hashlib.sha1((key + GUID).encode()).digest()).decode()
        assert hdr["sec-websocket-accept"] == accept
        self.subprotocol = hdr.get("sec-websocket-protocol")

    def _read(self, n: int) -> bytes:
        while len(self._buf) < n:
            chunk = self.sock.recv(1 << 20)
            if not chunk:
                raise ConnectionError("closed")
            self._buf += chunk
        out, self._buf = self._buf[:n], self._buf[n:]
        return out

    def send_text(self, text: str) -> None:
        payload = text.encode()
        mask = os.urandom(4)
        n = len(payload)
        head = bytes([0x81]) + (bytes([0x80 | n]) if n < 126 else
                                bytes([0x80 | 126]) + struct.pack(">H", n) if n < 65536 else
                                bytes([0x80 | 127]) + struct.pack(">Q", n))
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
        self.sock.sendall(head + mask + masked)

    def recv(self) -> tuple[int, bytes]:
        """(opcode, payload) of the next whole message (continuations joined; pings answered)."""
        data, opcode = b"", None
        while True:
            b0, b1 = self._read(2)
            op, fin = b0 & 0x0F, b0 & 0x80
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._read(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._read(8))[0]
            mask = self._read(4) if b1 & 0x80 else None
            payload = self._read(n)
            if mask:
                payload = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
            if op == 0x9:                                   # ping -> pong
                self.sock.sendall(bytes([0x8A, 0x80 | len(payload)]) + b"\0\0\0\0" + payload)
                continue
            if op != 0:
                opcode = op
            data += payload
            if fin:
                return opcode, data


def _collect(port: int, proc: subprocess.Popen) -> tuple[str, dict, list]:
    """Connect, subscribe to every advertised channel, read until the 'done' status; returns the
    subprotocol, {channel id: advertisement} and [(topic, log_time_ns, decoded message, payload bytes)]: a
    JSON channel's message as a dict, a ``cdr`` one's as the rosbags message of its advertised schema name."""
    ws = WsClient("127.0.0.1", port, SUBPROTOCOL)
    channels: dict = {}
    msgs: list = []
    subs: dict = {}
    done = False
    deadline = time.monotonic() + 240
    while not done and time.monotonic() < deadline:
        op, data = ws.recv()
        if op == 0x1:
            m = json.loads(data)
            if m["op"] == "advertise":
                new = [c for c in m["channels"] if c["id"] not in channels]
                for c in new:
                    channels[c["id"]] = c
                    subs[len(subs) + 1] = c["id"]
                ws.send_text(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": sid, "channelId": cid} for sid, cid in subs.items() if cid in {c["id"] for c in new}]}))
        elif op == 0x2:
            assert data[0] == 0x01                          # message data
            sid, log_ns = struct.unpack_from("<IQ", data, 1)
            ch = channels[subs[sid]]
            topic, payload = ch["topic"], data[13:]
            if ch["encoding"] == "json":
                body = json.loads(payload)
            else:
                assert ch["encoding"] == "cdr" and ch["schemaEncoding"] == "ros2msg", ch
                body = typestore().deserialize_cdr(payload, ch["schemaName"])
            msgs.append((topic, log_ns, body, payload))
            done = topic == "/status" and body.get("state") == "done"
        elif op == 0x8:
            break
    return ws.subprotocol, channels, msgs


@pytest.mark.slow
def test_live_replay_seen_by_a_foxglove_client(tmp_path):
    rec = simulate("thesis-hallway", seed=2, duration_s=240.0)
    write_recording(rec, tmp_path / "h.mcap")
    out = tmp_path / "out"
    env = {**os.environ, "COLUMNS": "200"}
    proc = subprocess.Popen([sys.executable, "-m", "sonarslam.cli", "live", "--replay", str(tmp_path / "h.mcap"),
                             "--rate", "max", "-o", str(out), "--foxglove-port", "0", "--wait-client", "60",
                             "--hold", "2", "--map-interval", "0", "--record-view", str(tmp_path / "view.mcap")],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        port = None
        lines = []
        for line in proc.stdout:
            lines.append(line)
            m = re.search(r"ws://127\.0\.0\.1:(\d+)", line)
            if m:
                port = int(m.group(1))
                break
        assert port, "".join(lines)
        subprotocol, channels, msgs = _collect(port, proc)
        rest = proc.communicate(timeout=120)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, "".join(lines) + rest
    assert subprotocol == SUBPROTOCOL
    topics = {c["topic"]: c for c in channels.values()}
    assert topics["/map_grid"]["schemaName"] == "foxglove.Grid" and topics["/map_grid"]["encoding"] == "json"
    assert topics["/trajectory"]["schemaName"] == "foxglove.PosesInFrame"
    grids = [b for t, _, b, _ in msgs if t == "/map_grid"]
    trajs = [b for t, _, b, _ in msgs if t == "/trajectory"]
    assert len(grids) >= 2 and len(trajs) >= 2          # live ones and the final one
    c = Config().grid.cell_size_m
    for g in grids:
        assert g["cell_size"] == {"x": c, "y": c} and g["frame_id"] == "map"
        cells = np.frombuffer(base64.b64decode(g["data"]), dtype="<f4")
        assert len(cells) == g["column_count"] * (len(cells) // g["column_count"])
        assert np.all((cells >= 0) & (cells <= 1)) and np.any(cells > 0.5)
    # the last map is the final render: map.yaml's resolution, origin and the pgm's size
    trinary, resolution, origin = load_map_server(out / "map.yaml")
    last = grids[-1]
    rows = len(base64.b64decode(last["data"])) // last["row_stride"]
    assert resolution == pytest.approx(c)
    assert (rows, last["column_count"]) == trinary.shape
    assert last["pose"]["position"]["x"] == pytest.approx(origin[0], abs=1e-9)
    assert last["pose"]["position"]["y"] == pytest.approx(origin[1], abs=1e-9)
    # the live maps grow towards it: the last live map covers most of the final extent
    live = grids[-2]
    live_rows = len(base64.b64decode(live["data"])) // live["row_stride"]
    assert live_rows * live["column_count"] > 0.5 * rows * last["column_count"]
    # the last trajectory ends where trajectory.tum ends
    tum = np.loadtxt(out / "trajectory.tum")
    end = trajs[-1]["poses"][-1]["position"]
    assert (end["x"], end["y"]) == pytest.approx((tum[-1, 1], tum[-1, 2]), abs=1e-6)
    statuses = [b for t, _, b, _ in msgs if t == "/status"]
    assert statuses[-1]["state"] == "done" and statuses[-1]["submaps"] == json.loads(
        (out / "summary.json").read_text())["backend_details"]["submaps"]
    assert any(t == "/tf" for t, _, _, _ in msgs) and any(t == "/sonar/points" for t, _, _, _ in msgs)
    _check_occupancy(topics, msgs, out, trinary, origin)
    # --record-view holds the same messages; the snapshot draws them
    from sonarslam.pipeline.live.snapshot import draw, last_messages
    rec = last_messages(tmp_path / "view.mcap")
    assert rec["/map_grid"] == last and rec["/trajectory"] == trajs[-1] and rec["/status"]["state"] == "done"
    with open(tmp_path / "view.mcap", "rb") as f:
        from mcap.reader import make_reader
        reader = make_reader(f)
        recorded = [(s.encoding, c.message_encoding, m.log_time, m.data)
                    for s, c, m in reader.iter_messages(topics=["/map"], log_time_order=True)]
    sent = [(ns, raw) for t, ns, _, raw in msgs if t == "/map"]
    assert {(e, me) for e, me, _, _ in recorded} == {("ros2msg", "cdr")}
    assert [(ns, raw) for _, _, ns, raw in recorded] == sent
    # an independent decoder that reads the message definition from the file (as Foxglove does) agrees
    from mcap_ros2.decoder import DecoderFactory
    with open(tmp_path / "view.mcap", "rb") as f:
        decoded = [m for _, _, _, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
            topics=["/map"], log_time_order=True)]
    assert len(decoded) == len(sent)
    assert np.array_equal(np.asarray(decoded[-1].data, dtype=np.int8).reshape(trinary.shape), trinary)
    draw(rec, tmp_path / "view.png")
    assert (tmp_path / "view.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _check_occupancy(topics: dict, msgs: list, out: Path, trinary: np.ndarray, origin) -> None:
    """/map (nav_msgs/msg/OccupancyGrid, CDR) against /map_grid sent at the same log time, and its last
    message against map.pgm / map.yaml and the schema against result.mcap's /map."""
    ch = topics["/map"]
    assert (ch["schemaName"], ch["schemaEncoding"], ch["encoding"]) == ("nav_msgs/msg/OccupancyGrid", "ros2msg", "cdr")
    assert ch["schema"] == typestore().generate_msgdef("nav_msgs/msg/OccupancyGrid", ros_version=2)[0]
    from mcap.reader import make_reader
    with open(out / "result.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    result_map = next(c for c in summary.channels.values() if c.topic == "/map")
    assert summary.schemas[result_map.schema_id].data.decode() == ch["schema"]
    grids = [(ns, b) for t, ns, b, _ in msgs if t == "/map_grid"]
    occs = [(ns, b) for t, ns, b, _ in msgs if t == "/map"]
    assert [ns for ns, _ in occs] == [ns for ns, _ in grids]       # each Grid has its OccupancyGrid
    cfg = Config()
    c, p_occ, p_free = cfg.grid.cell_size_m, cfg.grid.occupied_prob, cfg.grid.free_prob
    for (ns, g), (_, m) in zip(grids, occs):
        assert m.header.frame_id == "map" and m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == ns
        assert m.info.resolution == pytest.approx(c, rel=1e-6)         # float32 on the wire
        prob = np.frombuffer(base64.b64decode(g["data"]), dtype="<f4").reshape(-1, g["column_count"])
        assert (m.info.height, m.info.width) == prob.shape
        assert (m.info.origin.position.x, m.info.origin.position.y) == (g["pose"]["position"]["x"],
                                                                        g["pose"]["position"]["y"])
        assert m.info.origin.orientation.w == 1.0
        data = np.asarray(m.data, dtype=np.int8).reshape(prob.shape)
        assert set(np.unique(data).tolist()) <= {-1, 0, 100} and np.any(data == 100) and np.any(data == 0)
        # the Grid's probability thresholded as the final map is (cells within float32 rounding of a
        # threshold may fall either way in the final render, which compares log-odds)
        edge = (np.abs(prob - p_occ) < 1e-6) | (np.abs(prob - p_free) < 1e-6)
        assert np.all(((data == 100) == (prob > p_occ)) | edge)
        assert np.all(((data == 0) == (prob < p_free)) | edge)
    # the last one is the final map: map.pgm cell for cell, map.yaml's origin
    last = occs[-1][1]
    assert np.array_equal(np.asarray(last.data, dtype=np.int8).reshape(last.info.height, last.info.width), trinary)
    assert (last.info.origin.position.x, last.info.origin.position.y) == pytest.approx(origin[:2], abs=1e-9)


def test_layout_file_is_the_generated_one_and_names_the_viewer_topics():
    import sonarslam.pipeline.live.layout as layout
    from sonarslam.pipeline.live.foxglove_viewer import TOPICS
    root = Path(__file__).resolve().parents[1]
    text = (root / "docs" / "foxglove" / "live-layout.json").read_text()
    assert text == layout.layout_json(), "regenerate: python -m sonarslam.pipeline.live.layout docs/foxglove/live-layout.json"
    d = json.loads(text)
    three_d = d["content"]["items"][0]["content"]
    assert three_d["panelType"] == "ThreeDee"
    assert set(three_d["config"]["topics"]) <= set(TOPICS.values())
    assert three_d["config"]["topics"]["/map_grid"]["colorField"] == "occupancy_probability"
