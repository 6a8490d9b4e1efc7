"""Branch-and-bound correlative matcher (factors/branch_bound.py)."""
import numpy as np
import pytest

from sonarslam.factors.branch_bound import (HAVE_NUMBA, SCORE_MAX, GridStack, angular_step_rad, build_grid_stack,
                                            grid_stack_from_values, match_branch_bound, match_exhaustive,
                                            refine_match)
from sonarslam.factors.registration import MatchParams, RegistrationError, transform_points
from sonarslam.factors.se2 import inverse, wrap_angle


def walls(segs, step):
    pts = []
    for x0, y0, x1, y1 in segs:
        n = int(np.hypot(x1 - x0, y1 - y0) / step) + 1
        t = np.linspace(0.0, 1.0, n)
        pts.append(np.c_[x0 + t * (x1 - x0), y0 + t * (y1 - y0)])
    return np.vstack(pts)


# A 6 m x 4 m room with an L-shaped partition and a pillar: constrains x, y and yaw.
ROOM = [(0, 0, 6, 0), (6, 0, 6, 4), (6, 4, 0, 4), (0, 4, 0, 0), (2, 2, 3.5, 2), (3.5, 2, 3.5, 3),
        (4.5, 0.8, 4.8, 0.8), (4.8, 0.8, 4.8, 1.1)]


def room_query(true_pose, seed=0, keep=0.15):
    """Target = the room's walls; source = a sparse sample of them seen from ``true_pose``."""
    rng = np.random.default_rng(seed)
    target = walls(ROOM, 0.01)
    sample = target[rng.random(len(target)) < keep]
    return transform_points(inverse(np.asarray(true_pose)), sample), target


def test_stack_levels_are_box_maxima():
    # level h at padded element [r, s] = max of level 0 over rows r..r+2^h-1 and columns s..s+2^h-1,
    # brute force on a 9 x 13 grid whose values are multiples of 1/255 (stored exactly)
    rng = np.random.default_rng(3)
    v = rng.integers(0, 256, size=(9, 13)) / 255.0
    st = grid_stack_from_values(v, np.array([-1.0, 2.0]), 0.1, depth=3)
    assert st.pad == 8 and st.levels.shape == (4, 9 + 9, 13 + 9)
    assert np.array_equal(st.values(), v)
    base = st.levels[0].astype(int)
    for h in range(4):
        w = 1 << h
        lev = st.levels[h].astype(int)
        for r in range(lev.shape[0]):
            for s in range(lev.shape[1]):
                box = base[r:r + w, s:s + w]
                assert lev[r, s] == box.max(), (h, r, s)
        # the zero border that makes clipped look-ups score 0 outside the target
        assert not lev[0].any() and not lev[-1].any() and not lev[:, 0].any() and not lev[:, -1].any()


def test_build_grid_stack_marks_points_and_max_filters():
    # one point at (0.12, 0.07) on a 0.05 m grid: base cell floor(0.12/0.05)=2, floor(0.07/0.05)=1 from
    # the origin of the unpadded grid; the 3x3 filter sets the 3x3 block around it to 1, nothing else
    st = build_grid_stack(np.array([[0.12, 0.07]]), 0.05, depth=2)
    v = st.values()
    assert v.sum() == 9
    assert st.lookup(np.array([[0.12, 0.07], [0.12 + 0.05, 0.07 - 0.05], [0.12 + 0.1, 0.07]])).tolist() == [1, 1, 0]
    assert st.lookup(np.array([[100.0, -100.0]])).tolist() == [0]
    st1 = build_grid_stack(np.array([[0.12, 0.07]]), 0.05, depth=2, max_filter_cells=1)
    assert st1.values().sum() == 1


def test_angular_step_is_cartographers():
    # d_max = 5 m, c = 0.05 m: arccos(1 - 0.0025 / 50) = 0.0100000 rad (about c / d)
    src = np.array([[3.0, 4.0], [1.0, 0.0]])
    assert angular_step_rad(src, 0.05) == pytest.approx(np.arccos(1 - 0.05 ** 2 / (2 * 25.0)), rel=1e-12)
    assert angular_step_rad(src, 0.05) == pytest.approx(0.01, rel=1e-4)
    assert angular_step_rad(np.array([[0.01, 0.0]]), 0.05) == pytest.approx(np.pi)


