"""The compiled likelihood-field kernels (factors/covariance.py) against the scipy code they replace."""
import numpy as np
import pytest
from scipy import ndimage

from sonarslam.factors import covariance as C
from sonarslam.factors.registration import MatchParams

pytestmark = pytest.mark.skipif(C._bilinear_compiled is None, reason="numba is not installed")


def test_distance_grid_gives_the_kd_tree_field_bit_for_bit(monkeypatch):
    rng = np.random.default_rng(0)
    for trial in range(5):
        target = np.cumsum(rng.normal(0.0, 0.03, (800, 2)), axis=0) + rng.uniform(-3.0, 3.0, 2)
        if trial >= 3:          # on cell centres, as a local map's points: distances land on the cutoff
            target = np.unique(np.floor(target / 0.05), axis=0) * 0.05 + 0.025
        compiled = C.build_likelihood_field(target, MatchParams(), 1.0)
        with monkeypatch.context() as m:
            m.setattr(C, "_distance_grid_sq_compiled", None)
            reference = C.build_likelihood_field(target, MatchParams(), 1.0)
        assert np.array_equal(compiled.logl, reference.logl)
        assert np.array_equal(compiled.origin_xy, reference.origin_xy)


def test_bilinear_lookup_equals_map_coordinates_inside_and_the_floor_outside():
    rng = np.random.default_rng(1)
    grid = rng.normal(size=(30, 40))
    u = np.r_[rng.uniform(-2.0, 42.0, 5000), 0.0, 39.0, -1e-12, 39.0 + 1e-9]
    v = np.r_[rng.uniform(-2.0, 32.0, 5000), 0.0, 29.0, 3.0, 3.0]
    out = np.empty(len(u))
    C._bilinear_compiled(grid, u, v, -7.0, out)
    ref = ndimage.map_coordinates(grid, [v, u], order=1, mode="constant", cval=-7.0, prefilter=False)
    assert np.max(np.abs(out - ref)) < 1e-12
    assert np.array_equal(out == -7.0, ref == -7.0)


def test_bucketed_nearest_distance_gives_the_kd_tree_answer_bit_for_bit():
    rng = np.random.default_rng(2)
    cutoff = 4.0 * MatchParams().field_sigma_m
    for n in (1, 7, 800, 3000):
        pts = np.round(rng.uniform(-3.0, 3.0, (n, 2)) / 0.035) * 0.035 + 0.0175    # cell centres
        k = rng.integers(0, n, 400)
        ang = rng.uniform(0.0, 2.0 * np.pi, 400)
        r = cutoff * (1.0 + rng.uniform(-1e-15, 1e-15, 400))         # at the bound, to the last bits
        q = np.r_[rng.uniform(-4.0, 4.0, (2000, 2)), pts[k] + np.c_[r * np.cos(ang), r * np.sin(ang)],
                  pts[k[:20]], [[1e9, -1e9]]]
        ref, _ = C.cKDTree(pts).query(q, k=1, distance_upper_bound=cutoff)
        got = C.PointBuckets(pts, 1.25 * cutoff).nearest_distance(q, cutoff)
        assert np.array_equal(got, ref)                 # inf where nothing is within the bound, in both
        assert np.isinf(got).any() and np.isfinite(got).any()
        for cell in (None, 0.035, 0.3):                 # each cell's candidates (the field's search)
            assert np.array_equal(C.NearestCells(pts, cutoff, cell).nearest_distance(q, cutoff), ref)
        assert np.array_equal(C.NearestCells(pts, cutoff).nearest_distance(q, 0.5 * cutoff),
                              C.cKDTree(pts).query(q, k=1, distance_upper_bound=0.5 * cutoff)[0])
    with pytest.raises(ValueError, match="exceeds the bucket size"):
        C.PointBuckets(pts, cutoff).nearest_distance(q, 2.0 * cutoff)
    with pytest.raises(ValueError, match="exceeds the cells' bound"):
        C.NearestCells(pts, cutoff).nearest_distance(q, 2.0 * cutoff)


