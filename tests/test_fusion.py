"""gridmap.fuse_readings (the compiled fusion kernel) against the numpy model it replaces.

The reference is today's numpy implementation, kept here as it is used by the pipeline before the kernel:
``model_cells`` then ``OccupancyGrid.add`` once per chunk of readings (sum per cell, then clamp). The kernel
must give the same log-odds (max abs difference <= 1e-6 per cell), the same grid block (offset and shape:
the growth follows the touched cells) and the same thresholded map.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from sonarslam.gridmap import (OccupancyGrid, SonarModelParams, fuse_into_grid, fuse_readings, fusion_backend,
                               model_cells)
from sonarslam.gridmap import fusion as fusion_mod

from test_gridmap import GOLDEN_5x5

BACKENDS = ["numba", "numpy"]
TOL = 1e-6


def reference_grid(poses, ranges, beta, R, c, params, chunk=4096, lo=-6.0, hi=6.0) -> OccupancyGrid:
    """Today's numpy path: model_cells + OccupancyGrid.add per chunk of readings (the clamp order)."""
    g = OccupancyGrid(c, lo, hi)
    beta = np.broadcast_to(np.asarray(beta, dtype=float), (len(poses),))
    R = np.broadcast_to(np.asarray(R, dtype=float), (len(poses),))
    for a in range(0, len(poses), chunk):
        sl = slice(a, a + chunk)
        _, i, j, dl = model_cells(poses[sl], ranges[sl], beta[sl], R[sl], c, params)
        g.add(i, j, dl)
    return g


def reference_sum(poses, ranges, beta, R, c, params):
    """Unclamped per-cell sums of the numpy model as (array (ny, nx), (i0, j0)) on the touched box."""
    _, i, j, dl = model_cells(poses, ranges, beta, R, c, params)
    if len(i) == 0:
        return np.zeros((0, 0)), None
    i0, j0 = int(i.min()), int(j.min())
    nx, ny = int(i.max()) - i0 + 1, int(j.max()) - j0 + 1
    return np.bincount((j - j0) * nx + (i - i0), weights=dl, minlength=nx * ny).reshape(ny, nx), (i0, j0)


def assert_same_grid(g: OccupancyGrid, ref: OccupancyGrid) -> float:
    assert g.offset == ref.offset and g.shape == ref.shape
    d = float(np.abs(g.logodds - ref.logodds).max()) if g.logodds.size else 0.0
    assert d <= TOL
    np.testing.assert_array_equal(g.thresholded(0.7, 0.3), ref.thresholded(0.7, 0.3))
    np.testing.assert_array_equal(g.known(), ref.known())
    return d


def random_readings(rng, n, spread_m=3.0, nan_frac=0.1):
    poses = np.column_stack([rng.uniform(-spread_m, spread_m, n), rng.uniform(-spread_m, spread_m, n),
                             rng.uniform(-np.pi, np.pi, n)])
    ranges = rng.uniform(0.0, 2.2, n)
    ranges[rng.random(n) < nan_frac] = np.nan
    return poses, ranges


@pytest.fixture(params=BACKENDS)
def backend(request):
    if request.param == "numba" and fusion_backend() != "numba":
        pytest.fail("numba is a dependency of sonarslam: the compiled kernel must be available")
    return request.param


# --- golden fixtures (derivations in test_gridmap.py) ----------------------------------------------
def test_golden_5x5_through_the_kernel(backend):
    params = SonarModelParams(max_occupied=0.98, region1_half_width_cells=0.5)
    acc, (i0, j0) = fuse_readings(np.array([[0.0, 2.5, 0.0]]), np.array([3.1]), math.radians(30.0), 5.0,
                                  1.0, params, backend=backend)
    got = {(i0 + a, j0 + b): float(acc[b, a]) for b, a in zip(*np.nonzero(acc))}
    assert set(got) == set(GOLDEN_5x5)
    for k, v in GOLDEN_5x5.items():
        assert got[k] == pytest.approx(v, abs=2e-6), k


def test_golden_10x10_through_the_kernel(backend):
    params = SonarModelParams(max_occupied=0.98, region1_half_width_cells=1.0)
    acc, (i0, j0) = fuse_readings(np.array([[-1.75, -3.0, math.pi / 2]]), np.array([2.0]),
                                  math.radians(10.0), 4.0, 0.5, params, backend=backend)
    assert (i0, j0) == (-4, -6) and acc.shape == (5, 1)
    np.testing.assert_allclose(acc[:, 0], [-4.143135, -3.012262, -2.468100, 2.019338, 1.751862], atol=2e-6)


