"""evaluation.scoring: the one scoring path of `sonarslam evaluate` and the suite runner; the datasets root."""
import dataclasses

import numpy as np
import pytest

from sonarslam.evaluation.datasets import default_datasets_root
from sonarslam.evaluation.evaluate import evaluate_arrays
from sonarslam.evaluation.metrics import MetricsError
from sonarslam.evaluation.scoring import POSITION_ERROR_KIND, MapEstimate, score_result
from sonarslam.evaluation.suite_schema import suite_from_dict
from sonarslam.pipeline.config import Config
from sonarslam.factors.se2 import compose
from sonarslam.pipeline.run import map_recording


def _moved(poses: np.ndarray) -> np.ndarray:
    """The poses moved by one rigid SE(2) transform (what the alignment undoes)."""
    return compose(np.array([2.0, -1.0, 0.3]), poses)


def test_rigidly_moved_truth_scores_zero_and_both_forms_agree(small_recording):
    rec = small_recording
    est = _moved(rec.truth_pose)
    sc = score_result(rec, rec.truth_t, est)
    flat = sc.flat()
    # SE(2) alignment removes the transform: every error is zero up to rounding.
    assert flat["ate_rmse_m"] < 1e-9 and flat["ate_max_m"] < 1e-9
    assert sc.err_kind == POSITION_ERROR_KIND and np.all(sc.err_dist[1] < 1e-9)
    # err_dist's distance is the reference's path: 0.1 m/s for 9.95 s
    assert sc.err_dist[0][0] == 0.0 and sc.err_dist[0][-1] == pytest.approx(0.995)
    nested = evaluate_arrays(rec, rec.truth_t, est)
    assert nested["ate_rmse_m"] == flat["ate_rmse_m"]
    assert nested["rpe_1m"]["trans_rmse_m"] == pytest.approx(flat["rpe_1m_trans_m"], nan_ok=True)


def test_map_scores_are_the_same_in_both_forms(small_recording):
    rec = small_recording
    cfg = Config(backend="odometry")
    res = map_recording(rec, cfg)
    g = res.grid
    occ = g.thresholded(cfg.grid.occupied_prob, cfg.grid.free_prob)
    est = MapEstimate(occ, g.offset, cfg.grid.cell_size_m, g.probability())
    flat = score_result(rec, res.t, res.poses, est).flat()        # raster from the recording's world
    nested = evaluate_arrays(rec, res.t, res.poses, occ, g.offset, cfg.grid.cell_size_m, g.probability())
    assert flat["map_f1"] == nested["f1"] == nested["map"]["f1"]
    assert flat["map_precision"] == nested["map"]["precision"]
    assert flat["map_coverage"] == nested["map"]["coverage"]
    assert 0.0 <= flat["map_f1"] <= 1.0


def test_a_part_that_cannot_be_scored_is_a_note_or_raises_when_strict(small_recording):
    # ground truth an hour after the estimate: no estimate stamp inside its span
    rec = dataclasses.replace(small_recording, truth_t=small_recording.truth_t + 3600.0)
    sc = score_result(rec, rec.odom_t, rec.odom_pose)
    assert sc.ate is None and "ate_rmse_m" not in sc.flat()
    assert len(sc.notes) == 1 and sc.notes[0].startswith("trajectory metrics: ate: only 0 estimate stamps")
    with pytest.raises(MetricsError, match="only 0 estimate stamps"):
        score_result(rec, rec.odom_t, rec.odom_pose, strict=True)


def test_no_reference_no_scores(small_recording):
    rec = dataclasses.replace(small_recording, truth_t=None, truth_pose=None, metadata={})
    sc = score_result(rec, rec.odom_t, rec.odom_pose, MapEstimate(np.zeros((2, 2), np.int8), (0, 0), 0.05))
    assert sc.flat() == {} and sc.notes == [] and sc.err_dist is None


SIM_SUITE = {"backends": ["odometry"], "datasets_root": "from-the-suite",
             "logs": [{"sim": {"scenario": "loop", "seed": 0}}]}


def test_datasets_root_precedence(tmp_path, monkeypatch):
    monkeypatch.setenv("SONARSLAM_DATASETS", str(tmp_path / "env"))
    assert default_datasets_root() == tmp_path / "env"
    assert default_datasets_root(tmp_path / "given") == tmp_path / "given"
    # a suite: the argument, else the environment, else its own key (relative to its folder)
    assert suite_from_dict(SIM_SUITE, "s", tmp_path, tmp_path / "given").datasets_root == tmp_path / "given"
    assert suite_from_dict(SIM_SUITE, "s", tmp_path).datasets_root == tmp_path / "env"
    monkeypatch.setenv("SONARSLAM_DATASETS", "")          # empty = unset
    assert suite_from_dict(SIM_SUITE, "s", tmp_path).datasets_root == (tmp_path / "from-the-suite").resolve()
    monkeypatch.delenv("SONARSLAM_DATASETS")
    assert default_datasets_root().parts[-2:] == ("shared", "datasets")     # the lab machine's layout