@pytest.mark.parametrize("seed", range(40))
def test_branch_bound_equals_exhaustive_on_random_grids(seed):
    rng = np.random.default_rng(seed)
    ny, nx = rng.integers(5, 30, size=2)
    # few distinct values so that equal scores (ties) are common
    levels = rng.choice([0.0, 0.0, 0.0, 0.5, 1.0], size=(ny, nx)) if seed % 2 else rng.random((ny, nx))
    c = 0.1
    st = grid_stack_from_values(levels, np.array([0.3, -0.2]), c, depth=int(rng.integers(0, 5)),
                                max_filter_cells=int(rng.choice([1, 3])))
    src = rng.uniform(-1.0, 1.0, size=(int(rng.integers(1, 25)), 2))
    guess = np.array([0.3 + nx * c / 2, -0.2 + ny * c / 2, rng.uniform(-np.pi, np.pi)])
    win = (rng.uniform(0, 1.2), rng.uniform(0, 1.2), rng.uniform(0, 0.6))
    min_score = float(rng.choice([0.0, 0.2, 0.5]))
    ref = match_exhaustive(st, src, guess, *win, min_score=min_score, yaw_step_rad=0.05)
    runs = [dict(kernel="numpy", tau_step=t) for t in (0.001, 0.02, 0.3)]
    if HAVE_NUMBA:
        runs.append(dict(kernel="numba"))
    for kw in runs:
        got = match_branch_bound(st, src, guess, *win, min_score=min_score, yaw_step_rad=0.05, **kw)
        if ref is None:
            assert got is None
            continue
        assert got is not None
        assert got.offset == ref.offset
        assert np.array_equal(got.pose, ref.pose)
        assert got.score == ref.score
        assert got.lattice_size == ref.lattice_size
        assert got.score >= min_score


def test_ties_go_to_the_pose_nearest_the_guess():
    # a uniform grid: every pose whose points stay inside scores 1; the winner is the guess itself
    st = grid_stack_from_values(np.ones((40, 40)), np.zeros(2), 0.1, depth=3)
    src = np.array([[0.2, 0.1], [-0.1, 0.3]])
    guess = np.array([2.0, 2.0, 0.4])
    m = match_branch_bound(st, src, guess, 0.5, 0.5, 0.2, min_score=0.9, yaw_step_rad=0.05)
    assert m.offset == (0, 0, 0) and m.score == 1.0
    assert np.array_equal(m.pose, guess)


KERNELS = ["numpy", pytest.param("numba", marks=pytest.mark.skipif(not HAVE_NUMBA, reason="numba absent"))]


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("cell", [0.05, 0.1])
@pytest.mark.parametrize("offset", [(17, -8, 5), (-11, 13, -19)])
def test_recovers_a_known_lattice_offset_exactly(cell, offset, kernel):
    # the truth on the lattice (k yaw steps, dx, dy cells from the guess) and an unfiltered binary grid;
    # the room is moved off the cell edges (its walls are at multiples of 0.05 m) so that rounding
    # cannot push a point into the next cell: at the truth every source point lands in its own target
    # cell (score 1) and no other pose of the window does as well, neighbours included
    k, dx, dy = offset
    rng = np.random.default_rng(5)
    target = walls(ROOM, 0.01) + np.array([0.0123, 0.0271])
    sample = target[rng.random(len(target)) < 0.15]
    guess = np.array([0.013, -0.021, 0.05])
    step = 2.0 * cell / 7.3           # two cells at the room's farthest corner (7.2 m): one step of
    # yaw moves most points out of their cells (at one cell, a yaw step and a shift can tie at 0.1 m)
    true_pose = guess + np.array([dx * cell, dy * cell, k * step])
    source = transform_points(inverse(true_pose), sample)
    st = build_grid_stack(target, cell, max_filter_cells=1)
    m = match_branch_bound(st, source, guess, 2.0, 2.0, 0.5, min_score=0.55, yaw_step_rad=step, kernel=kernel)
    assert m is not None and m.offset == offset and m.score == 1.0
    assert np.allclose(m.pose, true_pose, atol=1e-12)
    assert m.evaluations < m.lattice_size / 20    # the bound prunes most of the lattice