def test_nearest_cells_give_the_kd_tree_answer_bit_for_bit_on_walls_far_from_the_origin():
    """Wall-like targets (the local maps' cell centres) 1 km from the origin, queries about the walls,
    on cell corners and at the bound: ``NearestCells`` against the KD-tree, value for value."""
    rng = np.random.default_rng(5)
    cutoff = 4.0 * MatchParams().field_sigma_m
    for trial in range(6):
        t = np.linspace(0.0, 1.0, 2000)
        wall = np.c_[rng.uniform(-5, 5) + 8.0 * t, rng.uniform(-5, 5) + 3.0 * np.sin(rng.uniform(1, 6) * t)]
        pts = np.unique(np.floor(wall / 0.035), axis=0) * 0.035 + 0.0175 + (1000.0 if trial % 2 else 0.0)
        k = rng.integers(0, len(pts), 3000)
        ang = rng.uniform(0.0, 2.0 * np.pi, 3000)
        r = np.where(rng.uniform(size=3000) < 0.3, cutoff * (1.0 + rng.uniform(-1e-15, 1e-15, 3000)),
                     rng.uniform(0.0, 0.4, 3000))
        q = pts[k] + np.c_[r * np.cos(ang), r * np.sin(ang)]
        cells = C.NearestCells(pts, cutoff)
        q = np.r_[q, np.c_[cells.x0 + cells.g * rng.integers(0, cells.ncx, 200),      # on cell corners
                           cells.y0 + cells.g * rng.integers(0, cells.ncy, 200)]]
        ref, _ = C.cKDTree(pts).query(q, k=1, distance_upper_bound=cutoff)
        assert np.array_equal(cells.nearest_distance(q, cutoff), ref)


def test_exact_log_likelihood_is_the_kd_tree_one(monkeypatch):
    rng = np.random.default_rng(3)
    target = np.cumsum(rng.normal(0.0, 0.03, (600, 2)), axis=0)
    field = C.build_likelihood_field(target, MatchParams(), 0.5)
    assert field.buckets is not None
    q = target[rng.integers(0, 600, 300)] + rng.normal(0.0, 0.1, (300, 2))
    import dataclasses
    assert np.array_equal(field.exact(q), dataclasses.replace(field, buckets=None).exact(q))


def test_compiled_lattice_gather_gives_the_padded_gather_bit_for_bit(monkeypatch):
    from sonarslam.factors import registration_correlative as RC
    if RC._shifted_values_compiled is None:
        pytest.skip("numba is not installed")
    rng = np.random.default_rng(4)
    for trial in range(6):
        target = np.cumsum(rng.normal(0.0, 0.03, (700, 2)), axis=0)
        src = target[rng.integers(0, 700, 250)] + rng.normal(0.0, 0.02, (250, 2))
        params = MatchParams(window_xy_m=0.3 + 0.2 * trial, window_yaw_rad=0.2)
        field = C.build_likelihood_field(target, params, params.window_xy_m)
        w = rng.uniform(0.5, 1.0, 250)
        guess = np.array([rng.normal(0, 0.1), rng.normal(0, 0.1), rng.normal(0, 0.05)])
        pooled = ndimage.maximum_filter(field.logl, size=3, mode="constant", cval=field.floor_logl)
        for kw in ({}, {"shift_cells": 3, "logl": pooled, "prior": guess}):
            got = RC._lattice_search(field, src, w, guess, params, **kw)      # the floor-padded table
            with monkeypatch.context() as m:
                m.setattr(RC, "_MAX_PADDED_RATIO", 0.0)       # no padded copy: bounds tested value by value
                checked = RC._lattice_search(field, src, w, guess, params, **kw)
                m.setattr(RC, "_shifted_values_compiled", None)
                ref = RC._lattice_search(field, src, w, guess, params, **kw)
            for r in (got, checked):
                assert np.array_equal(r[0], ref[0]) and r[1] == ref[1] and r[2] == ref[2]
    # the gather itself, with indices far outside the table on every side
    table = rng.normal(size=(20, 30))
    ix = rng.integers(-15, 45, 100)
    iy = rng.integers(-15, 35, 100)
    shifts = np.arange(-4, 5)
    out = np.empty((9, 9, 100))
    RC._shifted_values_compiled(table, -9.0, ix, iy, shifts, out)
    pad = 30
    f = np.pad(table, pad, constant_values=-9.0)
    ref = f[iy[None, None, :] + pad + shifts[:, None, None], ix[None, None, :] + pad + shifts[None, :, None]]
    assert np.array_equal(out, ref)
    # and from the floor-padded table, each base index moved by the pads
    monkeypatch.setattr(RC, "_MAX_PADDED_RATIO", 1e9)      # indices far outside this small table
    padded = RC._floor_padded(table, -9.0, [(ix, iy)], 5)
    fp, plx, ply = padded
    got = np.empty_like(out)
    RC._shifted_values_padded_compiled(fp.reshape(-1), fp.shape[1], ix + plx, iy + ply, shifts,
                                       np.empty(100, dtype=np.int64), got)
    assert np.array_equal(got, ref)
    monkeypatch.setattr(RC, "_MAX_PADDED_RATIO", 4.0)
    assert RC._floor_padded(table, -9.0, [(ix + 1000, iy)], 5) is None      # far off: no padded copy


