"""Bad input never crashes (issue 17): the six crash signatures found by mutating real files, each rebuilt
here with the project's writers or as minimal bytes, now give exit 2, one line naming the file and no
output through the real CLI; config and ring values are strict; a map beyond grid.max_cells is refused."""
import json

import numpy as np
import pytest
from typer.testing import CliRunner

import bad_inputs as B
from sonarslam.cli import app

runner = CliRunner()


def _one_error_line(r, *words):
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output and "Aborted" not in r.output, r.output
    err = [ln for ln in lines if ln.startswith("error:")]
    assert len(err) == 1, r.output
    for w in words:
        assert w in err[0], err[0]
    return err[0]


SIGNATURES = [
    # (builder, words in the error line)
    (B.corrupt_gzip_carmen, ["run.clf.gz", "zlib.error", "invalid block type"]),
    (B.truncated_gzip_player, ["run.log.gz", "EOFError"]),
    (B.corrupt_zstd_mcap, ["zstd.mcap", "ZstdError"]),
    (B.short_mcap, ["short.mcap", "truncated or corrupt"]),
    (B.forged_length_mcap, ["forged.mcap", "needs 4611686018427387904 bytes but only"]),
    # Found by the fuzz harness: a segfault inside scipy.io.loadmat, now refused before scipy reads it.
    (B.mat_with_type0_element, ["type0.mat", "unknown MAT data type 0"]),
    (B.mat_with_sparse_flags, ["sparse.mat", "variable saved_pose is a sparse array"]),
    (B.carmen_zero_beam_laser, ["line 2 of zero.clf", "ROBOTLASER1 has 0 beams"]),
    (B.carmen_bad_param, ["param.clf", "PARAM robot_frontlaser_offset = '0.0x4' must be a finite number"]),
    (B.columns_description_without_key, ["log.txt.columns.yaml", "lacks key 'range_column'"]),
]


@pytest.mark.parametrize("build, words", SIGNATURES, ids=[b.__name__ for b, _ in SIGNATURES])
def test_damaged_file_map_exits_2_one_line_no_output(tmp_path, build, words):
    p = build(tmp_path)
    out = tmp_path / "out"
    r = runner.invoke(app, ["map", str(p), "-o", str(out), "--backend", "odometry"])
    _one_error_line(r, *words)
    assert not out.exists()


@pytest.mark.parametrize("build, words", SIGNATURES, ids=[b.__name__ for b, _ in SIGNATURES])
def test_damaged_file_inspect_exits_2(tmp_path, build, words):
    p = build(tmp_path)
    r = runner.invoke(app, ["inspect", str(p)])
    _one_error_line(r, p.name)


def test_short_mcap_was_a_struct_error(tmp_path):
    # The footer points at a MessageIndex whose array runs past the end of the file: the mcap reader's
    # read8 raised struct.error; now the size-checked file refuses the read first.
    from sonarslam.pipeline.formats import FormatError
    from sonarslam.pipeline.readers import load_recording
    with pytest.raises(FormatError, match=r"short\.mcap: .*needs 8 bytes but only 5 are left"):
        load_recording(B.short_mcap(tmp_path))


def test_forged_header_length_is_refused(tmp_path):
    from sonarslam.pipeline.readers import load_recording
    from sonarslam.pipeline.recording import RecordingError
    with pytest.raises(RecordingError, match=r"forged_header\.mcap: .*length 4611686018427387904 .*exceeds"):
        load_recording(B.forged_header_length_mcap(tmp_path))


@pytest.mark.parametrize("value, got", [(".inf", "inf"), ("1e999", "'1e999'"), ("1.0e+999", "inf"),
                                        ("true", "True")])
def test_ring_value_not_an_int_exits_2(tmp_path, value, got):
    ring = B.ring_with_inf(tmp_path, value)
    rec = B.recording_mcap(tmp_path)
    out = tmp_path / "out"
    r = runner.invoke(app, ["map", str(rec), "-o", str(out), "--ring", str(ring), "--backend", "odometry"])
    _one_error_line(r, "ring.yaml", "sensors[0].radiation_type", f"(got {got})")
    assert not out.exists()


@pytest.mark.parametrize("text, words", [
    ("grid: {cell_size_m: true}\n", ["grid.cell_size_m", "valid number", "(got True)"]),
    ("grid: {cell_size_m: .inf}\n", ["grid.cell_size_m", "finite number"]),
    ("grid: {cell_size_m: 1.0e+999}\n", ["grid.cell_size_m", "finite number"]),
    ("grid: {cell_size_m: '0.05'}\n", ["grid.cell_size_m", "valid number", "(got '0.05')"]),
    ("thesis: {maturity_readings: 2.5}\n", ["thesis.maturity_readings", "valid integer", "(got 2.5)"]),
    ("thesis: {maturity_readings: true}\n", ["thesis.maturity_readings", "valid integer"]),
    ("thesis: {search_yaw_rad: 7.0}\n", ["thesis.search_yaw_rad", "less than or equal to 3.14"]),
    ("sonar_model: {beam_half_angle_rad: .nan}\n", ["sonar_model.beam_half_angle_rad", "finite number"]),
    ("grid: {max_cells: 1.5}\n", ["grid.max_cells", "valid integer"]),
    ("grid: {cell_size_m: [0.05\n", ["bad.yaml is not valid YAML: line 2, column 1"]),
    ("grid: {colour: 1}\n", ["grid.colour", "unknown key"]),
])
def test_strict_config_values_exit_2(tmp_path, text, words):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(text)
    r = runner.invoke(app, ["config", "dump", "--config", str(cfg)])
    _one_error_line(r, *words)


