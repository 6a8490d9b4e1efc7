"""The compiled likelihood-field kernels (factors/covariance.py) against the scipy code they replace."""
import numpy as np
import pytest
from scipy import ndimage

from sonarslam.factors import covariance as C
from sonarslam.factors.registration import MatchParams

pytestmark = pytest.mark.skipif(C._bilinear_compiled is None, reason="numba is not installed")


def test_distance_grid_gives_the_kd_tree_field_bit_for_bit(monkeypatch):
    rng = np.random.default_rng(0)
    for _ in range(3):
        target = np.cumsum(rng.normal(0.0, 0.03, (800, 2)), axis=0) + rng.uniform(-3.0, 3.0, 2)
        compiled = C.build_likelihood_field(target, MatchParams(), 1.0)
        with monkeypatch.context() as m:
            m.setattr(C, "_distance_grid_compiled", None)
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
    with pytest.raises(ValueError, match="exceeds the bucket size"):
        C.PointBuckets(pts, cutoff).nearest_distance(q, 2.0 * cutoff)


def test_exact_log_likelihood_is_the_kd_tree_one(monkeypatch):
    rng = np.random.default_rng(3)
    target = np.cumsum(rng.normal(0.0, 0.03, (600, 2)), axis=0)
    field = C.build_likelihood_field(target, MatchParams(), 0.5)
    assert field.buckets is not None
    q = target[rng.integers(0, 600, 300)] + rng.normal(0.0, 0.1, (300, 2))
    import dataclasses
    assert np.array_equal(field.exact(q), dataclasses.replace(field, buckets=None).exact(q))
