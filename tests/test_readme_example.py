"""The README's Python example runs as written and maps the room it describes.

The example builds a square drive in a ROOM x ROOM room from numpy arrays, maps it through the public
API and writes the outputs into ./sonarslam-out; this test runs it in a scratch folder and checks what it
made: occupied cells along the four walls and nowhere else, free cells between the walls and the path, and a
trajectory file with one row per odometry stamp, close to the (exact) odometry.
"""
import re

import numpy as np

from conftest import REPO


def run_readme_example(tmp_path, monkeypatch) -> dict:
    text = (REPO / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 1, "README should have one python example"
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), ns)
    return ns


def test_readme_python_example_maps_the_room(tmp_path, monkeypatch, capsys):
    from sonarslam.gridmap.export import load_map_server
    from sonarslam.pipeline.outputs import read_tum
    ns = run_readme_example(tmp_path, monkeypatch)
    out = tmp_path / "sonarslam-out"
    assert "readings used" in capsys.readouterr().out
    room, odom_t, odom_pose = ns["ROOM"], ns["odom_t"], ns["odom_pose"]

    # the trajectory: a row per odometry stamp, the same stamps, the poses within 5 cm of the true drive
    t, poses = read_tum(out / "trajectory.tum")
    assert len(t) == len(odom_t) == 600
    np.testing.assert_allclose(t, odom_t, atol=1e-6)
    assert np.max(np.hypot(*(poses[:, :2] - odom_pose[:, :2]).T)) < 0.05

    # the map: cell centres in the world frame
    tri, res, origin = load_map_server(out / "map.yaml")
    iy, ix = np.indices(tri.shape)
    cx, cy = origin[0] + (ix + 0.5) * res, origin[1] + (iy + 0.5) * res
    wall_dist = np.minimum.reduce([np.abs(cx), np.abs(cx - room), np.abs(cy), np.abs(cy - room)])
    occ = tri == 100
    assert occ.sum() > 200
    # occupied cells lie on the walls (a sonar arc is drawn across its whole cone, so a few spill
    # inwards at the corners), and none far from them
    assert np.mean(wall_dist[occ] <= 0.1) > 0.85
    assert not np.any(occ & (wall_dist > 0.3))
    # each wall is mapped along most of its length (0.5 m from the corners, where the beams come in flat)
    s = np.arange(0.5, room - 0.5, 0.1)
    walls = [np.c_[s, 0 * s], np.c_[s, 0 * s + room], np.c_[0 * s, s], np.c_[0 * s + room, s]]
    occ_xy = np.c_[cx[occ], cy[occ]]
    for w in walls:
        d = np.min(np.hypot(w[:, None, 0] - occ_xy[None, :, 0], w[:, None, 1] - occ_xy[None, :, 1]), axis=1)
        assert np.mean(d <= 0.1) > 0.8, w[[0, -1]]
    # the room between the walls and the path driven (1.5 m in from the walls) is free
    inside = (cx > 0) & (cx < room) & (cy > 0) & (cy < room)
    band = inside & (wall_dist > 0.3) & (wall_dist < 1.2)
    assert np.mean(tri[band] == 0) > 0.95