def test_score_surface_from_shifted_bilinear_lookups_is_the_numpy_one_bit_for_bit(monkeypatch):
    rng = np.random.default_rng(6)
    for trial in range(8):
        target = np.cumsum(rng.normal(0.0, 0.03, (int(rng.integers(50, 1500)), 2)), axis=0)
        n = int(rng.integers(20, 400))
        src = target[rng.integers(0, len(target), n)] + rng.normal(0.0, 0.03, (n, 2))
        field = C.build_likelihood_field(target, MatchParams(), 0.5)
        w = np.ones(n) if trial % 2 else rng.uniform(0.2, 1.0, n)
        pose = rng.normal(0.0, 0.05, 3)
        got = C.surface_covariance(field, src, w, pose, MatchParams())
        with monkeypatch.context() as m:       # one compiled call per dx instead of one per yaw
            m.setattr(C, "_bilinear_surface_compiled", None)
            per_dx = C.surface_covariance(field, src, w, pose, MatchParams())
            m.setattr(C, "_bilinear_shifted_compiled", None)    # and the numpy lookups
            ref = C.surface_covariance(field, src, w, pose, MatchParams())
        assert np.array_equal(got[0], ref[0]) and got[1:] == ref[1:]
        assert np.array_equal(per_dx[0], ref[0]) and per_dx[1:] == ref[1:]


