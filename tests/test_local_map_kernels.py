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


@pytest.mark.skipif(LM._lattice_cells_compiled is None, reason="numba is not installed")
def test_compiled_local_map_is_the_numpy_one_bit_for_bit(monkeypatch):
    """``local_map`` from the compiled cell kernels against the transform / floor / bincount path, on random
    submaps (float32 log-odds, empty ones among them) at random poses, the cells on rounding edges too."""
    from sonarslam.pipeline.backends.graph.submaps import Submap
    rng = np.random.default_rng(3)
    c = 0.035
    for trial in range(60):
        sms = []
        for k in range(int(rng.integers(1, 7))):
            ny, nx = (int(v) for v in rng.integers(1, 80, 2))
            lo = (rng.normal(0.0, 2.0, (ny, nx)) * (rng.uniform(size=(ny, nx)) < 0.3)).astype(np.float32)
            if k == 2:
                lo[:] = 0.0                                           # a submap with no nonzero cell
            sms.append(Submap(k, 0, 1, 0.0, np.zeros(3), 0.0, 0.0, lo, (int(rng.integers(-50, 50)),
                                                                      int(rng.integers(-50, 50))),
                              np.zeros((0, 2)), 1, 0.0, 0.0))
        poses = np.c_[rng.normal(0.0, 3.0, (len(sms), 2)), rng.uniform(-np.pi, np.pi, len(sms))]
        if trial % 5 == 0:
            poses[:, 2] = 0.0                                         # cell centres land on cell centres
        got = LM.local_map(sms, poses, c)
        with monkeypatch.context() as m:
            m.setattr(LM, "_lattice_cells_compiled", None)
            ref = LM.local_map(sms, poses, c)
        assert np.array_equal(got.logodds, ref.logodds) and np.array_equal(np.signbit(got.logodds),
                                                                          np.signbit(ref.logodds))
        assert got.offset == ref.offset and np.array_equal(got.known, ref.known)
        assert got.logodds.dtype == ref.logodds.dtype and got.known.dtype == ref.known.dtype
    empty = [Submap(0, 0, 1, 0.0, np.zeros(3), 0.0, 0.0, np.zeros((3, 3), np.float32), (0, 0), np.zeros((0, 2)), 1,
                    0.0, 0.0)]
    e = LM.local_map(empty, np.zeros((1, 3)), c)
    assert e.logodds.shape == (1, 1) and not e.known.any()
