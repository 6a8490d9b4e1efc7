"""The local maps' compiled dilation (pipeline/backends/graph/local_map.py) against scipy's."""
import numpy as np
import pytest
from scipy import ndimage

from sonarslam.pipeline.backends.graph import local_map as LM


@pytest.mark.skipif(LM._dilate_cross_once_compiled is None, reason="numba is not installed")
def test_dilate_cross_is_scipys_binary_dilation():
    rng = np.random.default_rng(0)
    for trial in range(300):
        ny, nx = (int(v) for v in rng.integers(1, 50, 2))
        mask = rng.uniform(size=(ny, nx)) < rng.uniform(0.0, 0.3)
        if trial % 7 == 0:
            mask[0, :] = mask[:, -1] = True                 # on the edges
        for it in (1, 2, 3):
            assert np.array_equal(LM.dilate_cross(mask, it), ndimage.binary_dilation(mask, iterations=it))
    mask = np.zeros((9, 9), dtype=bool)
    mask[4, 4] = True
    assert LM.dilate_cross(mask, 2).sum() == 13                # the diamond of radius 2
    assert LM.dilate_cross(mask, 0).all()                      # < 1: until it stops changing, as scipy
