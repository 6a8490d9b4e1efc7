"""Shared fixtures: small hand-made recordings, dataset location."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sonarslam.evaluation.datasets import default_datasets_root
from sonarslam.pipeline.recording import Recording
from sonarslam.pipeline.rings import ring_from_name

REPO = Path(__file__).resolve().parents[1]
DATASETS = default_datasets_root()


def dataset_path(*parts: str) -> Path:
    """A path inside the datasets root ($SONARSLAM_DATASETS, see evaluation.datasets); skips the test if it
    is absent."""
    p = DATASETS.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"dataset {p} is absent (set SONARSLAM_DATASETS to the datasets folder)")
    return p


@pytest.fixture
def small_recording() -> Recording:
    """A 10 s straight drive at 0.1 m/s with the 5-sonar thesis ring firing in sequence at 20 Hz."""
    ring = ring_from_name("thesis-ez0-5")
    t = np.arange(0.0, 10.0, 0.05) + 1000.0
    odom = np.c_[0.1 * (t - t[0]), np.zeros_like(t), np.full_like(t, 0.02)]
    rt = np.repeat(t, 5) + np.tile(np.arange(5) * 0.01, len(t))
    rs = np.tile(np.arange(5), len(t))
    rm = np.random.default_rng(1).uniform(0.2, 3.0, len(rt))
    rm[::11] = np.nan
    truth = odom + np.array([0.001, -0.002, 0.0])
    return Recording(t, odom, rt, rs, rm, ring, t.copy(), truth,
                     metadata={"source": "test", "world": {"segments": [[0.0, 1.0, 5.0, 1.0]]}},
                     rejected={"range_too_close": 3})
