"""pipeline/board_packet.py against spec/packet_vectors.json, and the board simulator's live pty."""
from __future__ import annotations

import json
import math
import os
import select
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from sonarslam.pipeline.board_packet import (
    NO_READING,
    BoardPacketError,
    PacketStreamDecoder,
    decode_packet,
    decode_stream,
    read_capture,
    values_to_metres,
)

ROOT = Path(__file__).resolve().parents[1]
VECTORS = json.loads((ROOT / "spec" / "packet_vectors.json").read_text(encoding="utf-8"))
HOST_BUILD = ROOT / "firmware" / "build" / "host"
BOARD_SIM = HOST_BUILD / "board_sim"


def _b(s: str) -> bytes:
    return s.encode("latin-1")   # the vectors file holds one byte per character


@pytest.mark.parametrize("vec", VECTORS["packets"], ids=lambda v: v["name"])
def test_packet_vector(vec):
    data = _b(vec["bytes"])
    if vec["valid"]:
        p = decode_packet(data, VECTORS["value_count"])
        assert p.form == vec["form"]
        assert list(p.values_mm) == vec["values"]
        assert p.sequence == vec["sequence"]
    else:
        with pytest.raises(BoardPacketError) as exc:
            decode_packet(data, VECTORS["value_count"])
        assert exc.value.reason == vec["error"]


@pytest.mark.parametrize("vec", VECTORS["streams"], ids=lambda v: v["name"])
def test_stream_vector(vec):
    r = decode_stream(_b(vec["bytes"]), VECTORS["value_count"])
    assert [(p.form, list(p.values_mm), p.sequence) for p in r.packets] == [
        (q["form"], q["values"], q["sequence"]) for q in vec["packets"]]
    assert r.errors == vec["errors"]
    assert (r.noise_bytes, r.lost, r.duplicates, r.sequence_resets) == (
        vec["noise_bytes"], vec["lost"], vec["duplicates"], vec["sequence_resets"])


@pytest.mark.parametrize("vec", VECTORS["streams"], ids=lambda v: v["name"])
def test_stream_vector_fed_one_byte_at_a_time(vec):
    dec = PacketStreamDecoder(VECTORS["value_count"])
    for b in _b(vec["bytes"]):
        dec.feed(bytes([b]))
    r = dec.finish()
    assert len(r.packets) == len(vec["packets"])
    assert r.errors == vec["errors"]


def test_error_message_names_offset_and_rule():
    with pytest.raises(BoardPacketError, match=r"byte 7: checksum 00 but bytes XOR to 0A"):
        decode_packet(b">0098,03CF,03E8,1934,FFFF,#002A*00\r\n", offset=7)
    assert issubclass(BoardPacketError, ValueError)


def test_values_to_metres_maps_no_reading_to_nan():
    # 152 mm = 0.152 m (the EZ0's 6-inch floor), 6452 mm = its 254-inch cap
    m = values_to_metres([152, 6452, NO_READING, 0])
    assert m[0] == pytest.approx(0.152)
    assert m[1] == pytest.approx(6.452)
    assert math.isnan(m[2])
    assert m[3] == 0.0
    p = decode_packet(b">0098,03CF,03E8,1934,FFFF\r\n")
    np.testing.assert_allclose(p.ranges_m()[:4], [0.152, 0.975, 1.0, 6.452])
    assert math.isnan(p.ranges_m()[4])


def test_read_capture(tmp_path):
    cap = tmp_path / "serial.bin"
    cap.write_bytes(b"\x00garbage" + _b(VECTORS["packets"][1]["bytes"]) + b">0098,03")
    r = read_capture(cap)
    assert len(r.packets) == 1 and r.packets[0].sequence == 0x2A
    assert r.packets[0].offset == 8
    assert r.errors == {"truncated": 1} and r.noise_bytes == 8
    empty = tmp_path / "empty.bin"
    empty.write_bytes(b"")
    assert read_capture(empty).packets == []
    with pytest.raises(BoardPacketError, match="missing.bin: cannot read capture"):
        read_capture(tmp_path / "missing.bin")


# ---------------------------------------------------------------- board simulator on a pty
def _ensure_board_sim() -> Path:
    if BOARD_SIM.exists():
        return BOARD_SIM
    if shutil.which("cmake") is None:
        pytest.skip("cmake not installed: cannot build firmware/build/host/board_sim")
    subprocess.run(["cmake", "-S", str(ROOT / "firmware"), "-B", str(HOST_BUILD), "-DFIRMWARE_FUZZ=OFF"],
                   check=True, capture_output=True)
    subprocess.run(["cmake", "--build", str(HOST_BUILD), "--target", "board_sim", "-j2"],
                   check=True, capture_output=True)
    return BOARD_SIM


