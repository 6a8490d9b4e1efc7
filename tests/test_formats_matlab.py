"""The thesis' Matlab workspace: mm and degrees at the edge, round trip, broken workspaces."""
import math

import numpy as np
import pytest
import scipy.io

from sonarslam.pipeline.formats import FormatError, matlab
from sonarslam.pipeline.readers import detect_format, load_recording


def _workspace(path, readings, pose, **extra):
    scipy.io.savemat(path, {"saved_readings": np.asarray(readings, float), "saved_pose": np.asarray(pose, float),
                            **extra})


def test_units_and_default_ring(tmp_path):
    p = tmp_path / "robot_state.mat"
    r = [[1000, 2500, 0, 800, 900, 1000, 1100, 6000],
         [1010, 2490, 300, 810, 910, 1010, 1110, 5990]]
    _workspace(p, r, [[0, 0, 0], [80, 10, 90]])
    assert detect_format(p) == "matlab"
    rec = load_recording(p)
    assert rec.ring.name == "pioneer-front8"
    # Cycles every 50 ms; pose (80 mm, 10 mm, 90 deg) -> (0.08 m, 0.01 m, pi/2).
    np.testing.assert_allclose(rec.odom_t, [0.0, 0.05])
    np.testing.assert_allclose(rec.odom_pose[1], [0.08, 0.01, math.pi / 2])
    # 0 mm = failed reading: refused and counted; the rest in metres.
    assert rec.rejected == {"range_invalid_value": 1}
    assert rec.n_readings == 15
    np.testing.assert_allclose(rec.range_m[:7], [1.0, 2.5, 0.8, 0.9, 1.0, 1.1, 6.0])
    np.testing.assert_array_equal(rec.range_sensor[:7], [0, 1, 3, 4, 5, 6, 7])
    assert "50 ms" in rec.metadata["time_from"]


def test_round_trip(tmp_path):
    p = tmp_path / "a.mat"
    _workspace(p, [[1000, 2000], [1500, 2500], [1200, 900]], [[0, 0, 0], [10, 0, 5], [20, 1, 10]],
               saved_time=np.array([0.0, 0.1, 0.2]))
    rec = matlab.read(p)
    q = tmp_path / "b.mat"
    matlab.write(rec, q)
    back = matlab.read(q)
    np.testing.assert_allclose(back.odom_t, rec.odom_t)
    np.testing.assert_allclose(back.odom_pose, rec.odom_pose, atol=1e-12)
    np.testing.assert_allclose(back.range_m, rec.range_m)
    np.testing.assert_array_equal(back.range_sensor, rec.range_sensor)


@pytest.mark.parametrize("kwargs, message", [
    ({"readings": [[1, 2]], "pose": [[0, 0]]}, r"saved_pose must be \(cycles x 3\)"),
    ({"readings": [[1, 2], [3, 4]], "pose": [[0, 0, 0]]}, r"saved_pose has 1 rows but saved_readings has 2"),
    ({"readings": [[1] * 9], "pose": [[0, 0, 0]]}, r"saved_readings has 9 columns but ring 'pioneer-front8' has 8"),
    ({"readings": [[1], [2]], "pose": [[0, 0, 0], [1, 0, 0]], "saved_time": np.array([1.0, 0.5])},
     r"saved_time row 2 of a\.mat|a\.mat: saved_time row 2"),
])
def test_malformed(tmp_path, kwargs, message):
    p = tmp_path / "a.mat"
    extra = {k: v for k, v in kwargs.items() if k not in ("readings", "pose")}
    _workspace(p, kwargs["readings"], kwargs["pose"], **extra)
    with pytest.raises(FormatError, match=message):
        matlab.read(p)


def test_missing_variable_and_truncated_file(tmp_path):
    p = tmp_path / "a.mat"
    scipy.io.savemat(p, {"saved_readings": np.ones((2, 2))})
    with pytest.raises(FormatError, match=r"variable saved_pose is missing \(variables: \['saved_readings'\]\)"):
        matlab.read(p)
    _workspace(p, np.ones((200, 8)), np.zeros((200, 3)))
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match=r"a\.mat: byte \d+: a MAT element claims \d+ bytes, \d+ are left"):
        matlab.read(p)
