"""The odometry's time offset estimated from the readings (pipeline/backends/graph/time_offset.py), on a
synthetic room whose readings are ray-cast from the true path at their own stamps."""
from __future__ import annotations

import numpy as np
import pytest

from sonarslam.pipeline.backends.graph.config import GraphConfig
from sonarslam.pipeline.backends.graph.time_offset import align_odometry_time, estimate_time_offset
from sonarslam.pipeline.recording import Recording
from sonarslam.pipeline.rings import ring_from_name
from sonarslam.factors.se2 import compose

HALF_M = 2.5                      # a 5 m x 5 m room, and a 0.6 m pillar off its centre
PILLAR = (0.9, -0.7, 0.3)         # centre x, y, half-size [m]


def _ray(px: np.ndarray, py: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Distance along each ray (origin (px, py), heading a) to the walls and the pillar's faces."""
    c, s = np.cos(a), np.sin(a)
    best = np.full(len(a), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for lo, hi, cx, cy in ((-HALF_M, HALF_M, 0.0, 0.0),
                               (PILLAR[0] - PILLAR[2], PILLAR[0] + PILLAR[2], PILLAR[0], PILLAR[1])):
            h = (hi - lo) / 2
            for axis, d in ((0, c), (1, s)):
                for side in (cx - h, cx + h) if axis == 0 else (cy - h, cy + h):
                    o = px if axis == 0 else py
                    t = (side - o) / d
                    other = (py + t * s) if axis == 0 else (px + t * c)
                    oc = cy if axis == 0 else cx
                    hit = (t > 1e-6) & (np.abs(other - oc) <= h)
                    best = np.where(hit & (t < best), t, best)
    return best


def weaving_room(odom_lag_s: float, seed: int = 0, duration_s: float = 120.0) -> Recording:
    """A robot weaving through the room (0.15 m/s, turning at up to 0.75 rad/s), eight sonars read at
    10 Hz at their own true poses; the odometry is the true path with its stamps moved by ``-odom_lag_s``
    (stamped that much early against the readings)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 0.02)
    w = 0.25 + 0.5 * np.sin(2 * np.pi * t / 7.0)
    yaw = np.cumsum(w) * 0.02
    x = -0.3 + np.cumsum(0.15 * np.cos(yaw)) * 0.02
    y = 0.6 + np.cumsum(0.15 * np.sin(yaw)) * 0.02
    truth = np.c_[x, y, yaw]
    assert np.all(np.abs(truth[:, :2]) < HALF_M - 0.3)
    ring = ring_from_name("pioneer-front8")
    rt = np.arange(0.1, duration_s - 0.5, 0.1)
    pose_r = np.c_[np.interp(rt, t, x), np.interp(rt, t, y), np.interp(rt, t, yaw)]
    ranges = np.empty((len(rt), len(ring)))
    for i, sp in enumerate(ring.poses()):
        p = compose(pose_r, sp)
        d = _ray(p[:, 0], p[:, 1], p[:, 2]) + rng.normal(0.0, 0.01, len(rt))
        ranges[:, i] = np.where(d < ring.max_ranges()[i], d, np.nan)
    return Recording.from_arrays(t - odom_lag_s, truth, rt, ranges, ring, truth_t=t, truth_pose=truth)


@pytest.mark.parametrize("lag_s", [0.12, -0.08])
def test_a_known_lag_is_recovered_and_applied(lag_s):
    rec = weaving_room(lag_s)
    est = estimate_time_offset(rec)
    assert est["applied"] and est["t"] < -3.0
    assert est["offset_s"] == pytest.approx(lag_s, abs=0.021)
    cfg = GraphConfig().odometry
    aligned, info = align_odometry_time(rec, cfg)
    assert info == est
    np.testing.assert_allclose(aligned.odom_t, rec.odom_t + est["offset_s"])
    np.testing.assert_array_equal(aligned.range_t, rec.range_t)


def test_no_lag_leaves_the_recording_alone():
    rec = weaving_room(0.0)
    est = estimate_time_offset(rec)
    assert abs(est["offset_s"]) <= 0.011
    aligned, info = align_odometry_time(rec, GraphConfig().odometry)
    if not info["applied"]:
        assert aligned is rec


def test_too_little_turning_is_not_estimated():
    rec = weaving_room(0.1, duration_s=60.0)      # about 7 turning windows of 8 s
    est = estimate_time_offset(rec)
    assert not est["applied"] and "turning windows" in est["reason"]
    assert align_odometry_time(rec, GraphConfig().odometry)[0] is rec


def test_a_given_offset_is_applied_as_given_and_a_bad_one_refused():
    rec = weaving_room(0.0, duration_s=20.0)
    cfg = GraphConfig.model_validate({"odometry": {"time_offset_s": 0.05}}).odometry
    aligned, info = align_odometry_time(rec, cfg)
    assert info == {"offset_s": 0.05, "applied": True, "given": True}
    np.testing.assert_allclose(aligned.odom_t, rec.odom_t + 0.05)
    with pytest.raises(ValueError, match="time_offset_s"):
        GraphConfig.model_validate({"odometry": {"time_offset_s": "sometimes"}})


def test_the_online_mode_does_not_estimate():
    # the estimate needs the whole log: online (and live, pipeline/live/mapper.live_config) auto is no offset
    rec = weaving_room(0.12)
    aligned, info = align_odometry_time(rec, GraphConfig().odometry, online=True)
    assert aligned is rec and not info["applied"] and "online" in info["reason"]
