"""The board's serial-capture reader: packets (both forms) + an odometry CSV -> a Recording; corrupt,
truncated and lost packets are counted, never read as ranges; the board simulator's live stream comes back."""
import numpy as np
import pytest

from sonarslam.pipeline.board_packet import checksum
from sonarslam.pipeline.formats import FormatError
from sonarslam.pipeline.readers import load_recording


def extended(values_mm, seq):
    body = ",".join(f"{v:04X}" for v in values_mm) + f",#{seq:04X}"
    return f">{body}*{checksum(body.encode()):02X}\r\n".encode()


def thesis(values_mm):
    return (">" + ",".join(f"{v:04X}" for v in values_mm) + "\r\n").encode()


def write_odom(path, t0=10.0, n=50, dt=0.1):
    rows = ["t_s,x_m,y_m,yaw_rad"] + [f"{t0 + k * dt:.3f},{0.05 * k:.3f},0,0" for k in range(n)]
    path.write_text("\n".join(rows) + "\n")


def test_extended_capture_with_corrupt_lost_and_truncated_packets(tmp_path):
    cap = tmp_path / "run.sonarcap"
    good = [[1000, 2000, 0xFFFF, 400, 500], [1010, 2010, 3000, 410, 510], [1020, 2020, 3010, 420, 520]]
    bad = bytearray(extended([1, 2, 3, 4, 5], 1))
    bad[3] ^= 0x01                                             # one flipped bit: checksum mismatch
    data = (b"noise" + extended(good[0], 7) + bytes(bad) + extended(good[1], 8)
            + extended(good[2], 10)                            # sequence 9 lost
            + extended(good[2], 11)[:12])                      # cut off mid-packet
    cap.write_bytes(data)
    write_odom(tmp_path / "run.odom.csv")
    rec = load_recording(cap)
    assert rec.ring.name == "thesis-ez0-5" and rec.n_readings == 3 * 5
    # packet slots 7, 8, 10 -> times t0 + (0, 1, 3) * 0.248 (start_time_s defaults to the first odometry stamp)
    np.testing.assert_allclose(np.unique(rec.range_t), 10.0 + np.array([0, 1, 3]) * 0.248)
    got = rec.range_m.reshape(3, 5)
    want = np.array(good, dtype=float) / 1000.0
    want[want == 0xFFFF / 1000.0] = np.nan                     # FFFF = no reading -> NaN (no echo)
    np.testing.assert_allclose(got, want)
    assert rec.rejected["packet_bad_checksum"] == 1
    assert rec.rejected["packet_truncated"] == 1
    assert rec.rejected["packet_lost_by_sequence"] == 1
    assert rec.metadata["packet_forms"] == {"extended": 3}


def test_thesis_form_and_options(tmp_path):
    cap = tmp_path / "cap.sonarcap"
    cap.write_bytes(thesis([100, 200, 300, 400, 500]) * 4)
    write_odom(tmp_path / "odom.csv")
    rec = load_recording(cap, options={"odometry": str(tmp_path / "odom.csv"), "packet_period_s": 0.5,
                                       "start_time_s": 11.0})
    np.testing.assert_allclose(np.unique(rec.range_t), [11.0, 11.5, 12.0, 12.5])
    assert rec.range_m[:5].tolist() == pytest.approx([0.1, 0.2, 0.3, 0.4, 0.5])


@pytest.mark.parametrize("odom, words", [
    ("t,x,y,yaw\n1,0,0,0\n2,0,0,0\n", "header must be t_s,x_m,y_m,yaw_rad"),
    ("t_s,x_m,y_m,yaw_rad\n1,0,0\n2,0,0,0\n", "line 2 .*needs 4 numbers, got 3"),
    ("t_s,x_m,y_m,yaw_rad\n1,0,0,0\n0.5,0,0,0\n", "goes backwards"),
    ("t_s,x_m,y_m,yaw_rad\n1,0,0,zero\n2,0,0,0\n", "'zero' is not a number"),
])
def test_bad_odometry_csv(tmp_path, odom, words):
    cap = tmp_path / "run.sonarcap"
    cap.write_bytes(extended([1, 2, 3, 4, 5], 0))
    (tmp_path / "run.odom.csv").write_text(odom)
    with pytest.raises(FormatError, match=words):
        load_recording(cap)


def test_capture_without_any_valid_packet(tmp_path):
    cap = tmp_path / "run.sonarcap"
    cap.write_bytes(b">0001,0002\r\n>garbage\r\n")
    write_odom(tmp_path / "run.odom.csv")
    with pytest.raises(FormatError, match="no valid packet"):
        load_recording(cap)
    with pytest.raises(FormatError, match="odometry CSV does not exist"):
        load_recording(cap, options={"odometry": str(tmp_path / "nope.csv")})


def test_board_simulator_stream_read_back(tmp_path):
    """The board simulator's pty stream, captured to a file, reads back as the ranges it was fed."""
    from test_board_packet import _capture_pty, assert_settled_ranges, write_ranges_csv
    csv = tmp_path / "ranges.csv"
    write_ranges_csv(csv)
    data, err = _capture_pty(["--csv", str(csv), "--speed", "0", "--tail-s", "2.0"])
    cap = tmp_path / "board.sonarcap"
    cap.write_bytes(data)
    write_odom(tmp_path / "board.odom.csv", t0=0.0, n=70)
    # the simulator's first packet leaves at 0.990 s, then one per 0.248 s (see test_board_packet)
    rec = load_recording(cap, options={"start_time_s": 0.990})
    assert rec.rejected == {} and rec.n_readings == 21 * 5, err
    np.testing.assert_allclose(np.unique(rec.range_t), 0.990 + 0.248 * np.arange(21))
    assert_settled_ranges(rec.range_m.reshape(21, 5))
