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


# --- `sonarslam evaluate OUT --relations FILE` on hand-made output folders -----------------------------

def _output_folder(tmp_path, t, poses, details=None):
    import json
    from sonarslam.pipeline.outputs import write_tum
    out = tmp_path / "out"
    out.mkdir()
    write_tum(out / "trajectory.tum", t, poses)
    summary = {"backend": "graph" if details else "odometry", **({"backend_details": details} if details else {})}
    (out / "summary.json").write_text(json.dumps(summary))
    return out


def test_cli_evaluate_relations_hand_computed(tmp_path):
    import json
    from typer.testing import CliRunner
    from sonarslam.cli import app
    # the estimate is the hand-made T_EST / P_EST; relation A as in test_relation_error_hand_computed
    # (0.1 m, 0.1 rad off), relation B exact: mean 0.05 m, 2.8648 deg
    out = _output_folder(tmp_path, T_EST, P_EST)
    rel = tmp_path / "hand.relations"
    rel.write_text(f"0.5 1.5 {math.sqrt(0.5)!r} 0.1 0 0 0 {math.pi / 2 - 0.1!r}\n0 2 1 1 0 0 0 {math.pi!r}\n")
    r = CliRunner().invoke(app, ["evaluate", str(out), "--relations", str(rel)])
    assert r.exit_code == 0, r.output
    assert "relation error, translation mean [m]" in r.output and "0.0500" in r.output
    m = json.loads((out / "metrics.json").read_text())
    assert m["relations"]["trans_mean_m"] == pytest.approx(0.05, abs=1e-9)
    assert m["relations"]["rot_mean_deg"] == pytest.approx(math.degrees(0.05), abs=1e-6)
    assert m["relations"]["n"] == 2 and "loops" not in m and "reference" not in m
    r = CliRunner().invoke(app, ["evaluate", str(out), "--relations", str(rel), "--json"])
    assert r.exit_code == 0 and json.loads(r.output)["relations"]["n"] == 2


def test_cli_evaluate_relations_with_graph_extras(tmp_path):
    """A summary with anchors and loops gets the per-submap yaw error and loop precision / recall."""
    import json
    from typer.testing import CliRunner
    from sonarslam.cli import app
    from sonarslam.factors.se2 import between
    t = np.arange(0.0, 20.01, 0.5)
    poses = np.c_[0.2 * t, np.zeros_like(t), np.zeros_like(t)]       # straight line at 0.2 m/s
    lines = [f"{float(t[k])!r} {float(t[k + 1])!r} 0.1 0 0 0 0 0" for k in range(len(t) - 1)]
    rel = tmp_path / "line.relations"
    rel.write_text("\n".join(lines) + "\n")
    at = np.array([0.0, 5.0, 10.0, 15.0])
    ap = np.c_[0.2 * at, np.zeros(4), np.zeros(4)]
    loops = [{"i": 0, "j": 3, "t_i": 0.0, "t_j": 15.0, "measured": between(ap[0], ap[3]).tolist(),
              "accepted": True, "weight": 1.0}]
    out = _output_folder(tmp_path, t, poses,
                         {"anchor_t": at.tolist(), "anchor_poses": ap.tolist(), "loops": loops})
    r = CliRunner().invoke(app, ["evaluate", str(out), "--relations", str(rel)])
    assert r.exit_code == 0, r.output
    m = json.loads((out / "metrics.json").read_text())
    assert m["relations"]["trans_mean_m"] == pytest.approx(0.0, abs=1e-9)
    assert m["reference"]["components"] == 1 and m["submap_yaw"]["optimised"]["median_deg"] == pytest.approx(0.0)
    assert m["loops"]["precision"] == 1.0 and m["loops"]["true_accepted"] == 1
    # a line never revisits a place: no overlapping pair, recall undefined (null in JSON)
    assert m["loops"]["overlapping_pairs"] == 0 and m["loops"]["recall"] is None


