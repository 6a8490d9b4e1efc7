"""The paired held-out comparison of two runs (``pipeline.heldout.paired_difference``) and the heading
choice made from it (``graph._choose_heading``)."""
import numpy as np
import pytest

from sonarslam.pipeline.backends.graph import _choose_heading
from sonarslam.pipeline.heldout import HeldOut, Paired, paired_difference


def _held(index, ll, block):
    ll = np.asarray(ll, dtype=float)
    return HeldOut(float(ll.mean()), len(ll), 0, np.asarray(index, dtype=np.int64), ll,
                   np.asarray(block, dtype=np.int64))


def test_paired_difference_compares_only_the_readings_both_score_and_takes_its_error_over_blocks():
    a = _held([0, 1, 2, 3, 5, 8], [-1.0, -2.0, -1.0, -1.0, -9.0, -3.0], [0, 0, 1, 1, 2, 3])
    b = _held([0, 1, 2, 3, 4, 8], [-0.5, -1.5, -1.0, -0.5, -7.0, -1.0], [0, 0, 1, 1, 2, 3])
    p = paired_difference(a, b)
    # readings 0, 1, 2, 3, 8 in both (5 only in a, 4 only in b); differences 0.5 0.5 | 0 0.5 | 2.0
    means = np.array([0.5, 0.25, 2.0])                      # per block: 0, 1, 3
    assert p.readings == 5 and p.blocks == 3
    assert p.mean == pytest.approx(means.mean())
    assert p.se == pytest.approx(means.std(ddof=1) / np.sqrt(3))
    assert p.z == pytest.approx(p.mean / p.se)
    assert paired_difference(b, a).mean == pytest.approx(-p.mean)
    # nothing in common, or a single block: no error to judge by
    assert np.isnan(paired_difference(a, _held([4, 6], [-1.0, -1.0], [2, 2])).mean)
    one = paired_difference(_held([0, 1], [-1.0, -1.0], [0, 0]), _held([0, 1], [-0.5, -0.5], [0, 0]))
    assert one.mean == pytest.approx(0.5) and np.isnan(one.se) and np.isnan(one.z) and one.blocks == 1


def test_the_wall_frames_stay_unless_the_run_without_them_is_significantly_better():
    on, off = _held([0], [-1.0], [0]), _held([0], [-1.0], [0])
    nothing = HeldOut(float("nan"), 0, 10)

    def paired(z, mean=-1.0):
        return Paired(mean, abs(mean / z) if z else float("nan"), z, 10, 100)

    assert _choose_heading(off, on, paired(-2.5), 2.0) == 0          # without them, clearly better
    assert _choose_heading(off, on, paired(-1.9), 2.0) == 1          # within the noise: with them
    assert _choose_heading(off, on, paired(+3.0, 1.0), 2.0) == 1
    assert _choose_heading(off, nothing, paired(float("nan")), 2.0) == 0     # the run with them scored nothing
    assert _choose_heading(nothing, on, paired(float("nan")), 2.0) == 1
    # too short a log for an error: the plain means decide
    worse_on = _held([0], [-2.0], [0])
    assert _choose_heading(off, worse_on, paired(float("nan")), 2.0) == 0
    assert _choose_heading(worse_on, on, paired(float("nan")), 2.0) == 1
