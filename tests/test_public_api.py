"""``import sonarslam``: the public names, the version, ``Recording.from_arrays`` and the one error base."""
import importlib
import inspect
import subprocess
import sys

import numpy as np
import pytest

import sonarslam
from conftest import REPO
from test_layers import package_modules

THESIS_RING = "thesis-ez0-5"     # 5 sensors


def test_public_names():
    from sonarslam.pipeline import config, readers, recording, run
    assert sonarslam.Recording is recording.Recording and sonarslam.Ring is recording.Ring
    assert sonarslam.Sensor is recording.Sensor and sonarslam.Config is config.Config
    assert sonarslam.load_recording is readers.load_recording
    assert sonarslam.map_recording is run.map_recording and sonarslam.write_outputs is run.write_outputs
    assert issubclass(sonarslam.SonarslamError, ValueError)
    assert set(sonarslam.__all__) <= set(dir(sonarslam))
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        sonarslam.nope


def test_import_is_light_and_gives_the_version():
    code = ("import sys, sonarslam; print(sonarslam.__version__); "
            "print(any(m.startswith(('sonarslam.pipeline', 'gtsam', 'numba')) for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd="/")
    import tomllib
    want = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["version"]
    assert out.stdout.split() == [want, "False"]


def _odometry(n=50, dt=0.1):
    t = np.arange(n) * dt + 100.0
    return t, np.c_[0.1 * (t - t[0]), np.zeros(n), np.zeros(n)]


def test_from_arrays_shared_times():
    t, pose = _odometry()
    rng = np.random.default_rng(0)
    r = rng.uniform(0.3, 3.0, (len(t), 5))
    r[3, 2] = np.nan                                       # no echo
    rec = sonarslam.Recording.from_arrays(t, pose, t, r, THESIS_RING, metadata={"robot": "mine"})
    assert rec.n_readings == 5 * len(t) and rec.ring.name == THESIS_RING
    assert np.all(np.diff(rec.range_t) >= 0)
    # reading order: time, then sensor index; each reading keeps its sensor's value
    np.testing.assert_array_equal(rec.range_sensor[:10], [0, 1, 2, 3, 4] * 2)
    back = np.full((len(t), 5), -1.0)
    back[np.searchsorted(t, rec.range_t), rec.range_sensor] = rec.range_m
    np.testing.assert_array_equal(np.isnan(back), np.isnan(r))
    np.testing.assert_array_equal(back[~np.isnan(r)], r[~np.isnan(r)])
    assert rec.metadata == {"source": "Recording.from_arrays", "robot": "mine"}


def test_from_arrays_per_sensor_streams():
    t, pose = _odometry()
    ring = sonarslam.Ring("two", (sonarslam.Sensor(0.1, 0.0, 0.0, 0.2, 0.1, 4.0),
                                  sonarslam.Sensor(0.0, 0.1, np.pi / 2, 0.2, 0.1, 4.0)))
    t0, t1 = t[::2] + 0.01, t[::5] + 0.03                  # own times and rates, not sorted together
    rec = sonarslam.Recording.from_arrays(t, pose, [t0, t1], [np.full(len(t0), 1.0), np.full(len(t1), 2.0)], ring,
                                          truth_t=t, truth_pose=pose)
    assert rec.n_readings == len(t0) + len(t1)
    assert np.all(np.diff(rec.range_t) >= 0)
    np.testing.assert_array_equal(rec.range_m[rec.range_sensor == 0], 1.0)
    np.testing.assert_array_equal(rec.range_t[rec.range_sensor == 1], t1)
    assert rec.truth_pose.shape == (len(t), 3)


@pytest.mark.parametrize("change, words", [
    (dict(odom_pose=np.zeros((50, 2))), "odom_pose must have shape (N, 3)"),
    (dict(odom_t=np.r_[np.arange(49) * 0.1, 1.0]), "odom_t[49]"),
    (dict(ranges=np.ones((50, 4))), "ranges has shape (50, 4), must be (len(range_t), sensors of the ring) = (50, 5)"),
    (dict(ranges=-np.ones((50, 5))), "negative"),
    (dict(ranges=np.full((50, 5), np.inf)), "use NaN for no echo"),
    (dict(range_t=np.r_[np.nan, np.arange(49.0)]), "non-finite time"),
    (dict(ranges=[np.ones(50)] * 5), "range_t must be a list of one time array per sensor"),
    (dict(range_t=[np.arange(50.0)] * 4, ranges=[np.ones(50)] * 4), "the ring has 5 sensors"),
    (dict(range_t=[np.arange(50.0)] * 5, ranges=[np.ones(49)] * 5), "sensor 0: range_t[0] has shape (50,)"),
    (dict(ring="no-such-ring"), "unknown ring"),
    (dict(ring=42), "ring must be a Ring"),
    (dict(odom_t=["a"] * 50), "odom_t must be numbers"),
])
def test_from_arrays_refuses_bad_input(change, words):
    t, pose = _odometry()
    args = dict(odom_t=t - 100.0, odom_pose=pose, range_t=t - 100.0, ranges=np.ones((50, 5)), ring=THESIS_RING)
    args.update(change)
    with pytest.raises(sonarslam.SonarslamError) as e:
        sonarslam.Recording.from_arrays(**args)
    assert words in str(e.value)
    assert "\n" not in str(e.value)


def test_every_error_class_derives_from_the_base():
    """Every ``...Error`` class the package defines is a SonarslamError (the CLI's exit-2 class)."""
    internal = {"sonarslam.evaluation.isolation.WorkerError"}      # a worker process' failure: a bug report
    seen = []
    for name in package_modules():
        if name.endswith("__main__"):
            continue
        mod = importlib.import_module(name)
        for cname, cls in inspect.getmembers(mod, inspect.isclass):
            if cls.__module__ != name or not issubclass(cls, BaseException) or not cname.endswith("Error"):
                continue
            seen.append(f"{name}.{cname}")
            if f"{name}.{cname}" not in internal:
                assert issubclass(cls, sonarslam.SonarslamError), f"{name}.{cname}"
    assert len(seen) > 20 and "sonarslam.pipeline.formats.FormatError" in seen


def test_os_errors_on_user_paths_name_the_path(tmp_path):
    (tmp_path / "afile").write_text("x")
    bad = tmp_path / "afile" / "inside.yaml"
    with pytest.raises(sonarslam.SonarslamError, match="does not exist"):
        sonarslam.load_recording(bad)
    with pytest.raises(sonarslam.SonarslamError, match="config file"):
        sonarslam.load_config(tmp_path)
    t, pose = _odometry()
    rec = sonarslam.Recording.from_arrays(t, pose, t, np.full((50, 5), 1.0), THESIS_RING)
    cfg = sonarslam.Config(backend="odometry")
    result = sonarslam.map_recording(rec, cfg)
    with pytest.raises(sonarslam.SonarslamError, match=f"output folder {tmp_path / 'afile' / 'out'}"):
        sonarslam.write_outputs(tmp_path / "afile" / "out", rec, result, cfg)


def test_a_recording_with_nothing_to_map_is_bad_input(tmp_path):
    t, pose = _odometry()
    rec = sonarslam.Recording.from_arrays(t, pose, t, np.full((50, 5), np.nan), THESIS_RING)
    cfg = sonarslam.Config(backend="odometry")
    with pytest.raises(sonarslam.SonarslamError, match=r"no reading was mapped \(of 250; rejected \{'no_echo': 250\}\)"):
        sonarslam.write_outputs(tmp_path / "out", rec, sonarslam.map_recording(rec, cfg), cfg)
    assert not (tmp_path / "out").exists()


def test_se2_maths_live_in_core_only():
    """compose / between / ... are defined once, in factors.se2; recording.py does not hand them on."""
    from sonarslam.factors import se2
    from sonarslam.pipeline import recording
    for name in se2.__all__:
        assert not hasattr(recording, name), name