@pytest.mark.parametrize("args, needle", [
    ([], "evaluate needs --truth RECORDING or --relations FILE"),
    (["--relations", "{bad}"], "line 1 of {bad}: a relation needs 8 columns"),
    (["--relations", "{missing}"], "relation file {missing} does not exist"),
    (["--truth", "{bad}", "--log", "{bad}"], "--log is used with --relations only"),
])
def test_cli_evaluate_bad_input_one_line_exit_2(tmp_path, args, needle):
    from typer.testing import CliRunner
    from sonarslam.cli import app
    out = _output_folder(tmp_path, T_EST, P_EST)
    bad, missing = tmp_path / "bad.relations", tmp_path / "nope.relations"
    bad.write_text("1 2 3\n")
    fill = {"bad": str(bad), "missing": str(missing)}
    r = CliRunner().invoke(app, ["evaluate", str(out)] + [a.format(**fill) for a in args])
    assert r.exit_code == 2
    text = " ".join(r.output.split())
    assert needle.format(**fill) in text and "Traceback" not in r.output
    assert not (out / "metrics.json").exists()


def test_cli_evaluate_truth_and_relations_together(tmp_path, small_recording):
    import json
    from typer.testing import CliRunner
    from sonarslam.cli import app
    from sonarslam.pipeline.mcap_io import write_recording
    from sonarslam.factors.se2 import between
    rec = small_recording
    write_recording(rec, tmp_path / "run.mcap")
    out = _output_folder(tmp_path, rec.odom_t, rec.odom_pose)
    k = np.arange(0, len(rec.truth_t) - 20, 20)
    z = between(rec.truth_pose[k], rec.truth_pose[k + 20])
    rel = tmp_path / "truth.relations"
    rows = np.c_[rec.truth_t[k], rec.truth_t[k + 20], z[:, :2], np.zeros((len(k), 3)), z[:, 2]]
    rel.write_text("".join(" ".join(repr(float(v)) for v in row) + "\n" for row in rows))
    r = CliRunner().invoke(app, ["evaluate", str(out), "--truth", str(tmp_path / "run.mcap"),
                                 "--relations", str(rel)])
    assert r.exit_code == 0, r.output
    m = json.loads((out / "metrics.json").read_text())
    # odometry = truth + a constant offset (conftest): ATE about 0 after alignment, relation error about 0
    assert m["ate_rmse_m"] < 1e-3 and m["relations"]["trans_mean_m"] < 1e-3 and m["relations"]["n"] == len(k)
    assert "reference" not in m            # no anchors in the summary and no --log: no reference solved
    # --log: the reference is solved with the log's odometry (one component here: nothing to bridge)
    r = CliRunner().invoke(app, ["evaluate", str(out), "--relations", str(rel), "--log", str(tmp_path / "run.mcap")])
    assert r.exit_code == 0, r.output
    m = json.loads((out / "metrics.json").read_text())
    assert "ate_rmse_m" not in m and m["reference"]["components"] == 1 and m["reference"]["bridges"] == 0
    assert m["reference"]["self_relation_error"]["trans_mean_m"] < 1e-6


def test_cli_evaluate_broken_summary_contract_exit_2(tmp_path):
    from typer.testing import CliRunner
    from sonarslam.cli import app
    t = np.arange(0.0, 10.01, 0.5)
    poses = np.c_[0.2 * t, np.zeros_like(t), np.zeros_like(t)]
    rel = tmp_path / "line.relations"
    rel.write_text("".join(f"{float(t[k])!r} {float(t[k + 1])!r} 0.1 0 0 0 0 0\n" for k in range(len(t) - 1)))
    loops = [{"i": 0, "j": 1, "t_i": 0.0, "t_j": 5.0, "measured": [1.0, 0.0, 0.0], "accepted": True}]  # no weight
    out = _output_folder(tmp_path, t, poses, {"anchor_t": [0.0, 5.0], "anchor_poses": [[0, 0, 0], [1, 0, 0]],
                                              "loops": loops})
    r = CliRunner().invoke(app, ["evaluate", str(out), "--relations", str(rel)])
    assert r.exit_code == 2 and "Traceback" not in r.output
    assert "summary.json: backend_details.loops[0] has no weight" in " ".join(r.output.split())
    (out / "summary.json").write_text("{not json")
    r = CliRunner().invoke(app, ["evaluate", str(out), "--relations", str(rel)])
    assert r.exit_code == 2 and "summary.json: not valid JSON" in " ".join(r.output.split())
    r = CliRunner().invoke(app, ["evaluate", str(tmp_path / "nope"), "--relations", str(rel)])
    assert r.exit_code == 2 and "not a folder" in r.output


