"""Result files as other tools read them: the results MCAP through the independent mcap-ros2 decoder,
the g2o file through GTSAM's own reader."""
import math

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from sonarslam.gridmap import OccupancyGrid
from sonarslam.pipeline.g2o import g2o_text, parse_g2o
from sonarslam.factors.se2 import compose
from sonarslam.pipeline.result_mcap import write_results_mcap


def test_results_mcap(tmp_path, small_recording):
    rec = small_recording
    g = OccupancyGrid(cell_size_m=0.1)
    # three cells by hand: one occupied (+2), one free (-2), one unknown-ish (+0.1 -> p 0.525: unknown)
    g.add(np.array([-2, 0, 3]), np.array([1, 1, 1]), np.array([2.0, -2.0, 0.1]))
    poses = rec.odom_pose + np.array([0.5, 0.0, 0.0])
    p = tmp_path / "result.mcap"
    write_results_mcap(p, rec, rec.odom_t, poses, g, 0.7, 0.3)
    seen = {}
    with open(p, "rb") as f:
        for _s, ch, _m, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            seen.setdefault(ch.topic, []).append(msg)
    occ = seen["/map"][0]
    ny, nx = g.logodds.shape
    assert (occ.info.width, occ.info.height) == (nx, ny)
    assert occ.info.resolution == pytest.approx(0.1)
    assert (occ.info.origin.position.x, occ.info.origin.position.y) == pytest.approx(g.origin_xy)
    # row-major from cell (0,0) at the origin: global cell (i, j) is at row j - j0, column i - i0
    data = np.array(occ.data, dtype=np.int8).reshape(ny, nx)
    i0, j0 = g.offset
    assert [data[1 - j0, i - i0] for i in (-2, 0, 3)] == [100, 0, -1]
    assert (data == -1).sum() == nx * ny - 2
    grid = seen["/map_grid"][0]
    assert grid.column_count == nx and grid.cell_stride == 4 and grid.fields[0].type == 7
    prob = np.frombuffer(bytes(grid.data), dtype="<f4").reshape(ny, nx)
    assert prob[1 - j0, -2 - i0] == pytest.approx(1 / (1 + math.exp(-2)), rel=1e-6)
    path = seen["/trajectory"][0]
    assert len(path.poses) == len(rec.odom_t)
    assert path.poses[3].pose.position.x == pytest.approx(poses[3, 0])
    # map -> odom -> base_link composes to the corrected pose
    tf = seen["/tf"][5].transforms
    mo, ob = tf[0].transform, tf[1].transform
    yaw = lambda q: 2 * math.atan2(q.z, q.w)
    got = compose(np.array([mo.translation.x, mo.translation.y, yaw(mo.rotation)]),
                  np.array([ob.translation.x, ob.translation.y, yaw(ob.rotation)]))
    k = int(np.searchsorted(rec.odom_t, seen["/tf"][5].transforms[0].header.stamp.sec +
                            seen["/tf"][5].transforms[0].header.stamp.nanosec * 1e-9 - 1e-9))
    np.testing.assert_allclose(got, poses[k], atol=1e-6)
    assert sum(len(seen.get(f"/sonar/{i}", [])) for i in range(5)) == rec.n_readings
    n_pts = sum(m.width for m in seen["/sonar/points_corrected"])
    assert n_pts == int(np.isfinite(rec.range_m).sum())


def test_g2o_round_trip_and_gtsam_reads_it(tmp_path):
    import gtsam
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.1], [2.0, 0.5, 0.2]])
    info = np.diag([100.0, 50.0, 400.0])
    edges = [(0, 1, (1.0, 0.0, 0.1), info), (1, 2, (1.0, 0.4, 0.1), info), (0, 2, (2.0, 0.5, 0.2), info)]
    text = g2o_text(poses, edges)
    p2, e2 = parse_g2o(text)
    np.testing.assert_allclose(p2, poses)
    np.testing.assert_allclose(e2[1][3], info)
    f = tmp_path / "g.g2o"
    f.write_text(text)
    graph, initial = gtsam.readG2o(str(f), False)
    assert initial.size() == 3 and graph.size() == 3
    assert initial.atPose2(2).x() == pytest.approx(2.0)


@pytest.mark.parametrize("text, words", [
    ("VERTEX_SE2 0 1 2\n", "line 1 .*needs 4 values"),
    ("VERTEX_SE2 0 0 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0\n", "line 2 .*needs 11 values"),
    ("VERTEX_XYZ 0 0 0 0\n", "unknown record"),
])
def test_bad_g2o(text, words):
    with pytest.raises(ValueError, match=words):
        parse_g2o(text)