# --- randomised equivalence with the numpy model ------------------------------------------------------
@pytest.mark.parametrize("seed", range(6))
def test_random_readings_equal_the_numpy_model(seed, backend):
    rng = np.random.default_rng(seed)
    n = 300
    poses, ranges = random_readings(rng, n)
    c = float(rng.choice([0.035, 0.05, 0.1, 0.25]))
    # betas across the octant reductions of the kernel's atan (pi/8 and 3 pi/8), up to near pi/2
    beta = rng.choice([0.05, 0.2618, 0.3927, 0.5, 0.9, 1.2, 1.55], n)
    R = rng.uniform(1.0, 7.0, n)
    params = SonarModelParams(region1_half_width_cells=float(rng.choice([0.5, 1.0, 2.0])),
                              no_echo_free_range_m=None if seed % 2 else 1.3,
                              max_occupied=float(rng.uniform(0.6, 1.0)),
                              probability_floor=float(rng.choice([0.01, 0.05])))
    ref, off = reference_sum(poses, ranges, beta, R, c, params)
    acc, o = fuse_readings(poses, ranges, beta, R, c, params, backend=backend)
    assert o == off and acc.shape == ref.shape
    assert np.abs(acc - ref).max() <= TOL
    np.testing.assert_array_equal(acc != 0, ref != 0)
    # and through a clamped grid with small chunks (clamp after each chunk)
    g = OccupancyGrid(c, -2.0, 2.0)
    fuse_into_grid(g, poses, ranges, beta, R, params, chunk_readings=37, backend=backend)
    assert_same_grid(g, reference_grid(poses, ranges, beta, R, c, params, chunk=37, lo=-2.0, hi=2.0))