def test_surface_kernel_gives_the_shifted_lookups_bit_for_bit():
    """``_bilinear_surface`` (all shifts of one yaw, transposed table) against ``_bilinear_shifted`` (one
    dx per call), points inside, on the edges and outside the table."""
    rng = np.random.default_rng(8)
    for trial in range(5):
        ny, nx = (int(v) for v in rng.integers(5, 60, 2))
        grid = rng.normal(size=(ny, nx))
        c = 0.05
        n = int(rng.integers(1, 500))
        q = rng.uniform(-0.5, [nx * c + 0.5, ny * c + 0.5], (n, 2))
        q[: n // 10] = np.round(q[: n // 10] / c) * c + 0.5 * c        # on cell centres
        dxs = np.arange(-6, 7) * c
        dys = np.arange(-int(rng.integers(0, 7)), 7) * c
        got = np.empty((len(dxs), len(dys), n))
        C._bilinear_surface_compiled(np.ascontiguousarray(grid.T), q, dxs, dys, 0.0, 0.0, c, -9.0, got)
        for a, dx in enumerate(dxs):
            ref = np.empty((len(dys), n))
            C._bilinear_shifted_compiled(grid, q, float(dx), dys, 0.0, 0.0, c, -9.0, ref)
            assert np.array_equal(got[a], ref)
        assert (got == -9.0).any() and (got != -9.0).any()


def test_mean_only_is_mean_scores_mean_bit_for_bit():
    """The searches score with ``mean_only`` (no support fraction): the same numbers as ``mean_score``'s
    mean, for the plain mean and the supported-points one, on values shaped as each search passes them."""
    rng = np.random.default_rng(7)
    field = C.build_likelihood_field(np.cumsum(rng.normal(0.0, 0.03, (400, 2)), axis=0), MatchParams(), 0.5)
    for shape in ((250,), (13, 250), (9, 9, 250), (21, 21, 37)):
        n = shape[-1]
        v = rng.uniform(field.floor_logl, 0.0, shape)
        for w in (np.ones(n), rng.uniform(0.0, 1.0, n)):
            for all_points in (True, False):
                for frac in (0.0, 0.5):
                    ref = C.mean_score(v, w, field, frac, all_points)[0]
                    got = C.mean_only(v, w, field, frac, all_points)
                    given = C.mean_only(v, w, field, frac, all_points, max(float(np.sum(w)), 1e-12))
                    assert np.array_equal(got, ref) and np.array_equal(given, ref)
                    assert got.shape == ref.shape == shape[:-1]


def test_compiled_transform_points_is_the_numpy_one_bit_for_bit():
    from sonarslam.factors import registration as R
    if R._transform_compiled is None:
        pytest.skip("numba is not installed")
    rng = np.random.default_rng(10)
    for trial in range(300):
        n = int(rng.integers(0, 700))
        pts = rng.normal(0.0, rng.uniform(0.1, 50.0), (n, 2))
        if trial % 3 == 0:
            pts = np.asfortranarray(pts)
        if trial % 5 == 0:
            pts = np.c_[pts, -pts][:, ::2]                 # a strided view
        pose = np.r_[rng.normal(0.0, 20.0, 2), rng.uniform(-7.0, 7.0)]
        got = R.transform_points(pose, pts)
        c, s = np.cos(pose[2]), np.sin(pose[2])
        ref = np.empty_like(pts)
        ref[:, 0] = c * pts[:, 0] - s * pts[:, 1] + pose[0]
        ref[:, 1] = s * pts[:, 0] + c * pts[:, 1] + pose[1]
        assert np.array_equal(got, ref) and np.array_equal(np.signbit(got), np.signbit(ref))
    assert R.transform_points([1.0, 2.0, 0.5], np.ones((3, 2), dtype=np.float32)).dtype == np.float32


def test_refinement_prior_penalty_in_floats_is_prior_penalty():
    from sonarslam.factors import registration_correlative as RC
    rng = np.random.default_rng(11)
    for _ in range(2000):
        params = MatchParams(prior_sigma_xy_m=float(rng.uniform(0.01, 3.0)),
                             prior_sigma_yaw_rad=float(rng.uniform(0.01, 1.0)),
                             score_temperature=float(rng.uniform(0.1, 3.0)))
        w = rng.uniform(0.0, 1.0, int(rng.integers(1, 900)))
        prior = rng.normal(0.0, 5.0, 3)
        p = prior + rng.normal(0.0, 0.3, 3)
        ref = float(RC.prior_penalty(params, w, prior, p[0] - prior[0], p[1] - prior[1], p[2] - prior[2]))
        assert RC._scalar_prior_penalty(params, w, prior)(p) == ref
    assert RC._scalar_prior_penalty(MatchParams(), w, None)(p) == 0.0


def test_compiled_log_likelihood_of_distances_is_numpys():
    """``exact``'s log-likelihood of the distances compiled: numpy's expression bit for bit, at the cutoff,
    beyond it (inf), at zero and for NaN."""
    if C._loglik_compiled is None:
        pytest.skip("numpy has its own AVX512F exp/log here: exact keeps numpy's expression")
    rng = np.random.default_rng(12)
    d = np.r_[rng.uniform(0.0, 0.3, 200_000), np.inf, 0.0, 0.2, np.nextafter(0.2, 0.0), np.nan]
    for floor, sigma in ((0.01, 0.05), (0.2, 0.03)):
        cutoff = 4.0 * sigma
        ref = np.log(floor + (1.0 - floor) * np.exp(-0.5 * (np.minimum(d, cutoff) / sigma) ** 2))
        out = np.empty(len(d))
        C._loglik_compiled(d, floor, sigma, cutoff, out)
        assert np.array_equal(out, ref, equal_nan=True)


def test_lattice_prior_made_once_per_search_is_prior_penalty_per_yaw():
    """``_lattice_search``'s prior (translation part and divisor made once per search) against the search
    as it was, ``prior_penalty`` per yaw on the numpy gather."""
    from sonarslam.factors import registration_correlative as RC

    def reference(field, src, w, guess, params, prior):
        c = params.cell_size_m
        nw = int(np.ceil(params.window_xy_m / c - 1e-9))
        nyaw = int(np.ceil(params.window_yaw_rad / params.yaw_step_rad - 1e-9))
        yaws = guess[2] + np.arange(-nyaw, nyaw + 1) * params.yaw_step_rad
        shifts = np.arange(-nw, nw + 1)
        total = max(float(np.sum(w)), 1e-12)
        best = (-np.inf, 0, 0, 0)
        for k in range(len(yaws)):
            ix, iy = field.indices(RC.transform_points(np.array([guess[0], guess[1], yaws[k]]), src))
            pad = nw + 1 + int(max(np.abs(ix).max(), np.abs(iy).max()))
            f = np.pad(field.logl, pad, constant_values=field.floor_logl)
            v = f[iy[None, None, :] + pad + shifts[:, None, None], ix[None, None, :] + pad + shifts[None, :, None]]
            s = C.mean_only(v, w, field, params.min_support_fraction, params.score_all_points, total)
            s = s - RC.prior_penalty(params, w, prior, guess[0] + shifts[None, :] * c - prior[0],
                                     guess[1] + shifts[:, None] * c - prior[1], yaws[k] - prior[2])
            jy, jx = np.unravel_index(int(np.argmax(s)), s.shape)
            if not np.isfinite(s[jy, jx]):
                continue
            if s[jy, jx] > best[0] + 1e-12 or (abs(s[jy, jx] - best[0]) <= 1e-12 and
                                               abs(k - nyaw) < abs(best[1] - nyaw)):
                best = (float(s[jy, jx]), k, int(shifts[jx]), int(shifts[jy]))
        _, k, sx, sy = best
        return np.array([guess[0] + sx * c, guess[1] + sy * c, yaws[k]]), best[0]

    rng = np.random.default_rng(13)
    for trial in range(8):
        target = np.cumsum(rng.normal(0.0, 0.03, (600, 2)), axis=0)
        src = target[rng.integers(0, 600, 200)] + rng.normal(0.0, 0.02, (200, 2))
        params = MatchParams(window_xy_m=0.2 + 0.1 * trial, window_yaw_rad=0.1,
                             prior_sigma_xy_m=float(rng.uniform(0.05, 1.0)),
                             prior_sigma_yaw_rad=float(rng.uniform(0.02, 0.5)), score_all_points=bool(trial % 2))
        field = C.build_likelihood_field(target, params, params.window_xy_m)
        w = rng.uniform(0.5, 1.0, 200)
        guess = rng.normal(0.0, [0.1, 0.1, 0.05])
        prior = guess + rng.normal(0.0, [0.05, 0.05, 0.02])
        got = RC._lattice_search(field, src, w, guess, params, prior=prior)
        ref = reference(field, src, w, guess, params, prior)
        assert np.array_equal(got[0], ref[0]) and got[1] == ref[1]
