"""The thesis back-end (continuous localisation), the odometry back-end and the back-end registry."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sonarslam.pipeline.backends import BACKENDS, UnknownBackendError, get_backend
from sonarslam.pipeline.backends import thesis as th
from sonarslam.pipeline.backends.thesis_config import ThesisConfig
from sonarslam.pipeline.config import Config
from sonarslam.pipeline.render import render_grid
from sonarslam.pipeline.recording import Recording
from sonarslam.factors.se2 import compose
from sonarslam.pipeline.rings import ring_from_name

C = 0.035


# --- a synthetic recording, built by hand: walls as segments, ranges by ray casting -----------------
def ray_cast(origins: np.ndarray, dirs: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """Distance along each ray to the first segment it hits (inf if none)."""
    p, d = origins[:, None, :], dirs[:, None, :]
    a, e = segs[None, :, 0:2], segs[None, :, 2:4] - segs[None, :, 0:2]
    den = d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]
    ap = a - p
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ap[..., 0] * e[..., 1] - ap[..., 1] * e[..., 0]) / den
        u = (ap[..., 0] * d[..., 1] - ap[..., 1] * d[..., 0]) / den
    hit = (np.abs(den) > 1e-12) & (t > 1e-9) & (u >= 0) & (u <= 1)
    return np.where(hit, t, np.inf).min(axis=1)


# A 5 m x 4 m room with a box and a wall stub (corners constrain x, y and heading).
ROOM = np.array([(0, 0, 5, 0), (5, 0, 5, 4), (5, 4, 0, 4), (0, 4, 0, 0),
                 (2.0, 1.6, 2.6, 1.6), (2.6, 1.6, 2.6, 2.0), (2.6, 2.0, 2.0, 2.0), (2.0, 2.0, 2.0, 1.6),
                 (3.8, 4.0, 3.8, 3.2)], dtype=float)


def spinning_recording(step, turns: float = 2.0, rate=math.radians(15.0), hz: float = 10.0):
    """The robot turns in place at (2.5, 1.1); odometry = truth for the first half, then truth with a step
    error ``step`` = (dx, dy, dyaw) composed on the left (a world-frame jump). Pioneer front ring; the
    range of each sonar is the nearest echo over 7 rays across its cone."""
    ring = ring_from_name("pioneer-front8")
    n = int(turns * 2 * math.pi / rate * hz)
    t = np.arange(n) / hz
    truth = np.column_stack([np.full(n, 2.5), np.full(n, 1.1), (rate * t + math.pi) % (2 * math.pi) - math.pi])
    odo = truth.copy()
    k = n // 2
    odo[k:] = compose(np.asarray(step, dtype=float)[None], truth[k:])
    s = len(ring)
    sp = compose(np.repeat(truth, s, axis=0), np.tile(ring.poses(), (n, 1)))
    rng = np.full(len(sp), np.inf)
    for o in np.linspace(-ring.sensors[0].beam_half_angle_rad, ring.sensors[0].beam_half_angle_rad, 7):
        a = sp[:, 2] + o
        rng = np.minimum(rng, ray_cast(sp[:, :2], np.stack([np.cos(a), np.sin(a)], axis=1), ROOM))
    rng[rng > ring.sensors[0].max_range_m] = np.nan
    rec = Recording(t, odo, np.repeat(t, s), np.tile(np.arange(s), n), rng, ring, t, truth)
    return rec, k


# --- pose generator ----------------------------------------------------------------------------------
def test_pose_generator_has_63_distinct_candidates_on_the_thesis_lattice():
    cand = th.pose_candidates(ThesisConfig(), C)
    assert cand.shape == (63, 3)
    assert len({tuple(np.round(c, 12)) for c in cand}) == 63
    expect = {(round(dx * C, 12), round(dy * C, 12), round(math.radians(a), 12))
              for dx in (-1, 0, 1) for dy in (-1, 0, 1) for a in (-3, -2, -1, 0, 1, 2, 3)}
    assert {tuple(np.round(c, 12)) for c in cand} == expect
    # other search spaces: (2n + 1)^2 x (2m + 1)
    cfg = ThesisConfig(search_xy_cells=2, search_yaw_rad=math.radians(1.0), step_yaw_rad=math.radians(1.0))
    assert th.pose_candidates(cfg, C).shape == (25 * 3, 3)
    assert th.pose_candidates(ThesisConfig(search_xy_cells=0, search_yaw_rad=0.0), C).tolist() == [[0, 0, 0]]


def test_rotation_about_anchor_keeps_the_anchor_fixed():
    D = th.rotation_about(np.array([2.0, -1.0]), np.array([0.3, -0.05]))
    out = compose(D, np.array([[2.0, -1.0, 0.7], [2.0, -1.0, 0.7]]))
    np.testing.assert_allclose(out[:, :2], [[2.0, -1.0], [2.0, -1.0]], atol=1e-12)
    np.testing.assert_allclose(out[:, 2], [1.0, 0.65])


# --- scoring and the no-overlap rule -----------------------------------------------------------------
def test_score_by_hand_and_shift_direction():
    # LTM (padded by 1): one occupied cell at padded [2, 3] = global (i0 + 2, j0 + 1), log-odds +2.
    ltm = np.zeros((4, 5))
    ltm[2, 3] = 2.0
    # STM (2 x 3), one heading: one cell at [1, 1] (global (i0 + 1, j0 + 1)), log-odds +2 too.
    stm = np.zeros((1, 2, 3))
    stm[0, 1, 1] = 2.0
    shifts = th.xy_shifts(1)
    score, overlap = th.score_candidates(stm, ltm, shifts, cells="known")
    # Only the shift (di, dj) = (+1, 0) moves the STM cell onto the LTM cell: overlap 1, |P - P| = 0.
    k = int(np.flatnonzero((shifts == [1, 0]).all(axis=1))[0])
    assert overlap[0].tolist() == [1 if s == k else 0 for s in range(9)]
    assert score[0, k] == 0.0
    # A disagreeing LTM (-2) at the same place: |sigmoid(-2) - sigmoid(2)| = 0.761594
    score, overlap = th.score_candidates(stm, -ltm, shifts, cells="known")
    assert score[0, k] == pytest.approx(1 / (1 + math.exp(-2)) - 1 / (1 + math.exp(2)))


def test_no_overlap_never_wins():
    yaws = th.yaw_offsets(math.radians(3), math.radians(1))
    shifts = th.xy_shifts(1)
    score = np.full((7, 9), 5.0)
    overlap = np.full((7, 9), 40)
    score[0, 0], overlap[0, 0] = 0.0, 0          # the listing's "best" score 0 for no shared cell
    score[2, 5] = 1.0                            # a real, better fit
    for mode in ("sum", "mean", "agreement"):
        assert th.choose_candidate(score, overlap, yaws, shifts, mode, 1) == (2, 5)
    # too few shared cells is as invalid as none
    overlap[2, 5] = 10
    assert th.choose_candidate(score, overlap, yaws, shifts, "sum", 20) != (2, 5)
    # no candidate shares a cell: no correction at all
    assert th.choose_candidate(score, np.zeros((7, 9), int), yaws, shifts, "sum", 1) is None
    with pytest.raises(ValueError):
        th.choose_candidate(score, overlap, yaws, shifts, "sum", 0)
    # ties go to the smallest offset: the zero offset
    assert th.choose_candidate(np.ones((7, 9)), np.full((7, 9), 30), yaws, shifts, "sum", 1) == (3, 4)


def test_stm_without_overlap_is_fused_uncorrected():
    # Robot still, facing +x towards a wall 1 m ahead, for 6 s; then odometry jumps 10 m to the side
    # (a map it has never seen): the second STM shares no cell with the LTM.
    ring = ring_from_name("pioneer-front8")
    t = np.arange(0, 12.0, 0.1)
    odo = np.zeros((len(t), 3))
    odo[t >= 6.0, 1] = 10.0
    s = len(ring)
    sp = compose(np.zeros((len(t) * s, 3)), np.tile(ring.poses(), (len(t), 1)))
    wall = np.array([[1.2, -5.0, 1.2, 5.0]])
    rng = ray_cast(sp[:, :2], np.stack([np.cos(sp[:, 2]), np.sin(sp[:, 2])], axis=1), wall)
    rng[rng > 5.0] = np.nan
    rec = Recording(t, odo, np.repeat(t, s), np.tile(np.arange(s), len(t)), rng, ring)
    cfg = Config()
    cfg.thesis.maturity_readings = int(np.isfinite(rng[: (t < 6.0).sum() * s]).sum())  # STM 1 = first 6 s
    res = th.run(rec, cfg)
    assert res.extra["stm_count"] == 2
    assert res.extra["stm_no_overlap"] == 1 and res.extra["corrections"] == 0
    np.testing.assert_array_equal(res.poses, odo)


# --- recovering a known odometry error ---------------------------------------------------------------
@pytest.mark.parametrize("step", [(C, 0.0, 0.0), (0.0, -C, 0.0)])
def test_known_odometry_step_is_corrected(step):
    rec, k = spinning_recording(step)
    res = th.run(rec, Config())
    after = slice(k + 50, None)          # once the STM holding the step has been registered
    err_thesis = np.hypot(*(res.poses[after, :2] - rec.truth_pose[after, :2]).T).mean()
    err_odo = np.hypot(*(rec.odom_pose[after, :2] - rec.truth_pose[after, :2]).T).mean()
    assert err_odo == pytest.approx(C)
    # Measured 0.0276 m (both steps) against 0.035 m; the matcher is noisy (THESIS.md 4.1.3), so the bound
    # asks for a clear improvement, not an exact recovery.
    assert err_thesis < 0.9 * err_odo
    assert res.extra["candidates"] == 63 and res.extra["stm_count"] > 10
    assert res.poses.shape == rec.odom_pose.shape and np.array_equal(res.t, rec.odom_t)


# --- the odometry back-end and the registry ----------------------------------------------------------
def test_odometry_backend_returns_odometry_and_its_map():
    rec, _ = spinning_recording((C, 0.0, 0.0), turns=0.5)
    cfg = Config()
    res = get_backend("odometry")(rec, cfg)
    assert res.backend == "odometry"
    np.testing.assert_array_equal(res.poses, rec.odom_pose)
    np.testing.assert_array_equal(res.t, rec.odom_t)
    g, counts = render_grid(rec, rec.reading_poses(), cfg)
    np.testing.assert_array_equal(res.grid.logodds, g.logodds)
    assert res.counts == counts and counts["used"] > 0


def test_registry():
    assert set(BACKENDS) >= {"odometry", "thesis"}
    assert get_backend("thesis") is th.run
    with pytest.raises(UnknownBackendError, match="unknown backend 'slam9'.*odometry.*thesis"):
        get_backend("slam9")


# --- the localisation model range --------------------------------------------------------------------
def test_localisation_range_overrides_only_the_registration_model():
    cfg = Config()
    assert th.localisation_config(cfg) is cfg                  # None: the shared 2 m cut, no copy
    cfg.thesis.localisation_max_range_m = 4.5
    loc = th.localisation_config(cfg)
    assert loc.sonar_model.model_max_range_m == 4.5
    assert cfg.sonar_model.model_max_range_m == 2.0             # the caller's config is untouched
    # A wall 3 m ahead of a still robot: beyond the 2 m cut nothing is localised against (one STM, no
    # registration), and the final map is rendered with the shared 2 m cut either way (same map).
    ring = ring_from_name("pioneer-front8")
    t = np.arange(0, 4.0, 0.1)
    s = len(ring)
    sp = compose(np.zeros((len(t) * s, 3)), np.tile(ring.poses(), (len(t), 1)))
    wall = np.array([[3.2, -5.0, 3.2, 5.0]])
    rng = ray_cast(sp[:, :2], np.stack([np.cos(sp[:, 2]), np.sin(sp[:, 2])], axis=1), wall)
    rng[rng > 5.0] = np.nan
    rec = Recording(t, np.zeros((len(t), 3)), np.repeat(t, s), np.tile(np.arange(s), len(t)), rng, ring)
    base = th.run(rec, Config())
    assert base.extra["stm_count"] == 0                        # every echo is >= 2 m: no STM at all
    cfg.thesis.maturity_readings = 20
    far = th.run(rec, cfg)
    assert far.extra["stm_count"] > 1                          # the 3 m echoes now build STMs
    np.testing.assert_array_equal(far.grid.logodds, base.grid.logodds)
