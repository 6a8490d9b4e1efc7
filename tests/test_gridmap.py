"""OccupancyGrid and the thesis' inverse sonar model against hand-computed cells."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sonarslam.gridmap import (GridConfig, OccupancyGrid, SonarModelConfig, SonarModelParams,
                               inverse_sonar_model, model_cells, prob_to_logodds)


def logit(p: float) -> float:
    return math.log(p / (1.0 - p))


# --- the sensor model, golden 5x5 ----------------------------------------------------------------
# Cell size c = 1 m, sensor at (0, 2.5) facing +x (yaw 0), measured range s = 3.1 m, beta = 30 deg,
# R = 5 m, region-1 half width w = 0.5 cell = 0.5 m, Max_occupied = 0.98. Cell (i, j) has its centre at
# (i + 0.5, j + 0.5), so relative to the sensor dx = i + 0.5, dy = j - 2.
# Row j = 2 (on the axis, alpha = 0, r = dx):
#   (0,2) r=0.5 < s-w=2.6: region 2, P(free) = ((5-0.5)/5 + 1)/2 = 0.95, p = 1-(0.5+0.5*0.95) = 0.025,
#         l = ln(0.025/0.975) = -3.663562
#   (1,2) r=1.5: P(free) = (0.7 + 1)/2 = 0.85, p = 0.075, l = ln(0.075/0.925) = -2.512306
#   (2,2) r=2.5: P(free) = (0.5 + 1)/2 = 0.75, p = 0.125, l = ln(1/7) = -1.945910
#   (3,2) r=3.5 in [2.6, 3.6]: region 1, P(occ) = (0.3 + 1)/2 * 0.98 = 0.637, p = 0.5+0.5*0.637 = 0.8185,
#         l = ln(0.8185/0.1815) = 1.506218
#   (4,2) r=4.5 > s+w = 3.6: region 3, nothing.
# Rows j = 1 and 3 (|dy| = 1):
#   (2,1), (2,3): dx=2.5, r = sqrt(7.25) = 2.692582 (region 1), alpha = atan(0.4) = 21.8014 deg,
#         P(occ) = ((5-2.692582)/5 + (30-21.8014)/30)/2 * 0.98 = (0.461484 + 0.273287)/2 * 0.98 = 0.360037,
#         p = 0.680019, l = 0.753857
#   (0,*) alpha = 63.4 deg, (1,*) alpha = 33.7 deg: outside the cone (region 4);
#   (3,*) r = 3.640 > 3.6 and (4,*) r = 4.61: region 3.
# Rows 0 and 4 (|dy| = 2): alpha >= 23.96 deg only at dx >= 4.5 where r = 4.92 > 3.6 (region 3); the rest
#   are outside the cone. So exactly six cells carry evidence.
GOLDEN_5x5 = {
    (0, 2): -3.663562, (1, 2): -2.512306, (2, 2): -1.945910, (3, 2): 1.506218,
    (2, 1): 0.753857, (2, 3): 0.753857,
}


def test_sensor_model_golden_5x5():
    params = SonarModelParams(max_occupied=0.98, region1_half_width_cells=0.5)
    i, j, dl = inverse_sonar_model(np.array([[0.0, 2.5, 0.0]]), np.array([3.1]), math.radians(30.0), 5.0,
                                   1.0, params)
    got = {(int(a), int(b)): float(v) for a, b, v in zip(i, j, dl)}
    assert set(got) == set(GOLDEN_5x5)
    for k, v in GOLDEN_5x5.items():
        assert got[k] == pytest.approx(v, abs=2e-6), k
    g = OccupancyGrid(cell_size_m=1.0)
    g.add(i, j, dl)
    expected = np.zeros((5, 5))
    for (a, b), v in GOLDEN_5x5.items():
        expected[b, a] = v            # row = y index, column = x index
    np.testing.assert_allclose(g.window(0, 0, 5, 5), expected, atol=2e-6)


# --- golden 10x10: a sensor facing +y at negative coordinates (catches x/y transposition) ----------
# c = 0.5 m, sensor at (-1.75, -3.0) facing +y (yaw 90 deg), s = 2.0 m, beta = 10 deg, R = 4 m,
# w = 1 cell = 0.5 m, Max_occupied = 0.98. Column i = -4 has centres at x = -1.75 (dx = 0, alpha = 0);
# row j has centre y = (j + 0.5) * 0.5, so dy = r = 0.25 + 0.5 (j + 6) for j >= -6.
#   j=-6 r=0.25 region 2: P(free) = (3.75/4 + 1)/2 = 0.96875, p = 0.015625 = 1/64, l = ln(1/63) = -4.143135
#   j=-5 r=0.75:          P(free) = (0.8125 + 1)/2 = 0.90625, p = 0.046875, l = ln(3/61) = -3.012262
#   j=-4 r=1.25 (< 1.5):  P(free) = (0.6875 + 1)/2 = 0.84375, p = 0.078125, l = ln(5/59) = -2.468100
#   j=-3 r=1.75 region 1: P(occ) = (0.5625 + 1)/2 * 0.98 = 0.765625, p = 0.8828125, l = ln(113/15) = 2.019338
#   j=-2 r=2.25 region 1: P(occ) = (0.4375 + 1)/2 * 0.98 = 0.704375, p = 0.8521875, l = 1.751862
#   j=-1 r=2.75 > s + w = 2.5: region 3.
# Neighbour columns (dx = +-0.5) need dy >= 0.5 / tan(10 deg) = 2.84 > 2.5 to be in the cone: none.
# The window starts at global (-8, -8): column -4 -> 4, rows j + 8 = 2..6.
def test_sensor_model_golden_10x10_rotated_negative():
    params = SonarModelParams(max_occupied=0.98, region1_half_width_cells=1.0)
    i, j, dl = inverse_sonar_model(np.array([[-1.75, -3.0, math.pi / 2]]), np.array([2.0]),
                                   math.radians(10.0), 4.0, 0.5, params)
    g = OccupancyGrid(cell_size_m=0.5)
    g.add(i, j, dl)
    expected = np.zeros((10, 10))
    expected[2:7, 4] = [-4.143135, -3.012262, -2.468100, 2.019338, 1.751862]
    np.testing.assert_allclose(g.window(-8, -8, 10, 10), expected, atol=2e-6)
    assert len(i) == 5


def test_sensor_model_batch_equals_single_readings_and_chunking():
    rng = np.random.default_rng(1)
    poses = np.column_stack([rng.uniform(-2, 2, 20), rng.uniform(-2, 2, 20), rng.uniform(-np.pi, np.pi, 20)])
    ranges = rng.uniform(0.2, 1.8, 20)
    ranges[3] = np.nan
    p = SonarModelParams()
    k, i, j, dl = model_cells(poses, ranges, 0.2, 5.0, 0.05, p)
    small = SonarModelParams(chunk_cells=100)     # forces many batches
    k2, i2, j2, dl2 = model_cells(poses, ranges, 0.2, 5.0, 0.05, small)
    np.testing.assert_array_equal(k, k2)
    np.testing.assert_array_equal(i, i2)
    np.testing.assert_allclose(dl, dl2)
    for n in (0, 7, 19):
        _, a, b, v = model_cells(poses[n:n + 1], ranges[n:n + 1], 0.2, 5.0, 0.05, p)
        np.testing.assert_array_equal(a, i[k == n])
        np.testing.assert_array_equal(b, j[k == n])
        np.testing.assert_allclose(v, dl[k == n])
    assert not np.any(k == 3)      # no echo and no_echo_free_range_m None: nothing


def test_no_echo_reading_is_free_space_only_up_to_configured_range():
    pose = np.array([[0.0, 0.0, 0.0]])
    i, j, dl = inverse_sonar_model(pose, np.array([np.nan]), 0.26, 5.0, 0.05, SonarModelParams())
    assert len(i) == 0
    p = SonarModelParams(no_echo_free_range_m=1.0)
    i, j, dl = inverse_sonar_model(pose, np.array([np.nan]), 0.26, 5.0, 0.05, p)
    assert len(i) > 0 and np.all(dl < 0)
    r = np.hypot((i + 0.5) * 0.05, (j + 0.5) * 0.05)
    assert r.max() <= 1.0 + 1e-12 and r.max() > 0.95


def test_model_params_from_config_and_validation():
    p = SonarModelParams.from_config(SonarModelConfig(max_occupied=0.9, region1_half_width_cells=2.0))
    assert p.max_occupied == 0.9 and p.region1_half_width_cells == 2.0
    with pytest.raises(ValueError, match="max_occupied"):
        SonarModelParams(max_occupied=1.5)
    with pytest.raises(ValueError, match="ranges"):
        inverse_sonar_model(np.zeros((1, 3)), np.array([-1.0]), 0.2, 5.0, 0.05)
    with pytest.raises(ValueError, match="2 ranges"):
        inverse_sonar_model(np.zeros((1, 3)), np.array([1.0, 1.0]), 0.2, 5.0, 0.05)


# --- the grid --------------------------------------------------------------------------------------
def test_logodds_update_is_bayes_fusion_with_prior_half():
    # Two readings each giving p = 0.7 for one cell: eq. 17 from the 0.5 prior gives
    # P = 0.7*0.7 / (0.7*0.7 + 0.3*0.3) = 0.49 / 0.58 = 0.8448276.
    g = OccupancyGrid(cell_size_m=0.035)
    g.add([3], [4], [logit(0.7)])
    g.add([3], [4], [logit(0.7)])
    assert g.probability()[4 - g.offset[1], 3 - g.offset[0]] == pytest.approx(0.49 / 0.58, abs=1e-12)
    # Repeats in one call are summed the same way.
    h = OccupancyGrid(cell_size_m=0.035)
    h.add([3, 3], [4, 4], [logit(0.7), logit(0.7)])
    assert h.values_at(np.array([3]), np.array([4]))[0] == pytest.approx(2 * logit(0.7))


def test_thousand_updates_clamp_and_can_be_revised():
    g = OccupancyGrid(cell_size_m=0.05, logodds_min=-6.0, logodds_max=6.0)
    for _ in range(1000):
        g.add([0, 1], [0, 0], [0.85, -0.85])
    assert g.values_at(np.array([0, 1]), np.array([0, 0])).tolist() == [6.0, -6.0]
    g.add([0], [0], [-0.85])      # one contrary reading moves a clamped cell at once
    assert g.values_at(np.array([0]), np.array([0]))[0] == pytest.approx(5.15)


def test_growth_keeps_data_and_offsets():
    g = OccupancyGrid(cell_size_m=0.1, grow_chunk_cells=8)
    g.add([0, 2], [0, 1], [1.0, -2.0])
    first_shape = g.shape
    g.add([-300], [500], [0.5])
    assert g.shape[0] > first_shape[0] and g.shape[1] > first_shape[1]
    assert g.values_at(np.array([0, 2, -300]), np.array([0, 1, 500])).tolist() == [1.0, -2.0, 0.5]
    assert int(g.known().sum()) == 3
    i0, j0 = g.offset
    assert g.origin_xy == pytest.approx((i0 * 0.1, j0 * 0.1))
    assert i0 <= -300 and j0 <= 0
    # window: a copy, 0 outside the stored block
    w = g.window(-1, -1, 4, 3)
    assert w.shape == (3, 4)
    assert w[1, 1] == 1.0 and w[2, 3] == -2.0
    w[1, 1] = 99.0
    assert g.values_at(np.array([0]), np.array([0]))[0] == 1.0
    far = g.window(10_000, 10_000, 2, 2)
    assert np.all(far == 0)
    # amortised growth: small extensions at an edge reallocate rarely
    reallocs = 0
    arr = g.logodds
    for k in range(200):
        g.add([2 + k], [1], [0.1])
        if g.logodds is not arr:
            reallocs += 1
            arr = g.logodds
    assert reallocs <= 3


def test_thresholding():
    g = OccupancyGrid.from_logodds(np.array([[3.0, -3.0, 0.0, logit(0.7), logit(0.3), 0.9, -0.9]]),
                                   cell_size_m=0.05)
    tri = g.thresholded(0.7, 0.3)
    # p > 0.7 occupied (strict), p < 0.3 free (strict), else unknown; logit(0.7) = 0.847 < 0.9
    assert tri.dtype == np.int8
    assert tri.tolist() == [[100, 0, -1, -1, -1, 100, 0]]
    with pytest.raises(ValueError):
        g.thresholded(0.3, 0.7)


def test_world_to_index_negative_coordinates():
    g = OccupancyGrid(cell_size_m=0.035)
    xy = np.array([[0.0, 0.0], [0.0349, 0.035], [-0.001, -0.035], [-0.0351, 1.0], [-1.0, -1.0]])
    # floor(x / 0.035): 0, 0 | 0, 1 | -1, -1 | -2, 28 | floor(-28.57) = -29
    assert g.world_to_index(xy).tolist() == [[0, 0], [0, 1], [-1, -1], [-2, 28], [-29, -29]]
    assert g.world_to_index(xy).dtype == np.int64
    np.testing.assert_allclose(g.index_to_world(np.array([[-1, 2]])), [[-0.0175, 0.0875]])


def test_bad_updates_raise_and_leave_grid_unchanged():
    g = OccupancyGrid(cell_size_m=0.05)
    g.add([0], [0], [1.0])
    before = g.logodds.copy()
    with pytest.raises(ValueError, match="not finite"):
        g.add([0, 1], [0, 0], [1.0, np.nan])
    with pytest.raises(ValueError, match="equal lengths"):
        g.add([0, 1], [0], [1.0, 1.0])
    np.testing.assert_array_equal(g.logodds, before)
    with pytest.raises(ValueError, match="cell_size_m"):
        OccupancyGrid(cell_size_m=0.0)


def test_from_config_copy_and_crop():
    g = OccupancyGrid.from_config(GridConfig(cell_size_m=0.02, logodds_min=-3.0, logodds_max=4.0))
    assert (g.cell_size_m, g.logodds_min, g.logodds_max) == (0.02, -3.0, 4.0)
    g.add([5, 7], [-2, 3], [10.0, -10.0])
    assert g.values_at(np.array([5, 7]), np.array([-2, 3])).tolist() == [4.0, -3.0]
    c = g.copy()
    c.add([5], [-2], [-1.0])
    assert g.values_at(np.array([5]), np.array([-2]))[0] == 4.0
    k = g.cropped()
    assert k.shape == (6, 3) and k.offset == (5, -2)
    assert prob_to_logodds(0.5) == 0.0
