"""Relation files (Kuemmerle et al. 2009): parsing, pose lookup by interpolation, relation error."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sonarslam.evaluation import metrics
from sonarslam.evaluation.relations import (RelationsError, load_relations, parse_relations, poses_at,
                                            relation_errors)

from conftest import dataset_path

GOOD = """\
# t1 t2 dx dy dz droll dpitch dyaw
976052905.167303 976052911.885496 -0.056990 -0.128430 0.000000 0.000000 0.000000 -1.682210

976052896.784509 976052905.167303 -0.153130 -0.051420 0.000000 0.000000 0.000000 -2.405850
976054982.975750 976054982.195045 0.024890 0.066370 0.000000 0.000000 0.000000 0.549450
"""

# Hand-made estimate: t = 0, 1, 2 s at (0, 0, 0), (1, 0, pi/2), (1, 1, pi).
T_EST = np.array([0.0, 1.0, 2.0])
P_EST = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, math.pi / 2], [1.0, 1.0, math.pi]])


def test_parse_good_file_keeps_order_and_backward_relations():
    rel = parse_relations(GOOD, "good.relations")
    assert len(rel) == 3
    assert rel.t1[0] == 976052905.167303 and rel.t2[0] == 976052911.885496
    np.testing.assert_array_equal(rel.motion[1], [-0.153130, -0.051420, -2.405850])   # dx, dy, dyaw columns
    assert rel.t2[2] < rel.t1[2]          # a relation may point back in time (intel.relations has 6)
    np.testing.assert_array_equal(rel.out_of_plane, np.zeros((3, 3)))


@pytest.mark.parametrize("text, needle", [
    ("1 2 0 0 0 0 0 0\n1 2 0 0 0 0 0\n", "line 2 of bad.relations: a relation needs 8 columns"),
    ("1 2 0 0 0 0 0 0\n\n3 4 0 x 0 0 0 0\n", "line 3 of bad.relations: 'x' is not a number"),
    ("1 2 0 0 0 0 0 nan\n", "line 1 of bad.relations: dyaw = nan is not finite"),
    ("5 5 0 0 0 0 0 0\n", "line 1 of bad.relations: t1 = t2"),
    ("# only a comment\n", "bad.relations: no relations"),
])
def test_parse_malformed_names_file_and_line(text, needle):
    with pytest.raises(RelationsError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        parse_relations(text, "bad.relations")


def test_load_missing_file(tmp_path):
    with pytest.raises(RelationsError, match="does not exist"):
        load_relations(tmp_path / "nope.relations")


def test_poses_at_hand_computed():
    # t = 0.5: halfway between (0,0,0) and (1,0,pi/2) -> (0.5, 0, pi/4); t = 1.5 -> (1, 0.5, 3 pi/4)
    got = poses_at(np.array([0.5, 1.5, 2.0]), T_EST, P_EST)
    np.testing.assert_allclose(got[0], [0.5, 0.0, math.pi / 4], atol=1e-12)
    np.testing.assert_allclose(got[1], [1.0, 0.5, 3 * math.pi / 4], atol=1e-12)
    assert abs(abs(got[2, 2]) - math.pi) < 1e-12


def test_poses_at_rejects_non_monotonic_estimate_and_outside_query():
    t = np.array([0.0, 1.0, 1.0, 2.0])
    with pytest.raises(RelationsError, match=r"stamp 2 \(1.000000\) follows 1.000000"):
        poses_at(np.array([0.5]), t, np.zeros((4, 3)))
    with pytest.raises(RelationsError, match="outside the estimate's span"):
        poses_at(np.array([2.5]), T_EST, P_EST)


def test_relation_error_hand_computed():
    # Relation A, t1 = 0.5, t2 = 1.5: estimate poses (0.5, 0, pi/4) and (1, 0.5, 3pi/4); their relative
    # motion: the world step (0.5, 0.5) rotated by -pi/4 is (sqrt(0.5), 0), dyaw = pi/2. The reference says
    # (sqrt(0.5), 0.1, pi/2 - 0.1): error = ref^-1 est, translational norm 0.1 (a rotation keeps norms),
    # rotational 0.1 rad = 5.7296 deg.
    # Relation B, t1 = 0, t2 = 2: estimate (1, 1, pi) = reference -> 0 error.
    # Relation C, t2 = 3 s: outside the estimate (ends at 2 s) -> not scored, counted as outside.
    text = (f"0.5 1.5 {math.sqrt(0.5)!r} 0.1 0 0 0 {math.pi / 2 - 0.1!r}\n"
            f"0 2 1 1 0 0 0 {math.pi!r}\n"
            f"1 3 0 0 0 0 0 0\n")
    rel = parse_relations(text, "hand.relations")
    e = relation_errors(rel, T_EST, P_EST)
    np.testing.assert_array_equal(e.index, [0, 1])
    np.testing.assert_allclose(e.trans_m, [0.1, 0.0], atol=1e-12)
    np.testing.assert_allclose(e.rot_deg, [math.degrees(0.1), 0.0], atol=1e-10)
    s = e.summary()
    assert s["n"] == 2 and s["n_outside"] == 1
    # mean of (0.1, 0) = 0.05, population std = 0.05; same for the rotation in degrees
    assert s["trans_mean_m"] == pytest.approx(0.05, abs=1e-12)
    assert s["trans_std_m"] == pytest.approx(0.05, abs=1e-12)
    assert s["rot_mean_deg"] == pytest.approx(math.degrees(0.05), abs=1e-10)
    assert s["rot_std_deg"] == pytest.approx(math.degrees(0.05), abs=1e-10)
    # the metrics module's implementation agrees
    m = metrics.relation_error(T_EST, P_EST, rel.t1, rel.t2, rel.motion)
    assert m.n == 2 and m.trans_mean_m == pytest.approx(s["trans_mean_m"], abs=1e-12)
    assert m.rot_std_deg == pytest.approx(s["rot_std_deg"], abs=1e-10)


def test_relation_error_nothing_inside():
    rel = parse_relations("10 11 0 0 0 0 0 0\n", "late.relations")
    s = relation_errors(rel, T_EST, P_EST).summary()
    assert s["n"] == 0 and s["n_outside"] == 1 and math.isnan(s["trans_mean_m"])


def test_real_intel_relations_parse():
    rel = load_relations(dataset_path("freiburg", "intel", "intel.relations"))
    assert len(rel) == 2984                  # README.txt of the Freiburg folder
    assert int(np.sum(rel.t2 < rel.t1)) == 6