@pytest.mark.parametrize("cell", [0.05, 0.1])
@pytest.mark.parametrize("true_pose", [(0.83, -0.41, 0.27), (-1.37, 0.66, -0.45)])
def test_recovers_known_offset_off_the_lattice(cell, true_pose):
    # default stack (3x3 max filter): the lattice optimum lies on a plateau of equal scores; measured
    # up to 2.4 cells / 3.6 yaw steps from the truth (refine_match's docstring), hence 3 and 4 here
    true_pose = np.array(true_pose)
    source, target = room_query(true_pose)
    st = build_grid_stack(target, cell)
    m = match_branch_bound(st, source, np.zeros(3), 2.0, 2.0, 0.5, min_score=0.55)
    assert m is not None and m.score > 0.9
    assert np.all(np.abs(m.pose[:2] - true_pose[:2]) <= 3 * cell + 1e-9), (m.pose, true_pose)
    assert abs(wrap_angle(m.pose[2] - true_pose[2])) <= 4 * m.yaw_step_rad + 1e-9
    assert m.evaluations < m.lattice_size / 20
    r = refine_match(m, source, target, MatchParams(cell_size_m=cell / 2))
    assert r.ok, r.reason
    assert np.all(np.abs(r.pose[:2] - true_pose[:2]) < 0.02)
    assert abs(r.pose[2] - true_pose[2]) < 0.006


@pytest.mark.parametrize("kernel", KERNELS)
def test_window_without_the_match_returns_none(kernel):
    true_pose = np.array([1.5, 0.9, 0.3])
    source, target = room_query(true_pose)
    st = build_grid_stack(target, 0.05)
    # the true pose is 1.5 m / 0.9 m away: a +-0.3 m, +-0.05 rad window about the origin misses it
    stats = {}
    assert match_branch_bound(st, source, np.zeros(3), 0.3, 0.3, 0.05, min_score=0.55, stats=stats,
                              kernel=kernel) is None
    assert match_exhaustive(st, source, np.zeros(3), 0.3, 0.3, 0.05, min_score=0.55) is None
    assert 0 < stats["evaluations"] < stats["lattice_size"]
    # far outside the target every point scores 0
    assert match_branch_bound(st, source, np.array([50.0, 50.0, 0.0]), 1.0, 1.0, 0.1, min_score=0.01,
                              kernel=kernel) is None
    # and the same window about the truth finds it
    assert match_branch_bound(st, source, true_pose + [0.1, -0.1, 0.02], 0.3, 0.3, 0.05, kernel=kernel) is not None


def test_refine_match_reaches_sub_cell_with_a_covariance():
    true_pose = np.array([0.83, -0.41, 0.27])
    source, target = room_query(true_pose)
    st = build_grid_stack(target, 0.1)
    m = match_branch_bound(st, source, np.zeros(3), 2.0, 2.0, 0.5)
    r = refine_match(m, source, target, MatchParams(cell_size_m=0.05))
    assert r.ok, r.reason
    # exact distances in the refinement: well below the 0.1 m lattice on noise-free points
    assert np.all(np.abs(r.pose[:2] - true_pose[:2]) < 0.01)
    assert abs(r.pose[2] - true_pose[2]) < 0.005
    assert r.covariance_target.shape == (3, 3) and np.all(np.linalg.eigvalsh(r.covariance_target) > 0)
    assert r.constrained_directions == 2
    assert r.info["bnb_score"] == m.score


@pytest.mark.parametrize("bad", [np.zeros((4, 3)), np.zeros(4), np.zeros((0, 2)),
                                 np.array([[0.0, np.nan], [1.0, 1.0]]), np.array([[np.inf, 0.0]])])
def test_bad_source_raises(bad):
    st = grid_stack_from_values(np.ones((4, 4)), np.zeros(2), 0.1, depth=2)
    with pytest.raises(RegistrationError):
        match_branch_bound(st, bad, np.zeros(3), 0.1, 0.1, 0.1)
    with pytest.raises(RegistrationError):
        match_exhaustive(st, bad, np.zeros(3), 0.1, 0.1, 0.1)


@pytest.mark.parametrize("kwargs", [dict(guess=np.array([0.0, np.nan, 0.0])), dict(guess=np.zeros(2)),
                                    dict(window_x_m=-0.1), dict(window_yaw_rad=np.inf), dict(min_score=1.5),
                                    dict(min_score=np.nan), dict(yaw_step_rad=0.0), dict(tau_step=0.0),
                                    dict(kernel="fortran")])