def test_cli_evaluate_places_the_reference_by_the_log_summary_json_names(tmp_path, small_recording):
    """Without --log, loops are scored against the reference placed by the odometry of the recording
    summary.json names (input.source), exactly as with --log; a source that no longer reads is reported
    and the reference falls back to straight lines between relation stamps."""
    import dataclasses
    import json
    from typer.testing import CliRunner
    from sonarslam.cli import app
    from sonarslam.pipeline.mcap_io import write_recording
    from sonarslam.factors.se2 import between
    # the small recording driven along a weaving course (odometry = truth + a constant offset)
    t = small_recording.odom_t
    yaw = 0.8 * np.sin(1.3 * (t - t[0]))
    xy = np.cumsum(0.3 * 0.05 * np.c_[np.cos(yaw), np.sin(yaw)], axis=0)
    odom = np.c_[xy, yaw]
    rec = dataclasses.replace(small_recording, odom_pose=odom, truth_pose=odom + np.array([0.5, -0.2, 0.0]))
    write_recording(rec, tmp_path / "run.mcap")
    k = np.arange(0, len(rec.truth_t) - 40, 40)
    rel = tmp_path / "truth.relations"
    z = between(rec.truth_pose[k], rec.truth_pose[k + 40])
    rows = np.c_[rec.truth_t[k], rec.truth_t[k + 40], z[:, :2], np.zeros((len(k), 3)), z[:, 2]]
    rel.write_text("".join(" ".join(repr(float(v)) for v in row) + "\n" for row in rows))
    # anchors between the relation stamps (every 40th sample), one loop that the truth agrees with
    a = np.array([5, 25, 65, 105])
    at = rec.truth_t[a]
    ap = np.array([rec.truth_pose[q] for q in a])
    loops = [{"i": 0, "j": 3, "t_i": float(at[0]), "t_j": float(at[3]),
              "measured": between(ap[0], ap[3]).tolist(), "accepted": True, "weight": 1.0}]
    details = {"anchor_t": at.tolist(), "anchor_poses": ap.tolist(), "loops": loops}
    out = _output_folder(tmp_path, rec.odom_t, rec.odom_pose, details)
    summary = json.loads((out / "summary.json").read_text())
    summary["input"] = {"source": str(tmp_path / "run.mcap")}
    (out / "summary.json").write_text(json.dumps(summary))
    runner = CliRunner()
    r = runner.invoke(app, ["evaluate", str(out), "--relations", str(rel)])
    assert r.exit_code == 0, r.output
    by_summary = json.loads((out / "metrics.json").read_text())
    assert by_summary["reference"]["odometry"] == {"log": str(tmp_path / "run.mcap"),
                                                   "from": "summary.json input.source"}
    assert "the odometry of run.mcap" in " ".join(r.output.split())
    r = runner.invoke(app, ["evaluate", str(out), "--relations", str(rel), "--log", str(tmp_path / "run.mcap")])
    assert r.exit_code == 0, r.output
    by_flag = json.loads((out / "metrics.json").read_text())
    assert by_flag["reference"]["odometry"]["from"] == "--log"
    assert by_flag["loops"] == by_summary["loops"] and by_flag["submap_yaw"] == by_summary["submap_yaw"]
    summary["input"]["source"] = str(tmp_path / "moved.mcap")
    (out / "summary.json").write_text(json.dumps(summary))
    r = runner.invoke(app, ["evaluate", str(out), "--relations", str(rel)])
    assert r.exit_code == 0, r.output
    m = json.loads((out / "metrics.json").read_text())
    assert m["reference"]["odometry"]["log"] is None and "moved.mcap" in m["reference"]["odometry"]["error"]
    assert "straight" in r.output and "unreadable" in r.output
    # through the odometry the reference agrees with the loop (odometry = truth + an offset here); along
    # straight lines between relation stamps it does not, on this curving course
    e_odo, e_line = (x["loops"]["per_loop"][0] for x in (by_summary, m))
    assert e_odo["error_xy_m"] < 1e-6 and e_odo["error_yaw_deg"] < 1e-4
    assert e_line["error_xy_m"] > 100 * e_odo["error_xy_m"] + 1e-3
    # an explicit --log that does not read is an error, as before
    r = runner.invoke(app, ["evaluate", str(out), "--relations", str(rel), "--log", str(tmp_path / "moved.mcap")])
    assert r.exit_code == 2 and "moved.mcap" in " ".join(r.output.split())
