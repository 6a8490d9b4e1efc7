"""pipeline.render: the one filter and projector of readings."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sonarslam.gridmap import SonarModelParams, inverse_sonar_model
from sonarslam.pipeline import render as render_mod
from sonarslam.pipeline.config import Config
from sonarslam.pipeline.render import ReadingProjector, classify_readings, render_grid
from sonarslam.pipeline.recording import Recording, Ring, Sensor
from sonarslam.factors.se2 import compose

BETA = math.radians(12.0)


def two_sensor_ring() -> Ring:
    # sensor 0 faces forward at x = 0.1 m, sensor 1 faces left at y = 0.1 m; 0.2 .. 3.0 m
    return Ring("test2", (Sensor(0.1, 0.0, 0.0, BETA, 0.2, 3.0), Sensor(0.0, 0.1, math.pi / 2, BETA, 0.2, 3.0)))


def recording(ranges, sensors=None, odom_pose=None) -> Recording:
    ranges = np.asarray(ranges, dtype=float)
    n = len(ranges)
    sensors = np.zeros(n, dtype=int) if sensors is None else np.asarray(sensors)
    odom_t = np.array([0.0, 10.0])
    odom_pose = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]) if odom_pose is None else odom_pose
    return Recording(odom_t, odom_pose, np.linspace(0.0, 10.0, n), sensors, ranges, two_sensor_ring())


def test_classify_counts_each_reason_once():
    # NaN -> no_echo; 0.1 < min 0.2 -> below_min_range; 3.5 > max 3.0 -> above_max_range;
    # 2.5 and 2.0 >= model_max_range_m 2.0 -> beyond_model_range; 1.0 and 0.2 (= min) -> used.
    rec = recording([np.nan, 0.1, 3.5, 2.5, 2.0, 1.0, 0.2])
    cfg = Config().sonar_model
    used, counts = classify_readings(rec, cfg)
    assert used.tolist() == [False, False, False, False, False, True, True]
    assert counts == {"total": 7, "used": 2, "used_echo": 2, "used_no_echo": 0, "no_echo": 1,
                      "below_min_range": 1, "above_max_range": 1, "beyond_model_range": 2}
    # no model cut-off: 2.5 and 2.0 are used; 3.5 stays above the sensor's max range
    cfg2 = cfg.model_copy(update={"model_max_range_m": None, "no_echo_free_range_m": 1.5})
    used, counts = classify_readings(rec, cfg2)
    assert used.tolist() == [True, False, False, True, True, True, True]
    assert counts["used_no_echo"] == 1 and counts["no_echo"] == 0 and counts["beyond_model_range"] == 0
    assert counts["used"] + sum(counts[r] for r in render_mod.REASONS) == counts["total"]


def test_render_grid_equals_the_model_at_the_given_poses():
    rec = recording([1.0, 1.5, np.nan, 0.8], sensors=[0, 1, 0, 1])
    cfg = Config()
    cfg.grid.cell_size_m = 0.05
    poses = np.array([[0.0, 0.0, 0.0], [0.5, 0.2, 0.3], [0.0, 0.0, 0.0], [-1.0, -2.0, -2.0]])
    grid, counts = render_grid(rec, poses, cfg)
    assert counts["rendered"] == 3 and counts["no_echo"] == 1
    # by hand: each used reading's sensor pose = robot pose (+) mount, then the model
    mount = rec.ring.poses()[[0, 1, 1]]
    sp = compose(poses[[0, 1, 3]], mount)
    i, j, dl = inverse_sonar_model(sp, np.array([1.0, 1.5, 0.8]), BETA, 3.0, 0.05, SonarModelParams())
    ref = Config().grid
    from sonarslam.gridmap import OccupancyGrid
    g2 = OccupancyGrid(0.05, ref.logodds_min, ref.logodds_max)
    g2.add(i, j, dl)
    i0, j0 = g2.offset
    ny, nx = g2.shape
    np.testing.assert_allclose(grid.window(i0, j0, nx, ny), g2.logodds)
    assert int(grid.known().sum()) == int(g2.known().sum())


def test_render_grid_chunking_does_not_change_the_map(monkeypatch):
    rng = np.random.default_rng(5)
    n = 300
    t = np.linspace(0, 30, 31)
    odom = np.column_stack([np.linspace(0, 3, 31), np.zeros(31), np.linspace(0, 1, 31)])
    rec = Recording(t, odom, np.sort(rng.uniform(0, 30, n)), rng.integers(0, 2, n), rng.uniform(0.3, 1.9, n),
                    two_sensor_ring())
    # Increments of one chunk are summed before the clamp, so chunking may change clamped cells only:
    # with clamps out of reach the maps must be identical.
    cfg = Config()
    cfg.grid.logodds_min, cfg.grid.logodds_max = -1e6, 1e6
    poses = rec.reading_poses()
    g_big, _ = render_grid(rec, poses, cfg)
    monkeypatch.setattr(render_mod, "RENDER_CHUNK_READINGS", 7)
    calls = []
    g_small, _ = render_grid(rec, poses, cfg, progress=lambda d, tot, s: calls.append(d))
    i0, j0 = g_big.offset
    ny, nx = g_big.shape
    np.testing.assert_allclose(g_small.window(i0, j0, nx, ny), g_big.logodds, atol=1e-9)
    assert calls[-1] == n and len(calls) == math.ceil(n / 7)


def test_render_grid_mask_and_bad_input():
    rec = recording([1.0, 1.2, 1.4])
    cfg = Config()
    poses = rec.reading_poses()
    g, counts = render_grid(rec, poses, cfg, mask=np.array([True, False, False]))
    assert counts["masked_out"] == 2 and counts["rendered"] == 1
    with pytest.raises(ValueError, match=r"must be \(3, 3\)"):
        render_grid(rec, poses[:2], cfg)
    bad = poses.copy()
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="reading 1"):
        render_grid(rec, bad, cfg)
    with pytest.raises(ValueError, match="mask"):
        render_grid(rec, poses, cfg, mask=np.array([True]))


def test_projector_beam_and_R_overrides_and_incremental_integration():
    rec = recording([1.0, 1.0])
    cfg = Config()
    cfg.sonar_model.beam_half_angle_rad = 0.05
    cfg.sonar_model.evidence_max_range_m = 4.0
    p = ReadingProjector(rec, cfg)
    assert np.all(p.beta == 0.05) and np.all(p.R == 4.0)
    g = render_mod.new_grid(cfg)
    poses = rec.reading_poses()
    assert p.integrate(g, np.array([0]), poses[:1]) == 1
    assert p.integrate(g, np.array([1]), poses[1:]) == 1
    g_all, _ = render_grid(rec, poses, cfg)
    i0, j0 = g_all.offset
    ny, nx = g_all.shape
    np.testing.assert_allclose(g.window(i0, j0, nx, ny), g_all.logodds)
