"""Every log in the datasets root ($SONARSLAM_DATASETS) loads through `sonarslam inspect` and maps through the library as it
is (no hand conversion, default reader options); skipped where the datasets are absent."""
import numpy as np
import pytest

from conftest import DATASETS, dataset_path
from sonarslam.pipeline.config import Config
from sonarslam.pipeline.inspect_log import inspect_log
from sonarslam.pipeline.readers import load_recording
from sonarslam.pipeline.run import map_recording


def _logs():
    if not DATASETS.exists():
        return []
    out = []
    for name in ("intel", "aces", "fr079"):
        out += [f"freiburg/{name}/{name}.orig.bag", f"freiburg/{name}/{name}.recon.clf.gz"]
    out += ["sonar_udacity_pioneer8/measurement.txt"]
    out += [f"sparse_tof_crazyflie/{n}" for n in ("rice.log", "rice.csv", "olsson-demo.log", "olsson-demo.csv")]
    out += sorted(str(p.relative_to(DATASETS)) for p in (DATASETS / "ultrasonic_hobby_bigwheelbot").glob("*/*.txt"))
    out += sorted(str(p.relative_to(DATASETS)) for p in (DATASETS / "radish_gmapping_corrected").glob("*.log.gz"))
    return out


@pytest.mark.dataset
@pytest.mark.parametrize("rel", _logs() or ["(datasets absent)"])
def test_dataset_loads_and_maps(rel):
    p = dataset_path(*rel.split("/"))
    d = inspect_log(p)
    assert "error" not in d.get("recording", {}), d
    assert d["refused"] is None, d["refused"]          # inspect would exit 0: map takes it
    rec = load_recording(p)
    assert rec.n_readings > 0 and len(rec.odom_t) > 1
    t0 = max(rec.odom_t[0], rec.range_t[0] - 1.0)   # some logs drive a while before the first scan
    part = rec.time_slice(t0, t0 + 120.0)   # two minutes of each log keeps the sweep short
    res = map_recording(part, Config(backend="odometry"))
    assert res.counts["used"] > 0 and res.grid.known().any()
    assert np.all(np.isfinite(res.poses))
