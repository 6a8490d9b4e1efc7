"""The ICP front-ends are the optional extra ``sonarslam[icp]``: chosen without it, a run stops at once
with one line naming the extra (exit 2 at the command line), and nothing else needs it."""
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

import sonarslam
from sonarslam.cli import app
from sonarslam.errors import MissingExtraError


@pytest.fixture
def without_icp_extra(monkeypatch):
    """Make open3d and kiss_icp look absent (as after a plain ``pip install sonarslam``)."""
    import importlib.util
    real = importlib.util.find_spec

    def find_spec(name, *a, **k):
        return None if name.split(".")[0] in ("open3d", "kiss_icp") else real(name, *a, **k)
    monkeypatch.setattr(importlib.util, "find_spec", find_spec)
    for m in ("open3d", "kiss_icp"):
        monkeypatch.setitem(sys.modules, m, None)       # a plain import fails too


def _recording():
    t = np.arange(0.0, 5.0, 0.1)
    return sonarslam.Recording.from_arrays(t, np.c_[0.1 * t, 0 * t, 0 * t], t, np.full((len(t), 5), 1.0),
                                           "thesis-ez0-5")


@pytest.mark.parametrize("front_end", ["icp", "kiss"])
def test_front_end_without_the_extra_is_one_clear_error(without_icp_extra, front_end):
    cfg = sonarslam.Config()
    cfg.graph.matching.front_end = front_end
    with pytest.raises(MissingExtraError, match=r"pip install 'sonarslam\[icp\]'") as e:
        sonarslam.map_recording(_recording(), cfg)
    assert f"graph.matching.front_end: {front_end}" in str(e.value)
    from sonarslam.factors.registration import MatchParams
    from sonarslam.factors.registration_icp import match_icp, match_kiss
    match = match_icp if front_end == "icp" else match_kiss
    pts = np.random.default_rng(0).uniform(-1, 1, (50, 2))
    with pytest.raises(MissingExtraError, match=r"sonarslam\[icp\]"):
        match(pts, pts, np.zeros(3), MatchParams())


def test_cli_exit_2_without_the_extra(without_icp_extra, tmp_path):
    rec = _recording()
    from sonarslam.pipeline.mcap_io import write_recording
    write_recording(rec, tmp_path / "r.mcap")
    (tmp_path / "c.yaml").write_text("graph: {matching: {front_end: icp}}\n")
    r = CliRunner().invoke(app, ["map", str(tmp_path / "r.mcap"), "-c", str(tmp_path / "c.yaml"), "-o",
                                 str(tmp_path / "out")])
    assert r.exit_code == 2, r.output
    assert r.output.strip().count("\n") == 0 and "pip install 'sonarslam[icp]'" in r.output
    assert not (tmp_path / "out").exists()


def test_the_default_run_does_not_import_the_extra():
    code = ("import sys, numpy as np, sonarslam\n"
            "t = np.arange(0.0, 20.0, 0.1)\n"
            "rec = sonarslam.Recording.from_arrays(t, np.c_[0.1 * t, 0 * t, 0 * t], t, np.full((len(t), 5), 1.0), "
            "'thesis-ez0-5')\n"
            "sonarslam.map_recording(rec, sonarslam.Config())\n"
            "print(sorted(m for m in ('open3d', 'kiss_icp') if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