def test_bad_arguments_raise(kwargs):
    st = grid_stack_from_values(np.ones((4, 4)), np.zeros(2), 0.1, depth=2)
    args = dict(stack=st, source=np.ones((3, 2)), guess=np.zeros(3), window_x_m=0.1, window_y_m=0.1,
                window_yaw_rad=0.1)
    args.update(kwargs)
    with pytest.raises(RegistrationError):
        match_branch_bound(**args)


def test_bad_grids_raise():
    with pytest.raises(RegistrationError):
        grid_stack_from_values(np.full((3, 3), 1.5), np.zeros(2), 0.1)
    with pytest.raises(RegistrationError):
        grid_stack_from_values(np.zeros((3, 3)), np.zeros(3), 0.1)
    with pytest.raises(RegistrationError):
        grid_stack_from_values(np.zeros((3, 3)), np.zeros(2), 0.1, depth=-1)
    with pytest.raises(RegistrationError):
        grid_stack_from_values(np.zeros((3, 3)), np.zeros(2), 0.1, max_filter_cells=2)
    with pytest.raises(RegistrationError):
        build_grid_stack(np.array([[0.0, np.nan]]), 0.1)
    with pytest.raises(RegistrationError):
        build_grid_stack(np.zeros((2, 2)), 0.0)
    with pytest.raises(RegistrationError):
        match_branch_bound("not a stack", np.ones((3, 2)), np.zeros(3), 0.1, 0.1, 0.1)


def test_score_is_the_mean_grid_value():
    # two points on cells of value 1 and 0.2 (0.2 * 255 = 51 exactly): mean 0.6
    v = np.zeros((5, 5))
    v[2, 2] = 1.0
    v[2, 3] = 0.2
    st = grid_stack_from_values(v, np.zeros(2), 1.0, depth=1)
    src = np.array([[2.5, 2.5], [3.5, 2.5]])
    m = match_branch_bound(st, src, np.zeros(3), 0.0, 0.0, 0.0, min_score=0.0, yaw_step_rad=0.1)
    assert m.score == pytest.approx((SCORE_MAX + 51) / (2 * SCORE_MAX))
    assert m.lattice_size == 1 and isinstance(st, GridStack)


def test_stack_from_an_occupancy_grid_keeps_its_lattice():
    # the occupied cells of an OccupancyGrid (probability, free and unknown set to 0) on the grid's own
    # lattice: a look-up at a cell centre returns that cell's probability
    from sonarslam.gridmap import OccupancyGrid
    g = OccupancyGrid(cell_size_m=0.1)
    i = np.array([-3, -3, 4, 10])
    j = np.array([2, 2, -5, 7])
    g.add(i, j, np.array([1.0, 1.0, 3.0, -2.0]))          # (-3, 2) gets 2.0 in log-odds, (10, 7) is free
    p = g.probability()
    occ = g.thresholded(0.65, 0.196) == 100
    st = grid_stack_from_values(np.where(occ, p, 0.0), np.array(g.origin_xy), g.cell_size_m)
    centres = (np.c_[i, j] + 0.5) * 0.1
    expect = [1 / (1 + np.exp(-2.0)), 1 / (1 + np.exp(-2.0)), 1 / (1 + np.exp(-3.0)), 0.0]
    assert np.allclose(st.lookup(centres), np.rint(np.array(expect) * SCORE_MAX) / SCORE_MAX)


def test_thin_points_keeps_one_mean_point_per_cell():
    from sonarslam.factors.branch_bound import thin_points
    # cells of 0.1 m: (0.01, 0.02) and (0.03, 0.08) share cell (0, 0) -> mean (0.02, 0.05); (0.25, -0.01)
    # is alone in cell (2, -1)
    pts = np.array([[0.25, -0.01], [0.01, 0.02], [0.03, 0.08]])
    out = thin_points(pts, 0.1)
    assert np.allclose(out, [[0.02, 0.05], [0.25, -0.01]])
    assert thin_points(np.zeros((0, 2)), 0.1).shape == (0, 2)
    with pytest.raises(RegistrationError):
        thin_points(pts, 0.0)


def test_a_lattice_too_large_for_the_tie_key_is_refused():
    st = grid_stack_from_values(np.ones((4, 4)), np.zeros(2), 0.01, depth=2)
    with pytest.raises(RegistrationError, match="too large"):
        match_branch_bound(st, np.ones((3, 2)), np.zeros(3), 20.0, 20.0, 3.0, yaw_step_rad=1e-4)