def test_cells_on_the_model_boundaries_take_the_numpy_decision(backend):
    # Sensors on cell corners and centres, axes along the lattice and the diagonals, ranges that put
    # region boundaries (r = s - w, r = s + w) and cone edges (alpha = beta) on cell centres.
    c = 0.1
    xs = np.array([0.0, 0.05, 0.1, -0.3])
    yaws = np.arange(-8, 8) * (np.pi / 8)
    poses = np.array([[x, y, a] for x in xs for y in xs for a in yaws])
    n = len(poses)
    ranges = np.tile([0.5, 0.45, 1.0, 0.95, 0.3], n // 5 + 1)[:n]
    beta = np.tile([math.atan(0.5), math.atan(1.0 / 3.0), np.pi / 4 - 1e-12, np.pi / 8], n // 4 + 1)[:n]
    params = SonarModelParams(region1_half_width_cells=0.5)
    ref, off = reference_sum(poses, ranges, beta, 2.0, c, params)
    acc, o = fuse_readings(poses, ranges, beta, 2.0, c, params, backend=backend)
    assert o == off and acc.shape == ref.shape
    assert np.abs(acc - ref).max() <= TOL
    np.testing.assert_array_equal(acc != 0, ref != 0)


def test_threads_do_not_change_the_result():
    rng = np.random.default_rng(7)
    poses, ranges = random_readings(rng, 500)
    a1, o1 = fuse_readings(poses, ranges, 0.26, 6.5, 0.035, threads=1)
    a2, o2 = fuse_readings(poses, ranges, 0.26, 6.5, 0.035, threads=2)
    a3, o3 = fuse_readings(poses, ranges, 0.26, 6.5, 0.035, threads=3)
    assert o1 == o2 == o3
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(a1, a3)


# --- the options every caller needs ----------------------------------------------------------------
def test_layers_equal_separate_calls_on_a_common_block(backend):
    rng = np.random.default_rng(3)
    poses, ranges = random_readings(rng, 60, spread_m=1.0, nan_frac=0.0)
    layer = rng.integers(0, 4, 60)
    acc, (i0, j0) = fuse_readings(poses, ranges, 0.26, 6.5, 0.05, layer=layer, n_layers=5, backend=backend)
    assert acc.shape[0] == 5 and not acc[4].any()
    for l in range(4):
        sub, (a, b) = fuse_readings(poses[layer == l], ranges[layer == l], 0.26, 6.5, 0.05, backend=backend)
        h, w = sub.shape
        np.testing.assert_array_equal(acc[l, b - j0:b - j0 + h, a - i0:a - i0 + w], sub)
        assert np.count_nonzero(acc[l]) == np.count_nonzero(sub)


def test_free_only_free_weight_clamp_dtype_pad(backend):
    rng = np.random.default_rng(4)
    poses, ranges = random_readings(rng, 80, spread_m=1.0, nan_frac=0.0)
    far = rng.random(80) < 0.5
    params = SonarModelParams()
    k, i, j, dl = model_cells(poses, ranges, 0.26, 6.5, 0.05, params)
    keep = (dl < 0) | ~far[k]
    i, j, dl = i[keep], j[keep], dl[keep]
    dl = np.where(dl < 0, 0.25 * dl, dl)
    g = OccupancyGrid(0.05, -1.5, 1.5)
    g.add(i, j, dl)
    ref = g.window(int(i.min()) - 3, int(j.min()) - 3, int(i.max() - i.min()) + 7, int(j.max() - j.min()) + 7)
    acc, o = fuse_readings(poses, ranges, 0.26, 6.5, 0.05, params, free_only=far, free_weight=0.25,
                           clamp=(-1.5, 1.5), dtype=np.float32, pad_cells=3, backend=backend)
    assert acc.dtype == np.float32 and o == (int(i.min()) - 3, int(j.min()) - 3) and acc.shape == ref.shape
    assert np.abs(acc - ref).max() <= TOL


def _graph_fuse_submap_reference(free_weight, cap, c, proj, recording, anchor, odom_r, idx, far):
    """The graph back-end's submap fusion as it was before the kernel (numpy model + OccupancyGrid.add, no
    clamp), kept as the reference: anchor-frame sensor poses, far readings' ranges capped and their arcs
    dropped, free evidence weighted, float32 with the lattice offset."""
    from sonarslam.gridmap import OccupancyGrid
    from sonarslam.gridmap.sonar_model import model_cells
    from sonarslam.factors.se2 import between, compose
    grid = OccupancyGrid(c, -1e6, 1e6)
    sensor = compose(between(anchor, odom_r[idx]), proj.mount[idx])
    rng = np.where(far[idx], cap, recording.range_m[idx])
    k_, ci, cj, cdl = model_cells(sensor, rng, proj.beta[idx], proj.R[idx], c, proj.params)
    keep_c = (cdl < 0) | ~far[idx[k_]]
    ci, cj, cdl = ci[keep_c], cj[keep_c], cdl[keep_c]
    cdl = np.where(cdl < 0, free_weight * cdl, cdl)
    grid.add(ci, cj, cdl)
    return grid.logodds.astype(np.float32), (int(grid.offset[0]), int(grid.offset[1]))


def test_graph_submaps_equal_graph_fuse_submap(backend):
    """The graph back-end's submaps (graph.submaps._fuse_submap, through fuse_readings) against the numpy
    reference above, on an open-hall run with near and far readings."""
    from sonarslam.evaluation.sim import simulate
    from sonarslam.pipeline.backends.graph import submaps as graph
    from sonarslam.pipeline.config import Config
    from sonarslam.pipeline.render import ReadingProjector

    rec = simulate("open-hall", seed=0, duration_s=40.0)
    config = Config()
    cfg = config.graph
    cap, free_weight = cfg.submaps.occupied_max_range_m, cfg.submaps.free_weight
    c = float(config.grid.cell_size_m)
    proj = ReadingProjector(rec, graph.submap_config(config))
    odom_r = rec.reading_poses()
    r_ = rec.range_m
    far = np.isfinite(r_) & (np.nan_to_num(r_, nan=0.0) >= cap)
    used = np.flatnonzero(proj.used)
    assert far[used].any() and (~far[used]).any()
    import os
    old = os.environ.get("SONARSLAM_FUSION")
    for a, b in ((0, 150), (150, 400)):
        idx = used[a:b]
        anchor = odom_r[idx[0]]
        lo_ref, off_ref = _graph_fuse_submap_reference(free_weight, cap, c, proj, rec, anchor, odom_r, idx, far)
        try:
            os.environ["SONARSLAM_FUSION"] = backend
            lo, off, pts = graph._fuse_submap(cfg, c, proj, rec, anchor, odom_r, idx, far)
        finally:
            if old is None:
                os.environ.pop("SONARSLAM_FUSION", None)
            else:
                os.environ["SONARSLAM_FUSION"] = old
        assert off == off_ref and lo.shape == lo_ref.shape and lo.dtype == lo_ref.dtype
        assert np.abs(lo - lo_ref).max() <= TOL
        assert len(pts) == int(np.sum(lo_ref >= cfg.submaps.occupied_logodds))


def test_render_grid_equals_the_numpy_path():
    """The final map of a simulated corridor log: render_grid (kernel) vs model_cells + grid.add per chunk."""
    from sonarslam.evaluation.sim import simulate
    from sonarslam.pipeline.config import Config
    from sonarslam.pipeline.render import RENDER_CHUNK_READINGS, ReadingProjector, render_grid
    from sonarslam.factors.se2 import compose

    rec = simulate("thesis-hallway", seed=0, duration_s=60.0)
    cfg = Config()
    poses = rec.reading_poses()
    g, counts = render_grid(rec, poses, cfg)
    proj = ReadingProjector(rec, cfg)
    idx = np.flatnonzero(proj.used)
    sp = compose(poses[idx], proj.mount[idx])
    ref = reference_grid(sp, rec.range_m[idx], proj.beta[idx], proj.R[idx], cfg.grid.cell_size_m, proj.params,
                         chunk=RENDER_CHUNK_READINGS, lo=cfg.grid.logodds_min, hi=cfg.grid.logodds_max)
    assert counts["rendered"] == len(idx) > 100
    assert_same_grid(g, ref)


def test_validation_and_empty_input(backend):
    e, o = fuse_readings(np.zeros((0, 3)), np.zeros(0), 0.2, 5.0, 0.05, backend=backend)
    assert e.shape == (0, 0)
    e, o = fuse_readings(np.zeros((1, 3)), np.array([np.nan]), 0.2, 5.0, 0.05, backend=backend)
    assert e.shape == (0, 0)
    e, o = fuse_readings(np.zeros((1, 3)), np.array([np.nan]), 0.2, 5.0, 0.05, layer=[0], n_layers=3,
                         backend=backend)
    assert e.shape == (3, 0, 0)
    with pytest.raises(ValueError, match="2 ranges"):
        fuse_readings(np.zeros((1, 3)), np.array([1.0, 1.0]), 0.2, 5.0, 0.05, backend=backend)
    with pytest.raises(ValueError, match="beam_half_angle"):
        fuse_readings(np.zeros((1, 3)), np.array([1.0]), 1.6, 5.0, 0.05, backend=backend)
    with pytest.raises(ValueError, match="layer"):
        fuse_readings(np.zeros((2, 3)), np.array([1.0, 1.0]), 0.2, 5.0, 0.05, layer=[0, 3], n_layers=2)
    with pytest.raises(ValueError, match="backend"):
        fuse_readings(np.zeros((1, 3)), np.array([1.0]), 0.2, 5.0, 0.05, backend="cuda")


def test_numpy_fallback_when_numba_is_unavailable(monkeypatch):
    monkeypatch.setattr(fusion_mod, "_KERNEL", None)
    monkeypatch.setattr(fusion_mod, "_KERNEL_ERROR", "numba not installed (test)")
    assert fusion_backend() == "numpy"
    acc, o = fuse_readings(np.array([[0.0, 2.5, 0.0]]), np.array([3.1]), math.radians(30.0), 5.0, 1.0,
                           SonarModelParams(region1_half_width_cells=0.5))
    assert np.count_nonzero(acc) == len(GOLDEN_5x5)
    with pytest.raises(RuntimeError, match="unavailable"):
        fuse_readings(np.zeros((1, 3)), np.array([1.0]), 0.2, 5.0, 0.05, backend="numba")


def test_grid_blocks_end_as_add_window_one_by_one():
    """GridBlocks (one reallocation per batch) leaves the grid as add_window of each block in turn."""
    from sonarslam.gridmap.fusion import GridBlocks
    rng = np.random.default_rng(5)
    blocks = []
    for _ in range(40):
        h, w = (int(v) for v in rng.integers(1, 30, 2))
        blocks.append((rng.normal(0.0, 2.0, (h, w)), (int(rng.integers(-300, 300)), int(rng.integers(-300, 300)))))
    for max_cells in (1, 500, 1 << 23):
        a = OccupancyGrid(0.05, -3.0, 3.0)
        b = OccupancyGrid(0.05, -3.0, 3.0)
        pend = GridBlocks(b, max_cells=max_cells)
        for blk, (i0, j0) in blocks:
            a.add_window(i0, j0, blk)
            pend.add(blk, (i0, j0))
        pend.flush()
        assert a.offset == b.offset and a.shape == b.shape
        np.testing.assert_array_equal(a.logodds, b.logodds)


def test_reused_work_buffers_do_not_leak_between_calls():
    """The compiled kernel keeps its work buffers per thread and re-zeroes them: calls of every size, with
    clamp, free_weight 0, layers and padding, in any order give what a fresh process gives."""
    if fusion_backend() != "numba":
        pytest.skip("numba kernel only")
    rng = np.random.default_rng(11)
    cases = []
    for n, spread, kw in ((400, 3.0, {}), (5, 0.5, {"clamp": (-1.0, 1.0)}), (200, 8.0, {"free_weight": 0.0}),
                          (60, 1.0, {"pad_cells": 3, "dtype": np.float32}), (1, 0.1, {})):
        poses, ranges = random_readings(rng, n, spread_m=spread)
        cases.append((poses, ranges, kw))
    fresh = [fuse_readings(p, r, 0.26, 2.0, 0.035, **kw) for p, r, kw in cases]
    fusion_mod._SCRATCH.__dict__.clear()
    for _ in range(2):
        for (p, r, kw), (a, o) in zip(cases[::-1], fresh[::-1]):
            b, ob = fuse_readings(p, r, 0.26, 2.0, 0.035, **kw)
            assert ob == o and b.dtype == a.dtype
            np.testing.assert_array_equal(b, a)
    flat = fusion_mod._SCRATCH.flat
    assert flat is not None and not flat.any()


def test_kernel_boxes_contain_the_numpy_models_boxes():
    """The kernel's cone boxes (trig shared with the kernel) are never smaller than sonar_model's."""
    if fusion_backend() != "numba":
        pytest.skip("numba kernel only")
    from sonarslam.gridmap._fusion_numba import cone_boxes
    from sonarslam.gridmap.sonar_model import cone_bounding_boxes
    rng = np.random.default_rng(3)
    n = 20000
    poses = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), rng.uniform(-np.pi, np.pi, n)])
    poses[::4, 2] = rng.integers(-8, 9, len(poses[::4])) * (np.pi / 8)      # axes on the lattice/diagonals
    poses[1::4, :2] = rng.integers(-60, 60, (len(poses[1::4]), 2)) * 0.05     # sensors on cell corners
    beta = rng.choice([0.05, 0.2618, np.pi / 8, np.pi / 4, 1.2, 1.55], n)
    reach = rng.uniform(0.0, 3.0, n)
    for c in (0.035, 0.05, 0.1):
        ref = cone_bounding_boxes(poses, reach, beta, c)
        got, trig = cone_boxes(poses[:, 0].copy(), poses[:, 1].copy(), poses[:, 2].copy(), reach, beta, c)
        assert np.all(got[0] <= ref[0]) and np.all(got[1] <= ref[1])
        assert np.all(got[2] >= ref[2]) and np.all(got[3] >= ref[3])
        assert np.all(np.abs(got - np.array(ref)) <= 1)
        np.testing.assert_allclose(trig, [np.cos(poses[:, 2]), np.sin(poses[:, 2]), np.cos(beta), np.sin(beta)],
                                   atol=1e-15)


