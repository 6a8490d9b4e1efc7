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
