"""The ``thesis`` back-end: continuous localisation as the thesis describes it (chapter 4, after Schultz,
Adams and Yamauchi), not as its listing does it.

1. A short-term map (STM) is built from consecutive readings placed at the current corrected odometry
   pose C (+) odom(t). It matures after ``maturity_readings`` valid readings (readings with an echo that
   pass every filter of ``pipeline.render``; a count, not a time, so STMs in open areas live longer).
2. The first STM initialises the long-term map (LTM) as it is.
3. Every later STM is registered against the LTM. The pose generator proposes offsets
   (dx, dy, dyaw) on +-search_xy_cells cells x +-search_yaw_rad at 1 cell / step_yaw_rad (3 x 3 x 7 = 63).
   A candidate re-projects the STM's readings with the offset applied: the heading offset rotates the
   STM's robot poses about the STM's ANCHOR, its first robot pose (where its error is smallest, having
   been corrected by the previous registration; a pure heading correction then keeps the trajectory
   continuous at the STM's start), then the whole STM is translated by (dx, dy). Each candidate is scored
   over the cells known in both maps by |P_LTM - P_STM| (eq. 18): summed (``score: sum``, eq. 18 as
   written) or averaged over the shared cells (``score: mean``, the default: the plain sum is smallest
   for the candidate sharing the fewest cells, which is no evidence of a fit); see "Scoring options". A candidate sharing fewer
   than ``min_overlap_cells`` known cells is invalid, so no overlap never wins (the listing returned the
   best score, 0, for it); if no candidate is valid, the STM is fused uncorrected (counted as no_overlap).
   Ties go to the smallest offset (the zero offset first).
4. The best candidate's offset D corrects the STM's own readings and all later odometry: C <- D (+) C.
   The STM as placed by the best candidate is fused into the LTM, and a new empty STM starts.

Scoring options (``ThesisConfig.score`` x ``score_cells``), all over cells known in both maps, and what
was measured with them (hand-built 5 m x 4 m room, Pioneer ring, 45-reading STMs, against perfect
odometry and against one with a 3 deg/m heading drift; RMSE of position vs truth: odometry 0.000 / 0.542 m):
``known`` + ``mean`` 0.688 / 1.624 m, ``known`` + ``sum`` (eq. 18 verbatim) 1.045 / 2.062 m,
``occupied`` + ``mean`` (default) 0.374 / 0.544 m, ``common`` + ``agreement`` 0.399 / 0.345 m. Against a
perfect full map the zero offset won only 2-29 % of STMs under every option: with sonar cones of +-15 deg,
a 1 cell / 1 deg offset is below what 45 readings resolve, so most registrations are noise (the thesis'
own 4.1.3 "parameters have no analytic optimum"). Larger STMs (``maturity_readings`` 150-400) help.
``score_cells``: ``known`` all shared cells; ``occupied`` those that either map holds occupied (free-free
cells agree for any small offset and only add fading-evidence bias); ``ltm_occupied`` those the LTM holds
occupied; ``common`` the cells shared under every shift (the compared set does not move with the shift).
``score``: ``sum`` (eq. 18), ``mean`` (sum / shared cells), ``agreement`` (sum - 0.5 x shared cells:
agreeing cells lower it, contradicting ones raise it). ``min_relative_improvement`` adds hysteresis.

Registration bias (measured; the open problem of this back-end). On ``thesis-hallway`` (seed 0, 45-reading
STMs), with the recording's odometry replaced by the TRUE poses and each STM fused at its true pose, the
zero offset is almost never the best of the 9 translations at zero heading offset (scripts: the lead's
/tmp/th/diag3.py, diag4.py; this helper's /tmp/th2/bias*.py, not in the repository):

- the chosen shift points BACKWARDS ALONG THE MOTION: driving +x (branch A) mean di = -0.85, dj = -0.09;
  driving -y (crossing corridor) mean di = -0.09, dj = +0.93 (score "mean" over "occupied"; the same
  for "known", LTM |log-odds| > 2, LTM occupied > 2, thresholded classes; 0-3 % zero). The bias turns
  with the direction of motion, so it is not an index or lattice slip (that would be fixed in the world
  frame). Against an LTM built from other viewpoints only (readings more than 3 s away, past AND future)
  it flips sign (mean di = +0.8): the STM matches the viewpoints it overlaps with, not the walls.
- Cause: with the 2 m model cut (``sonar_model.model_max_range_m``) and the ``thesis-ez0-5`` ring in a
  2.7 m corridor only the +-60 deg sonars see the side walls, obliquely, so the echo comes from the cone
  edge while region 1 paints the whole +-15 deg arc: most occupied STM cells are robot-fixed "phantom"
  arc, and the cells the LTM knows around them come from the STMs just behind. Neither
  ``beam_half_angle_rad`` = 7 deg (the thesis' beta), a longer STM, nor established-cell / class scores
  remove it (di -0.58 .. -1.00 at 2 m).
- The bias shrinks with a longer model range for the registration (``localisation_max_range_m``): mean
  di (driving +x) 3 m -0.65, 4.5 m -0.21, 6.45 m (sensor max) +0.14 with 30 % zero choices. But in
  closed loop (duration_scale 0.3, odometry ATE 0.017 m) thesis ATE is 0.196 m at 6.45 m (180 s) and
  1.00 m at 4.5 m (52 s), so it is not the default.

Full thesis-hallway, seed 0, odometry ATE 0.136 m, thesis ATE (m) by setting: default 4.27;
maturity 200 0.915, 400 0.454; maturity 45 + min_relative_improvement 0.1 4.82; maturity 200 + 0.05 1.01;
400 + 0.05 0.631; heading only (search_xy_cells 0) 1.47, with maturity 200 0.877; beta 7 deg 4.07,
with maturity 200 1.38. None beats odometry: issue 2's "thesis beats odometry on thesis-hallway" is NOT
met by this back-end. Defaults on the other runs (odometry / thesis ATE m): hallway seed 1 0.147 / 8.05,
seed 2 0.166 / 7.20; thesis-room 0.191 / 3.22; loop 0.872 / 6.89; open-hall 0.218 / 0.958.

Second round (measured, same set-up, true poses, first 25 % of thesis-hallway): widening the window to
+-4 cells shows that the minimum of ``occupied`` lies 2.7-3.4 cells BEHIND the robot, one STM's travel
(~10 cm at 80 mm/s): the STM fits the previous STM's robot-fixed arcs. Not removed by an LTM lagging 2-6
STMs (the minimum moves to the window's edge), by scoring only LTM cells marked occupied by >= 2 or 4
distinct STMs, or STM cells with log-odds > 1, 4 or 10. A candidate-independent cell set whose LTM
neighbourhood of +-4 cells is all known does centre it (along-track 0 in 93 % of STMs) and gives hallway
ATE 1.25 / 0.68 / 1.04 m (seeds 0-2), room 2.65, loop 4.01, open-hall 0.187 m, but only because it drops
the cells beside walls (their far side is unknown): it no longer recovers a known one-cell odometry step
(tests/test_thesis_backend.py: 0.24-0.29 m error against the step's 0.035 m). Keeping the cells beside
walls and excluding only the cells near Yamauchi frontiers (unknown cells next to free ones) brings the
bias back (hallway 4.21 m). What remains even without the along-track bias is the heading: a 1 deg
rotation moves a 10 cm STM's arc cells by ~2.4 cm at 1.4 m range, under one 35 mm cell, so heading choices
are noise (zero heading in 9 % of STMs with true poses); in closed loop the heading error reached -14 deg
after 3.75 m (odometry: +0.6 deg). With stronger encoder errors (wheel radii 0.5 % / 1 % apart) odometry
ATE is 0.81 / 1.61 m and thesis 5.86 / 4.62 m.

Why no variant beats odometry here (measured): the simulator's odometry error is a slow drift (wheel
radii 0.1 % apart: ~0.0025 rad of heading per metre, +5.6 deg over the run), and a local registration
against an LTM the robot built itself cannot see a slow drift: the LTM bends with the trajectory. With
the all-known interior mask and no heading search (9 candidates) the end-of-run error before alignment
falls from odometry's 1.65 m to 1.05 m, but what is left is a smooth bend and the ATE after SE(2)
alignment (which removes most of odometry's rigid drift, leaving 0.136 m) is 0.212 m; with the heading
search, the heading noise above makes it worse. Continuous localisation corrects errors that are fast
against the map's own scale (steps: tests/test_thesis_backend.py), not this one.

Translations of exactly one cell map the lattice onto itself, so the 9 translations of one rotation are
the same rasterised STM shifted by whole cells: each STM is rasterised 7 times (once per heading offset),
and all 63 candidates are scored at once from those 7 windows.

The listing's defects avoided here: it scored only its first candidate (the zero offset) and its heading
offsets were all zero; it returned the best score for maps sharing no known cell; its model transposed
x and y and had another scale than the map.

Output: the corrected pose at every odometry stamp (the correction of the STM whose first reading is at or
before the stamp); the final map is rendered by ``pipeline.render.render_grid`` from the corrected
reading poses (the same poses the LTM was built from).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from sonarslam.gridmap import logodds_to_prob

from ..render import ReadingProjector, new_grid, render_grid
from ..recording import Recording
from sonarslam.factors.se2 import compose
from .base import BackendResult, ProgressFn, progress_or_null


def yaw_offsets(search_yaw_rad: float, step_yaw_rad: float) -> np.ndarray:
    """Heading offsets k * step for |k * step| <= search (a 1e-9 rad slack absorbs rounding)."""
    n = int(np.floor(search_yaw_rad / step_yaw_rad + 1e-9))
    return np.arange(-n, n + 1) * step_yaw_rad


def xy_shifts(search_xy_cells: int) -> np.ndarray:
    """(S, 2) int cell shifts (di, dj), di and dj in -n..n, di varying fastest."""
    n = int(search_xy_cells)
    dj, di = np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1), indexing="ij")
    return np.stack([di.ravel(), dj.ravel()], axis=1)


def pose_candidates(thesis_cfg, cell_size_m: float) -> np.ndarray:
    """(K, 3) candidate offsets [dx m, dy m, dyaw rad], ordered yaw-major then shift (as scored).

    Defaults: 7 headings x 9 shifts = 63 candidates.
    """
    yaws = yaw_offsets(thesis_cfg.search_yaw_rad, thesis_cfg.step_yaw_rad)
    sh = xy_shifts(thesis_cfg.search_xy_cells) * float(cell_size_m)
    out = np.empty((len(yaws), len(sh), 3))
    out[:, :, 0:2] = sh[None]
    out[:, :, 2] = yaws[:, None]
    return out.reshape(-1, 3)


def rotation_about(anchor_xy: np.ndarray, dyaw: np.ndarray) -> np.ndarray:
    """(K, 3) SE(2) transforms rotating by dyaw about the world point ``anchor_xy``."""
    dyaw = np.asarray(dyaw, dtype=float)
    c, s = np.cos(dyaw), np.sin(dyaw)
    ax, ay = float(anchor_xy[0]), float(anchor_xy[1])
    return np.stack([ax - (c * ax - s * ay), ay - (s * ax + c * ay), dyaw], axis=-1)


def score_candidates(stm_stack: np.ndarray, ltm_padded: np.ndarray, shifts: np.ndarray,
                     cells: str = "known") -> tuple[np.ndarray, np.ndarray]:
    """Score every (heading, shift) candidate: (sum |P_LTM - P_STM| over shared known cells, shared count).

    stm_stack: (Ky, H, W) STM log-odds, one window per heading offset, element [0, 0] at global (i0, j0).
    ltm_padded: (H + 2n, W + 2n) LTM log-odds from global (i0 - n, j0 - n), n = max |shift|.
    shifts: (S, 2) (di, dj): the STM cell (i, j) is compared with the LTM cell (i + di, j + dj).
    Returns two (Ky, S) arrays. A cell is known when its log-odds is non-zero. ``cells="occupied"``
    keeps only the shared cells that at least one of the two maps holds as occupied (p > 0.5).
    """
    ky, h, w = stm_stack.shape
    n = int(np.abs(shifts).max()) if len(shifts) else 0
    if ltm_padded.shape != (h + 2 * n, w + 2 * n):
        raise ValueError(f"ltm_padded has shape {ltm_padded.shape}, expected {(h + 2 * n, w + 2 * n)}")
    L = np.stack([ltm_padded[n + dj:n + dj + h, n + di:n + di + w] for di, dj in shifts])   # (S, H, W)
    known_l = L != 0.0
    p_l = logodds_to_prob(L)
    known_s = stm_stack != 0.0
    p_s = logodds_to_prob(stm_stack)
    if cells == "common":
        # The same cells for every shift: known in the STM and in the LTM under all shifts, so the
        # set of compared cells does not change with the translation (no selection bias).
        both = np.broadcast_to((known_s & known_l.all(axis=0)[None])[:, None], (ky, len(shifts), h, w))
        diff = np.abs(p_l[None] - p_s[:, None])
        return np.where(both, diff, 0.0).sum(axis=(2, 3)), both.sum(axis=(2, 3))
    both = known_s[:, None] & known_l[None]                                           # (Ky, S, H, W)
    if cells == "occupied":
        both &= (L > 0.0)[None] | (stm_stack > 0.0)[:, None]
    elif cells == "ltm_occupied":
        both &= (L > 0.0)[None]
    elif cells != "known":
        raise ValueError(f"cells must be 'known', 'occupied' or 'ltm_occupied', got {cells!r}")
    diff = np.abs(p_l[None] - p_s[:, None])
    score = np.where(both, diff, 0.0).sum(axis=(2, 3))
    overlap = both.sum(axis=(2, 3))
    return score, overlap


def choose_candidate(score: np.ndarray, overlap: np.ndarray, yaws: np.ndarray, shifts: np.ndarray,
                     mode: str = "mean", min_overlap_cells: int = 1, min_relative_improvement: float = 0.0
                     ) -> Optional[tuple[int, int]]:
    """(heading index, shift index) of the best valid candidate, or None if none shares enough cells.

    Valid: overlap >= min_overlap_cells (>= 1, so a candidate with no overlap never wins). Best: the
    smallest score ("sum") or score / overlap ("mean"); among equal scores (1e-12 relative) the smallest
    offset (|di| + |dj| + |dyaw| / max|dyaw| ordering, zero offset first). If the zero offset is valid
    and the best beats it by less than ``min_relative_improvement`` (a fraction of its metric), the zero
    offset is kept (hysteresis against noise-driven corrections).
    """
    if min_overlap_cells < 1:
        raise ValueError("min_overlap_cells must be >= 1: a candidate with no overlap must never win")
    valid = overlap >= min_overlap_cells
    if not valid.any():
        return None
    with np.errstate(invalid="ignore", divide="ignore"):
        if mode == "mean":
            metric = score / overlap
        elif mode == "sum":
            metric = score.astype(float)
        elif mode == "agreement":
            metric = score - 0.5 * overlap
        else:
            raise ValueError(f"mode must be 'mean', 'sum' or 'agreement', got {mode!r}")
    metric = np.where(valid, metric, np.inf)
    best = metric.min()
    tied = valid & (metric <= best + 1e-12 * max(1.0, abs(best)))
    ymax = max(float(np.abs(yaws).max()), 1e-12) if len(yaws) else 1.0
    size = (np.abs(yaws)[:, None] / ymax) + np.abs(shifts).sum(axis=1)[None, :]
    size = np.where(tied, size, np.inf)
    k = int(np.argmin(size))
    if min_relative_improvement > 0.0:
        zy = int(np.argmin(np.abs(yaws)))
        zs = int(np.flatnonzero((shifts == 0).all(axis=1))[0])
        if valid[zy, zs] and metric[zy, zs] - best <= min_relative_improvement * abs(metric[zy, zs]):
            return zy, zs
    return divmod(k, shifts.shape[0])


def stm_groups(echo_used: np.ndarray, used: np.ndarray, maturity: int) -> list[np.ndarray]:
    """Reading indices of each STM: consecutive used readings, closed when ``maturity`` echo readings
    are in (the reading that completes the count belongs to the closing STM). The last may be immature."""
    idx = np.flatnonzero(used)
    if len(idx) == 0:
        return []
    e = echo_used[idx].astype(np.int64)
    before = np.cumsum(e) - e                      # echo readings strictly before each one
    gid = before // maturity
    cuts = np.flatnonzero(np.diff(gid)) + 1
    return np.split(idx, cuts)


def localisation_config(config):
    """``config`` itself, or (if ``thesis.localisation_max_range_m`` is set) a copy whose sonar model
    keeps readings up to that range: the model used for the STMs and the LTM (not for the final map)."""
    if config.thesis.localisation_max_range_m is None:
        return config
    loc = config.model_copy(deep=True)
    loc.sonar_model.model_max_range_m = config.thesis.localisation_max_range_m
    return loc


@dataclass(frozen=True)
class _Search:
    """The candidate corrections of an STM: headings ``yaws`` (Ky,) [rad] about its first pose, lattice
    shifts ``shifts`` (Ks, 2) of up to ``n_sh`` cells; ``zero_y`` / ``zero_s``: the no-correction ones."""
    yaws: np.ndarray
    shifts: np.ndarray
    n_sh: int
    zero_y: int
    zero_s: int
    cell_size_m: float


@dataclass
class _StmStats:
    corrections: int = 0           # STMs whose chosen candidate is not the zero one
    no_overlap: int = 0            # mature STMs for which no candidate overlapped the LTM enough
    empty: int = 0                 # STMs with no cell
    immature: int = 0              # STMs added uncorrected: too few echoes to register
    offsets: list = field(default_factory=list)    # (|translation| [m], |yaw| [rad]) of each choice


def _register_stm(proj: ReadingProjector, ltm, ridx: np.ndarray, poses: np.ndarray, mature: bool,
                  search: _Search, tcfg, stats: _StmStats) -> np.ndarray:
    """Fuse the STM of readings ``ridx`` at ``poses`` once per candidate heading, choose the candidate
    that best matches the LTM (a mature STM only), add that STM to the LTM and return the correction."""
    yaws, shifts, n_sh, c = search.yaws, search.shifts, search.n_sh, search.cell_size_m
    n = len(ridx)
    D_y = rotation_about(poses[0, :2], yaws)                          # (Ky, 3)
    stacked = compose(D_y[:, None, :], poses[None, :, :]).reshape(-1, 3)
    # one STM per candidate heading, summed on one common block of the lattice
    stm, (i0, j0) = proj.fuse(np.tile(ridx, len(yaws)), stacked,
                              layer=np.repeat(np.arange(len(yaws)), n), n_layers=len(yaws))
    if stm.size == 0:
        stats.empty += 1
        return np.zeros(3)
    choice = None
    h, w = stm.shape[1:]
    if mature:
        ltm_pad = ltm.window(i0 - n_sh, j0 - n_sh, w + 2 * n_sh, h + 2 * n_sh)
        score, overlap = score_candidates(stm, ltm_pad, shifts, tcfg.score_cells)
        choice = choose_candidate(score, overlap, yaws, shifts, tcfg.score, tcfg.min_overlap_cells,
                                  tcfg.min_relative_improvement)
        if choice is None:
            stats.no_overlap += 1
    else:
        stats.immature += 1
    y, s = choice if choice is not None else (search.zero_y, search.zero_s)
    di, dj = (int(v) for v in shifts[s])
    D = compose(np.array([di * c, dj * c, 0.0]), D_y[y])
    ltm.add_window(i0 + di, j0 + dj, stm[y])
    if (y, s) != (search.zero_y, search.zero_s):
        stats.corrections += 1
    if choice is not None:
        stats.offsets.append((np.hypot(di * c, dj * c), abs(float(yaws[y]))))
    return D


def run(recording: Recording, config, progress: Optional[ProgressFn] = None) -> BackendResult:
    """Continuous localisation (see the module docstring); poses at every odometry stamp + final map."""
    prog = progress_or_null(progress)
    tcfg = config.thesis
    c = float(config.grid.cell_size_m)
    t_start = time.perf_counter()
    proj = ReadingProjector(recording, localisation_config(config))
    odom_r = recording.reading_poses()
    echo_used = proj.used & proj.echo
    groups = stm_groups(echo_used, proj.used, tcfg.maturity_readings)
    yaws = yaw_offsets(tcfg.search_yaw_rad, tcfg.step_yaw_rad)
    shifts = xy_shifts(tcfg.search_xy_cells)
    n_sh = int(tcfg.search_xy_cells)
    zero_y = int(np.argmin(np.abs(yaws)))
    zero_s = int(np.flatnonzero((shifts == 0).all(axis=1))[0])

    ltm = new_grid(config)
    C = np.zeros(3)                               # correction: corrected = C (+) odom
    corrected_r = odom_r.copy()
    seg_t: list[float] = []                       # start time of each STM, and its correction
    seg_C: list[np.ndarray] = []
    stats = _StmStats()
    t_reg = 0.0
    search = _Search(yaws, shifts, n_sh, zero_y, zero_s, c)
    for g, ridx in enumerate(groups):
        poses = compose(C[None], odom_r[ridx])
        mature = int(echo_used[ridx].sum()) >= tcfg.maturity_readings
        if ltm.empty or not ltm.known().any():
            proj.integrate(ltm, ridx, poses)       # the first STM initialises the LTM
        else:
            t0 = time.perf_counter()
            D = _register_stm(proj, ltm, ridx, poses, mature, search, tcfg, stats)
            C = compose(D, C)
            t_reg += time.perf_counter() - t0
        corrected_r[ridx] = compose(C[None], odom_r[ridx])
        seg_t.append(float(recording.range_t[ridx[0]]))
        seg_C.append(C.copy())
        prog(g + 1, len(groups), "continuous localisation")
    n_corr, n_noov, n_empty, n_immature, offsets = (stats.corrections, stats.no_overlap, stats.empty,
                                                    stats.immature, stats.offsets)

    # Correction in force at any time: that of the last STM started at or before it.
    def correction_at(t: np.ndarray) -> np.ndarray:
        if not seg_t:
            return np.zeros((len(t), 3))
        k = np.searchsorted(np.asarray(seg_t), t, side="right") - 1
        Cs = np.vstack([np.zeros((1, 3)), np.asarray(seg_C)])
        return Cs[k + 1]

    poses = compose(correction_at(recording.odom_t), recording.odom_pose)
    unused = ~proj.used
    if unused.any():
        corrected_r[unused] = compose(correction_at(recording.range_t[unused]), odom_r[unused])
    t_loc = time.perf_counter()
    grid, counts = render_grid(recording, corrected_r, config)
    t_end = time.perf_counter()
    counts = dict(counts)
    counts.update({"stm_count": len(groups), "corrections": n_corr, "stm_no_overlap": n_noov,
                   "stm_empty": n_empty, "stm_immature": n_immature})
    off = np.asarray(offsets) if offsets else np.zeros((0, 2))
    extra = {
        "stm_count": len(groups),
        "corrections": n_corr,
        "stm_no_overlap": n_noov,
        "mean_abs_offset_m": float(off[:, 0].mean()) if len(off) else 0.0,
        "mean_abs_offset_yaw_rad": float(off[:, 1].mean()) if len(off) else 0.0,
        "final_correction": [float(v) for v in C],
        "candidates": int(len(yaws) * len(shifts)),
    }
    return BackendResult(backend="thesis", t=recording.odom_t.copy(), poses=poses, grid=grid, counts=counts,
                         timings_s={"localisation": t_loc - t_start, "registration": t_reg,
                                    "render_map": t_end - t_loc}, extra=extra)
