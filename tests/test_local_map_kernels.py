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


def test_overlap_inliers_from_buckets_is_the_kd_tree_one(monkeypatch):
    """``matching.overlap_inliers`` with the bucketed nearest distance against the KD-tree path, points at
    the inlier distance to the last bits among them."""
    from sonarslam.factors import covariance as C
    from sonarslam.pipeline.backends.graph import matching as M
    from sonarslam.pipeline.backends.graph.submaps import Submap
    if C._nearest_distance_compiled is None:
        pytest.skip("numba is not installed")
    rng = np.random.default_rng(4)
    c = 0.035
    for trial in range(40):
        lo = (rng.normal(0.0, 2.0, (60, 70)) * (rng.uniform(size=(60, 70)) < 0.2)).astype(np.float32)
        sm = Submap(0, 0, 1, 0.0, np.zeros(3), 0.0, 0.0, lo, (-30, -35), np.zeros((0, 2)), 1, 0.0, 0.0)
        lm = LM.own_map(sm, c)
        tgt = lm.points(0.5)
        n = int(rng.integers(1, 400))
        k = rng.integers(0, len(tgt), n)
        ang = rng.uniform(0.0, 2.0 * np.pi, n)
        r = np.where(rng.uniform(size=n) < 0.3, 0.07 * (1.0 + rng.uniform(-1e-15, 1e-15, n)), rng.uniform(0, 0.2, n))
        pts = tgt[k] + np.c_[r * np.cos(ang), r * np.sin(ang)]
        got = M.overlap_inliers(lm, pts, tgt, 0.07)
        with monkeypatch.context() as m:
            m.setattr(M, "_nearest_distance_compiled", None)
            ref = M.overlap_inliers(lm, pts, tgt, 0.07)
        assert got == ref
    assert M.overlap_inliers(lm, pts, np.zeros((0, 2)), 0.07) == (0.0, int(lm.known_at(pts).sum()))
