"""Player/Stage writelog: a hand-made log (no dataset has one) and broken lines."""

import numpy as np
import pytest

from sonarslam.pipeline.formats import FormatError, player
from sonarslam.pipeline.readers import detect_format, load_recording

HEAD = "## Player version 3.0.2\n# Comments\n"
GEOM = "0000000001.000 16777343 6665 sonar 00 004 001 3 0.1 0.05 0.5 0.12 0.0 0.0 0.1 -0.05 -0.5\n"


def _log(tmp_path, body, name="run.log"):
    p = tmp_path / name
    p.write_text(HEAD + body)
    return p


def test_position2d_sonar_and_geometry(tmp_path):
    body = (GEOM
            + "0000000001.000 16777343 6665 position2d 00 001 001 0.000 0.000 0.000 0 0 0 0\n"
            + "0000000001.100 16777343 6665 sonar 00 001 001 3 1.250 5.000 0.800\n"
            + "0000000001.200 16777343 6665 position2d 00 001 001 0.010 0.002 0.050 0.1 0 0.5 0\n"
            + "0000000001.250 16777343 6665 laser 00 001 001 0 0 0\n")
    p = _log(tmp_path, body)
    assert detect_format(p) == "player"
    rec = load_recording(p)
    np.testing.assert_allclose(rec.odom_t, [1.0, 1.2])
    np.testing.assert_allclose(rec.odom_pose, [[0, 0, 0], [0.01, 0.002, 0.05]])
    # Geometry (x y yaw per sonar, Player 2 style): (0.1, 0.05, 0.5), (0.12, 0, 0), (0.1, -0.05, -0.5).
    np.testing.assert_allclose(rec.ring.poses(), [[0.1, 0.05, 0.5], [0.12, 0, 0], [0.1, -0.05, -0.5]])
    # 5.0 m = the max range (default 5 m): no echo.
    np.testing.assert_allclose(rec.range_m, [1.25, np.nan, 0.8], equal_nan=True)
    assert rec.metadata["ignored_interfaces"] == {"laser 1:1": 1}


def test_ranger_with_element_geometry(tmp_path):
    # ranger geometry: device pose (6) + size (3) + element count 2, element poses (6 each), sizes (3 each).
    geom = ("0000000001.000 1 6665 ranger 00 004 001 0 0 0 0 0 0 0.1 0.1 0.1 2 "
            "0.2 0.1 0 0 0 1.5708 0.2 -0.1 0 0 0 -1.5708 0.01 0.01 0.01 0.01 0.01 0.01\n")
    body = (geom + "0000000001.000 1 6665 position2d 00 001 001 0 0 0 0 0 0 0\n"
            + "0000000001.100 1 6665 ranger 00 001 001 2 0.5 0.7\n"
            + "0000000001.200 1 6665 position2d 00 001 001 0.1 0 0 0 0 0 0\n")
    rec = player.read(_log(tmp_path, body))
    np.testing.assert_allclose(rec.ring.poses(), [[0.2, 0.1, 1.5708], [0.2, -0.1, -1.5708]])
    np.testing.assert_allclose(rec.range_m, [0.5, 0.7])
    assert rec.metadata["device"] == "ranger:0"


@pytest.mark.parametrize("line, message", [
    ("0000000001.100 1 6665 sonar 00 001 001 3 1.0 2.0\n", r"line 5 of run\.log: sonar data says 3 ranges, got 2"),
    ("0000000001.100 1 6665 position2d 00 001 001 0 0 0\n",
     r"line 5 of run\.log: position2d data needs 7 numbers .*got 3"),
    ("0000000001.100 1 6665 sonar\n", r"line 5 of run\.log: a writelog line needs the 7 header fields"),
    ("0000000001.100 1 6665 sonar 00 001 001 3 1.0 x 2.0\n", r"line 5 of run\.log: sonar ranges: 'x' is not a number"),
    ("0000000001.100 1 6665 sonar 00 004 001 2 0.1 0.1\n", r"line 5 of run\.log: sonar geometry says 2 poses"),
])
def test_malformed_lines(tmp_path, line, message):
    body = GEOM + "0000000001.000 1 6665 position2d 00 001 001 0 0 0 0 0 0 0\n" + line
    with pytest.raises(FormatError, match=message):
        player.read(_log(tmp_path, body))


def test_time_backwards_and_missing_geometry(tmp_path):
    body = (GEOM + "0000000002.000 1 6665 position2d 00 001 001 0 0 0 0 0 0 0\n"
            + "0000000001.500 1 6665 position2d 00 001 001 0.1 0 0 0 0 0 0\n"
            + "0000000002.100 1 6665 sonar 00 001 001 3 1 1 1\n")
    with pytest.raises(FormatError, match=r"line 5 of run\.log: position2d time 1\.500000 goes backwards"):
        player.read(_log(tmp_path, body))
    body = ("0000000001.000 1 6665 position2d 00 001 001 0 0 0 0 0 0 0\n"
            "0000000001.100 1 6665 sonar 00 001 001 3 1 1 1\n")
    with pytest.raises(FormatError, match=r"no geometry line for sonar:0 .*give --ring"):
        player.read(_log(tmp_path, body))