def _capture_pty(args: list[str], timeout_s: float = 30.0) -> tuple[bytes, str]:
    proc = subprocess.Popen([str(_ensure_board_sim()), *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    try:
        slave = proc.stdout.readline().decode().strip()
        assert slave.startswith("/dev/"), f"board_sim printed {slave!r}"
        fd = os.open(slave, os.O_RDONLY | os.O_NOCTTY)
        data = bytearray()
        deadline = time.monotonic() + timeout_s
        try:
            while time.monotonic() < deadline:
                ready, _, _ = select.select([fd], [], [], 0.5)
                if not ready:
                    if proc.poll() is not None:
                        break
                    continue
                try:
                    chunk = os.read(fd, 4096)
                except OSError:   # EIO: the simulator hung up after we drained the line
                    break
                if not chunk:
                    break
                data += chunk
        finally:
            os.close(fd)
        proc.wait(timeout=10)
        return bytes(data), proc.stderr.read().decode()
    finally:
        if proc.poll() is None:
            proc.kill()


# Ranges fed to the simulator [m]; each row held 2 s (8 chain cycles of 248 ms).
CSV_ROWS = [
    (0.0, [0.50, 1.00, 2.00, 3.00, 4.00]),
    (2.0, [0.20, 0.75, 1.50, 6.00, 0.30]),
    (4.0, [5.00, 2.54, 1.00, float("nan"), 0.10]),
]


def _expected_mm(r_m: float) -> float:
    """What the EZ0 reports: whole inches in [6, 254]; no echo -> 254 in."""
    inches = 254 if math.isnan(r_m) else min(254, max(6, round(r_m / 0.0254)))
    return inches * 25.4


def assert_settled_ranges(vals: np.ndarray) -> None:
    """The 21 packets of a CSV_ROWS run (sent at 0.990 + 0.248 k s) carry the fed ranges once settled."""
    t = 0.990 + 0.248 * np.arange(21)
    for i, (t0, rs) in enumerate(CSV_ROWS):
        t1 = CSV_ROWS[i + 1][0] if i + 1 < len(CSV_ROWS) else 6.0
        settled = [k for k in range(2, 21) if t0 + 1.25 <= t[k] < t1]
        assert len(settled) >= 2
        want = np.array([_expected_mm(x) for x in rs]) / 1000.0
        for k in settled:
            # the EZ0 step is 25.4 mm (already in `want`); the ADC adds < 1/2 count = 4.9 mm
            np.testing.assert_allclose(vals[k], want, atol=0.0055)
    # before the spike filter holds three readings the board sends "no reading"
    assert np.isnan(vals[0]).all() and np.isnan(vals[1]).all()


def write_ranges_csv(path) -> None:
    """CSV_ROWS as the board simulator's --csv input."""
    lines = ["time_s,s0_m,s1_m,s2_m,s3_m,s4_m"]
    for t, rs in CSV_ROWS:
        lines.append(",".join([f"{t}"] + ["" if math.isnan(r) else f"{r}" for r in rs]))
    path.write_text("\n".join(lines) + "\n")


def test_board_sim_pty_round_trip(tmp_path):
    csv = tmp_path / "ranges.csv"
    write_ranges_csv(csv)
    data, err = _capture_pty(["--csv", str(csv), "--speed", "0", "--tail-s", "2.0"])
    r = decode_stream(data)
    assert r.errors == {} and r.noise_bytes == 0 and r.lost == 0, err
    # commanded loop: packets at 990 ms + 248 ms * k until 6.0 s -> k = 0..20
    assert len(r.packets) == 21, err
    assert [p.sequence for p in r.packets] == list(range(21))
    # packet k is sent at t_k with the readings of the cycle ending at t_k, filtered by a
    # median of 3 and a mean of 2: after a change at t0 the cycle spanning t0 is mixed and
    # three more all-new cycles settle it, so packets sent from t0 + 4 * 0.248 + 0.248 = t0 + 1.24 s on
    # carry the new ranges; packets 0 and 1 are the filter fill ("no reading").
    assert_settled_ranges(r.ranges_m())


def test_board_sim_corruption_is_detected_not_misread(tmp_path):
    csv = tmp_path / "ranges.csv"
    csv.write_text("time_s,s0_m,s1_m,s2_m,s3_m,s4_m\n0,1,1,1,1,1\n")
    data, err = _capture_pty(["--csv", str(csv), "--speed", "0", "--tail-s", "4.0",
                              "--corrupt-every", "3", "--seed", "7"])
    r = decode_stream(data)
    # 990 + 248 k <= 4000 ms -> 13 packets (seq 0..12); the 3rd, 6th, 9th, 12th (seq 2, 5, 8, 11)
    # had one byte changed: each is rejected (under some reason) and shows up as one lost packet
    assert [p.sequence for p in r.packets] == [0, 1, 3, 4, 6, 7, 9, 10, 12], (r.errors, err)
    assert r.lost == 4
    assert sum(r.errors.values()) >= 4
    vals = r.ranges_m()
    assert np.isnan(vals[:2]).all()                       # filter fill
    np.testing.assert_allclose(vals[2:], 0.9906, atol=0.0055)   # 39 in = 990.6 mm; never a corrupt value


# ---------------------------------------------------------------- board in the loop: --feed
def _run_feed(tmp_path, feed_lines: list[str], timeout_s: float = 30.0) -> tuple[bytes, str, int]:
    """board_sim --feed on a FIFO: write `feed_lines` into it, close it, read the pty to the end."""
    fifo = tmp_path / "feed.fifo"
    os.mkfifo(fifo)
    proc = subprocess.Popen([str(_ensure_board_sim()), "--feed", str(fifo)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    try:
        slave = proc.stdout.readline().decode().strip()
        assert slave.startswith("/dev/"), f"board_sim printed {slave!r}"
        fd = os.open(slave, os.O_RDONLY | os.O_NOCTTY)
        data = bytearray()
        try:
            with open(fifo, "w") as w:   # blocks until board_sim opens the FIFO (after the pty line)
                for line in feed_lines:
                    w.write(line + "\n")
                    w.flush()
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                ready, _, _ = select.select([fd], [], [], 0.5)
                if not ready:
                    if proc.poll() is not None:
                        break
                    continue
                try:
                    chunk = os.read(fd, 4096)
                except OSError:   # EIO: hung up after the drain
                    break
                if not chunk:
                    break
                data += chunk
        finally:
            os.close(fd)
        rc = proc.wait(timeout=10)
        return bytes(data), proc.stderr.read().decode(), rc
    finally:
        if proc.poll() is None:
            proc.kill()


def test_board_sim_feed_round_trip(tmp_path):
    # The CSV_ROWS scene fed as a live stream, one line every 50 ms of simulated time (as
    # robot-server --board-feed writes one per control cycle), ending with a line at 6.0 s.
    # The feed's time drives the clock, so the packets are those of the CSV run: commanded loop,
    # packets at 990 + 248 k ms up to the last feed time 6000 ms -> k = 0..20.
    lines = ["time_s,s0_m,s1_m,s2_m,s3_m,s4_m"]
    for i in range(121):
        t = i * 0.05
        rs = [rs for t0, rs in CSV_ROWS if t0 <= t + 1e-9][-1]
        lines.append(",".join([f"{t:.2f}"] + ["nan" if math.isnan(r) else f"{r}" for r in rs]))
    data, err, rc = _run_feed(tmp_path, lines)
    assert rc == 0, err
    assert "121 rows" in err and "clock ended at 6.000 s" in err, err
    r = decode_stream(data)
    assert r.errors == {} and r.noise_bytes == 0 and r.lost == 0, err
    assert [p.sequence for p in r.packets] == list(range(21)), err
    assert_settled_ranges(r.ranges_m())


def test_board_sim_feed_clock_follows_feed_time(tmp_path):
    # Two lines only, 0 s and 3.0 s: the board runs 0..3000 ms on the first line's ranges
    # (held), so packets at 990 + 248 k <= 3000 -> k = 0..8, all 1.00 m = 39 in = 990.6 mm once filled.
    data, err, rc = _run_feed(tmp_path, ["0,1,1,1,1,1", "3.0,2,2,2,2,2"])
    assert rc == 0, err
    r = decode_stream(data)
    assert [p.sequence for p in r.packets] == list(range(9)), err
    np.testing.assert_allclose(r.ranges_m()[2:], 0.9906, atol=0.0055)


def test_board_sim_feed_bad_line_names_path_line_field(tmp_path):
    data, err, rc = _run_feed(tmp_path, ["0,1,1,1,1,1", "0.5,1,1,x,1,1"])
    assert rc == 2
    assert "feed.fifo line 2: field s2_m: 'x' is not a number" in err, err
