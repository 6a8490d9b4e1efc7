import math

import numpy as np
import pytest

from sonarslam.pipeline.config import Config, ConfigError, apply_overrides, dump_config, load_config
from sonarslam.pipeline.outputs import json_text, read_tum, write_json, write_tum
from sonarslam.pipeline.recording import RecordingError


def test_tum_read_by_evo(tmp_path):
    from evo.tools import file_interface
    t = np.array([0.5, 1.0, 1.25])
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, math.pi / 2], [-3.5, 0.25, -3.0]])
    p = tmp_path / "traj.tum"
    write_tum(p, t, poses)
    text = p.read_text()
    assert "\t" not in text and "  " not in text          # evo's reader breaks on tabs/double spaces
    traj = file_interface.read_tum_trajectory_file(str(p))
    np.testing.assert_allclose(traj.timestamps, t)
    np.testing.assert_allclose(traj.positions_xyz[:, :2], poses[:, :2], atol=1e-9)
    # evo's quaternions are w x y z: yaw = 2 atan2(z, w)
    yaw = 2 * np.arctan2(traj.orientations_quat_wxyz[:, 3], traj.orientations_quat_wxyz[:, 0])
    np.testing.assert_allclose(np.angle(np.exp(1j * (yaw - poses[:, 2]))), 0, atol=1e-9)
    t2, p2 = read_tum(p)
    np.testing.assert_allclose(p2, poses, atol=1e-9)


@pytest.mark.parametrize("text, words", [
    ("1 2 3\n", "line 1 .* needs 8 numbers, got 3"),
    ("# c\n1 0 0 0 0 0 0 1\n0.5 0 0 0 0 0 0 1\n", "timestamps must increase"),
    ("1 0 0 0 0 0 zero 1\n", "line 1 .*not a number"),
])
def test_bad_tum(tmp_path, text, words):
    p = tmp_path / "t.tum"
    p.write_text(text)
    with pytest.raises(RecordingError, match=words):
        read_tum(p)


def test_json_writes_nan_as_null(tmp_path):
    write_json(tmp_path / "s.json", {"a": float("nan"), "b": np.float64(1.5), "c": np.arange(2)})
    assert '"a": null' in (tmp_path / "s.json").read_text()
    assert json_text({"x": np.int64(3)}).strip().endswith("}")


def test_config_round_trip(tmp_path):
    cfg = Config()
    p = tmp_path / "c.yaml"
    p.write_text(dump_config(cfg))
    assert load_config(p) == cfg
    cfg2 = apply_overrides(cfg, {"grid": {"cell_size_m": 0.05}, "backend": "odometry"})
    assert cfg2.grid.cell_size_m == 0.05 and cfg2.grid.free_prob == cfg.grid.free_prob


@pytest.mark.parametrize("text, words", [
    ("grid: {cell_size_m: -1}", r"key grid.cell_size_m: .*greater than 0"),
    ("grid: {cell_size: 0.05}", r"key grid.cell_size: unknown key"),
    ("backend: magic", r"key backend"),
    ("[1, 2]", "top level must be a mapping"),
    ("grid: {", "not valid YAML"),
])
def test_bad_config(tmp_path, text, words):
    p = tmp_path / "c.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=words):
        load_config(p)
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "missing.yaml")


def test_atomic_outputs_have_normal_permissions(tmp_path):
    import os
    import stat

    from sonarslam.pipeline.outputs import atomic_write_text
    atomic_write_text(tmp_path / "a.txt", "x")
    mode = stat.S_IMODE(os.stat(tmp_path / "a.txt").st_mode)
    mask = os.umask(0)
    os.umask(mask)
    assert mode == 0o666 & ~mask        # not mkstemp's 0o600
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]   # no temp file left


def test_atomic_open_failure_keeps_the_old_file(tmp_path):
    from sonarslam.pipeline.outputs import atomic_open
    p = tmp_path / "f.bin"
    p.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_open(p) as f:
            f.write(b"half")
            raise RuntimeError("crash")
    assert p.read_bytes() == b"old" and len(list(tmp_path.iterdir())) == 1


def test_written_map_is_cropped_to_what_is_known_and_keeps_its_place(tmp_path, small_recording):
    """The grid grows by half its size at a time; map.pgm (and map.png, result.mcap) keep only the known
    cells plus a 2-cell margin, and every known cell stays at its world position (map.yaml origin)."""
    from sonarslam.gridmap import load_map_server
    from sonarslam.pipeline.run import MAP_MARGIN_CELLS, map_recording, write_outputs
    cfg = Config()
    cfg.backend = "odometry"
    res = map_recording(small_recording, cfg)
    g = res.grid
    g.ensure(g.offset[0] - 300, g.offset[1] - 40, g.offset[0] + 10, g.offset[1] + 500)   # slack, as growth leaves
    write_outputs(tmp_path / "out", small_recording, res, cfg)
    occ, cell, origin = load_map_server(tmp_path / "out" / "map.yaml")
    m = MAP_MARGIN_CELLS
    j, i = np.nonzero(g.known())                         # cells with any evidence (log-odds != 0)
    assert occ.shape == (j.max() - j.min() + 1 + 2 * m, i.max() - i.min() + 1 + 2 * m)
    # every cell's trinary value at the same world position as in the grid
    tri = g.thresholded(cfg.grid.occupied_prob, cfg.grid.free_prob)
    jj, ii = np.mgrid[0:tri.shape[0], 0:tri.shape[1]]
    x = (g.offset[0] + ii + 0.5) * g.cell_size_m
    y = (g.offset[1] + jj + 0.5) * g.cell_size_m
    fi = np.floor((x - origin[0]) / cell).astype(int)
    fj = np.floor((y - origin[1]) / cell).astype(int)
    inside = (fi >= 0) & (fi < occ.shape[1]) & (fj >= 0) & (fj < occ.shape[0])
    assert np.array_equal(occ[fj[inside], fi[inside]], tri[inside])
    assert (tri[~inside] == -1).all() and inside.sum() == (occ.shape[0] - 0) * occ.shape[1]