def test_narrow_cell_loop_equals_the_general_one():
    """The loop compiled for beta < pi/8 short of P = 0 (_cells_narrow) gives the general loop's values and
    flags on the same cells, including cells outside the cone, at the apex and on the region boundaries."""
    if fusion_backend() != "numba":
        pytest.skip("numba kernel only")
    from sonarslam.gridmap._fusion_numba import _cells_fast, _cells_narrow
    rng = np.random.default_rng(12)
    for b, s_lo, rk, occ_ok, fw in ((0.2618, 1.2, 1.27, True, 1.0), (0.05, 1e300, 1.3, False, 0.25),
                                    (0.39, 0.5, 0.535, True, 0.5)):
        n = 3000
        ang = rng.uniform(-2.5 * b, 2.5 * b, n)
        r = rng.uniform(0.0, 1.5 * rk, n)
        r[:40] = np.repeat([s_lo if s_lo < 1e9 else rk, rk], 20)      # on the region boundaries
        ang[40:60] = b                                                 # on the cone's edge
        r[60:70] = rng.uniform(0.0, 1e-4, 10)                         # at the apex
        U, V = r * np.cos(ang), r * np.sin(ang)
        out = [np.zeros(n), np.zeros(n, dtype=np.bool_), np.zeros(n), np.zeros(n, dtype=np.bool_)]
        args = (n, b, 0.5 / b, 0.5 / 6.45, s_lo, rk, occ_ok, 0.98, 0.98, fw)
        a1 = _cells_fast(out[0], out[1], U, V, *args, False, False)
        a2 = _cells_narrow(out[2], out[3], U, V, *args)
        assert a1 == a2 and out[1].any()
        np.testing.assert_array_equal(out[1], out[3])
        assert np.abs(out[0] - out[2]).max() <= 1e-15 and np.count_nonzero(out[0]) > n // 10
        np.testing.assert_array_equal(out[0] != 0, out[2] != 0)