def test_yaml_error_is_one_line(tmp_path):
    from sonarslam.pipeline.config import ConfigError, load_config
    cfg = tmp_path / "c.yaml"
    cfg.write_text("grid:\n  cell_size_m: 0.05\n   free_prob: 0.2\n")
    with pytest.raises(ConfigError) as e:
        load_config(cfg)
    assert "\n" not in str(e.value) and "line 3, column" in str(e.value)


def test_strict_model_is_the_base_of_every_section():
    from sonarslam.gridmap.config import GridConfig, SonarModelConfig, StrictModel
    from sonarslam.pipeline.backends.thesis_config import ThesisConfig
    from sonarslam.pipeline.config import Config
    from sonarslam.pipeline.rings import RingSpec, SensorSpec
    for m in (GridConfig, SonarModelConfig, ThesisConfig, Config, RingSpec, SensorSpec):
        assert issubclass(m, StrictModel), m


def test_strict_model_rules():
    from typing import Optional
    from pydantic import Field, ValidationError
    from sonarslam.gridmap.config import StrictModel

    class Section(StrictModel):
        a_m: float = 1.0
        n: int = 1
        pair_m: tuple[float, float] = (0.0, 1.0)
        wide_m: Optional[float] = Field(None, allow_inf_nan=True)
    assert Section.model_validate({"a_m": 2, "pair_m": [1, 2], "wide_m": float("inf")}).pair_m == (1.0, 2.0)
    for bad in ({"a_m": True}, {"a_m": float("nan")}, {"n": 2.0}, {"n": False}, {"pair_m": [1, True]},
                {"other": 1}):
        with pytest.raises(ValidationError):
            Section.model_validate(bad)


def _far_recording(tmp_path):
    from sonarslam.pipeline.mcap_io import write_recording
    rec = B.small_sonar_recording()
    rec.odom_pose[-1, 0] = 5.0e5          # one pose 500 km away: a dense grid of 1.4e7 x 100 cells
    p = tmp_path / "far.mcap"
    write_recording(rec, p)
    return p


def test_map_beyond_max_cells_refused_before_any_backend(tmp_path):
    p = _far_recording(tmp_path)
    out = tmp_path / "out"
    r = runner.invoke(app, ["map", str(p), "-o", str(out), "--backend", "odometry"])
    _one_error_line(r, "far.mcap", "more than grid.max_cells = 100000000")
    assert not out.exists()
    r = runner.invoke(app, ["inspect", str(p)])
    assert "odometry:" in r.output                      # inspect still shows what it read
    _one_error_line(r, "grid.max_cells")
    # A config with room for it (a coarse grid, a high limit) lets inspect pass.
    cfg = tmp_path / "big.yaml"
    cfg.write_text("grid: {cell_size_m: 1.0, max_cells: 1000000000}\n")
    r = runner.invoke(app, ["inspect", str(p), "--config", str(cfg)])
    assert r.exit_code == 0, r.output


def test_inspect_of_a_readable_file_exits_0(tmp_path):
    r = runner.invoke(app, ["inspect", str(B.recording_mcap(tmp_path)), "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["refused"] is None


def test_reader_option_that_is_not_yaml(tmp_path):
    r = runner.invoke(app, ["inspect", str(B.recording_mcap(tmp_path)), "--reader-option", "k=[1"])
    _one_error_line(r, "--reader-option", "not a YAML scalar")


def test_scan_topic_without_beams(tmp_path):
    from builders import ros1_scan_bag
    p = ros1_scan_bag(tmp_path / "nobeams.bag", scan_t=[10.0, 10.1], odom_t=[10.0, 10.05, 10.1], beams=[0, 0])
    r = runner.invoke(app, ["map", str(p), "-o", str(tmp_path / "out")])
    _one_error_line(r, "nobeams.bag", "every message on /scan has 0 beams")


@pytest.mark.parametrize("value, words", [(".inf", "finite number"), ("true", "valid number"),
                                          ("-1.0", "greater than 0")])
def test_suite_values_strict(tmp_path, value, words):
    from sonarslam.evaluation.suite_schema import SuiteError, load_suite
    p = tmp_path / "s.yaml"
    p.write_text(f"backends: [odometry]\nlogs:\n  - sim: {{scenario: loop, seed: 0, duration_scale: {value}}}\n")
    with pytest.raises(SuiteError, match=rf"key logs\[0\]\.sim\.duration_scale: .*{words}"):
        load_suite(p)
