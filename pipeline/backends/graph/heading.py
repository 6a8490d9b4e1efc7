"""Right-angle walls as a heading measurement: each submap's walls, folded modulo 90 deg, give its heading
in the building's frame.

Indoor walls mostly meet at right angles. In a submap, the echo points of a sonar that follows a wall while
the robot drives straight lie on a line parallel to it (a side sonar sees the wall's foot; an oblique one a
parallel line a little inside), whatever the cone's width. The directions of these runs, folded modulo
pi/2, agree within a few degrees in a rectilinear building: the folded mode of the runs and the
length-weighted circular mean of the runs near it (on the circle of 4 x angle) is the submap's wall frame
``psi`` in its anchor's frame. A submap whose runs mostly disagree with their mode (curved or oblique walls,
clutter) gives no measurement.

Against the building frame ``Theta`` (set by the first submap that gives one), the anchor's heading
``theta_k`` is measured modulo pi/2: ``theta_k = Theta - psi_k + n pi/2``, ``n`` the one nearest the current
estimate. This fixes the heading drift that no relative measurement between nearby submaps sees (the
odometry of the Freiburg logs drifts 1-3.4 deg/m); in a building that is not rectilinear the residuals
exceed the gate or the inlier test fails, and the robust kernel (the loops' Cauchy) takes what slips
through. The same frames check a loop's relative yaw modulo pi/2 (``heading.loop_check``), independent of
the odometry's drift. Off by default (measured mixed on the Freiburg logs, docs/experiments.md).
"""
from __future__ import annotations

from typing import Optional

import numpy as np

QUARTER = 0.5 * np.pi


def wrap_quarter(a: float) -> float:
    """``a`` wrapped to [-pi/4, pi/4)."""
    return float((a + 0.25 * np.pi) % QUARTER - 0.25 * np.pi)


def _split(p: np.ndarray, tol: float, out: list, lo: int = 0) -> None:
    """Split-and-merge's split: index ranges of ``p`` (N, 2, ordered) whose points lie within ``tol`` of
    the chord between the range's ends."""
    if len(p) < 3:
        out.append((lo, lo + len(p)))
        return
    d = p[-1] - p[0]
    n = float(np.hypot(d[0], d[1]))
    if n < 1e-9:
        dev = np.hypot(*(p - p[0]).T)
    else:
        dev = np.abs(d[0] * (p[:, 1] - p[0, 1]) - d[1] * (p[:, 0] - p[0, 0])) / n
    m = int(np.argmax(dev))
    if dev[m] <= tol:
        out.append((lo, lo + len(p)))
        return
    _split(p[:m + 1], tol, out, lo)
    _split(p[m:], tol, out, lo + m)


def side_looking(mount_yaw: np.ndarray, tolerance_rad: float = 0.35) -> np.ndarray:
    """(S,) bool: the sensors that look sideways (within ``tolerance_rad`` of +-90 deg)."""
    return np.abs(np.abs(np.angle(np.exp(1j * np.asarray(mount_yaw, dtype=float)))) - 0.5 * np.pi) <= tolerance_rad


def _unwrapped_ptp(h: np.ndarray) -> float:
    """``np.ptp(np.unwrap(h))`` of a 1-D array, written out (numpy 2's unwrap, period 2 pi: the same
    modulo, corrections and running sum), for the compiled run finder."""
    period = 2.0 * np.pi
    lo_v = hi_v = h[0]
    acc = 0.0
    for k in range(1, h.shape[0]):
        dd = h[k] - h[k - 1]
        ddmod = np.mod(dd + np.pi, period) - np.pi
        if ddmod == -np.pi and dd > 0:
            ddmod = np.pi
        corr = ddmod - dd
        if abs(dd) < np.pi:
            corr = 0.0
        acc += corr
        u = h[k] + acc
        if u < lo_v:
            lo_v = u
        if u > hi_v:
            hi_v = u
    return hi_v - lo_v


def _candidate_runs(p: np.ndarray, h: np.ndarray, max_gap_m: float, inlier_m: float, min_points: int,
                    min_line_length_m: float, turn_limit_rad: float) -> np.ndarray:
    """(R, 2) index ranges [u, v) of one sensor's points ``p`` (N, 2, in time order; headings ``h``) that
    ``wall_runs`` fits a line to: split at gaps beyond ``max_gap_m``, split-and-merge's split (``_split``,
    depth first with an explicit stack: the same ranges in the same order), at least ``min_points`` points
    and ``min_line_length_m`` end to end, a turn of at most ``turn_limit_rad``. Plain loops for numba."""
    n = p.shape[0]
    out = np.empty((n, 2), dtype=np.int64)
    r = 0
    stack = np.empty((2 * n + 2, 2), dtype=np.int64)
    a = 0
    while a < n:
        b = a + 1
        while b < n and np.hypot(p[b, 0] - p[b - 1, 0], p[b, 1] - p[b - 1, 1]) <= max_gap_m:
            b += 1
        if b - a >= min_points:
            stack[0, 0], stack[0, 1] = a, b
            top = 1
            while top > 0:
                top -= 1
                lo, hi = stack[top, 0], stack[top, 1]
                split_at = -1
                if hi - lo >= 3:
                    d0, d1 = p[hi - 1, 0] - p[lo, 0], p[hi - 1, 1] - p[lo, 1]
                    nrm = np.hypot(d0, d1)
                    best, m = -1.0, 0
                    for k in range(lo, hi):
                        if nrm < 1e-9:
                            dev = np.hypot(p[k, 0] - p[lo, 0], p[k, 1] - p[lo, 1])
                        else:
                            dev = abs(d0 * (p[k, 1] - p[lo, 1]) - d1 * (p[k, 0] - p[lo, 0])) / nrm
                        if dev > best:
                            best, m = dev, k - lo
                    if best > inlier_m:
                        split_at = lo + m
                if split_at < 0:
                    if hi - lo >= min_points:
                        length = np.hypot(p[hi - 1, 0] - p[lo, 0], p[hi - 1, 1] - p[lo, 1])
                        if length >= min_line_length_m and _unwrapped_ptp(h[lo:hi]) <= turn_limit_rad:
                            out[r, 0], out[r, 1] = lo, hi
                            r += 1
                    continue
                stack[top, 0], stack[top, 1] = split_at, hi      # the right part after the left one
                stack[top + 1, 0], stack[top + 1, 1] = lo, split_at + 1
                top += 2
        a = b
    return out[:r]


def _candidate_runs_python(p: np.ndarray, h: np.ndarray, max_gap_m: float, inlier_m: float, min_points: int,
                           min_line_length_m: float, turn_limit_rad: float) -> np.ndarray:
    """``_candidate_runs`` with numpy and the recursive ``_split`` (where numba is absent; the reference
    the compiled one is tested against)."""
    gaps = np.flatnonzero(np.hypot(*np.diff(p, axis=0).T) > max_gap_m)
    bounds = np.r_[0, gaps + 1, len(p)]
    out = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        if b - a < min_points:
            continue
        pieces: list = []
        _split(p[a:b], inlier_m, pieces, a)
        for u, v in pieces:
            if v - u < min_points:
                continue
            d = p[v - 1] - p[u]
            if float(np.hypot(d[0], d[1])) < min_line_length_m or float(np.ptp(np.unwrap(h[u:v]))) > turn_limit_rad:
                continue
            out.append((u, v))
    return np.array(out, dtype=np.int64).reshape(-1, 2)


try:                                   # compiled where numba is installed
    import numba as _numba
    _unwrapped_ptp = _numba.njit(cache=True, nogil=True)(_unwrapped_ptp)
    _candidate_runs_compiled = _numba.njit(cache=True, nogil=True)(_candidate_runs)
except ImportError:                    # pragma: no cover - exercised where numba is absent
    _candidate_runs_compiled = None


def wall_runs(points: np.ndarray, sensor: np.ndarray, heading: np.ndarray, hc,
              side: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray]:
    """(angles, lengths) of the straight runs that each sensor's echo points (N, 2, in time order, with the
    robot's heading at each) trace while the robot does not turn: consecutive points of one sensor closer
    than ``max_gap_m``, split where they leave the chord by more than ``inlier_m``, runs of at least
    ``min_points`` points and ``min_line_length_m`` over which the robot turned at most ``max_run_turn_rad``,
    whose points lie within ``max_rms_m`` (rms) of their fitted line. A side-looking sensor (``side``, (S,)
    bool by sensor index) may turn up to ``side_run_turn_rad``: its axis point stays on the wall's foot
    (off it by r (1 - cos turn) inward), where an oblique sensor's point slides across the wall."""
    find = _candidate_runs_compiled or _candidate_runs_python
    angles, lengths = [], []
    for s in np.unique(sensor):
        sel = np.flatnonzero(sensor == s)
        p = np.ascontiguousarray(points[sel], dtype=float)
        h = np.ascontiguousarray(heading[sel], dtype=float)
        if len(p) < hc.min_points:
            continue
        limit = hc.side_run_turn_rad if side is not None and side[s] else hc.max_run_turn_rad
        for u, v in find(p, h, float(hc.max_gap_m), float(hc.inlier_m), int(hc.min_points),
                         float(hc.min_line_length_m), float(limit)):
            d = p[v - 1] - p[u]
            c = p[u:v] - p[u:v].mean(axis=0)
            _, sv, vt = np.linalg.svd(c, full_matrices=False)
            if sv[1] / np.sqrt(v - u) > hc.max_rms_m:
                continue
            angles.append(float(np.arctan2(vt[0, 1], vt[0, 0])))
            lengths.append(float(np.hypot(d[0], d[1])))
    return np.array(angles), np.array(lengths)


def wall_frame(points: np.ndarray, sensor: np.ndarray, heading: np.ndarray, hc,
               side: Optional[np.ndarray] = None) -> Optional[tuple[float, float]]:
    """(psi, sigma) [rad]: the submap's wall frame modulo pi/2 in [-pi/4, pi/4) and its standard deviation,
    from echo points (N, 2) in the anchor frame (``wall_runs``); None where the runs are too short in all
    or too few of them agree modulo pi/2.

    The frame is the runs' mode modulo pi/2 (the run, folded, with the most run length within
    ``inlier_angle_rad`` of it), then the length-weighted circular mean of those inliers; the inliers need
    ``min_total_length_m`` and ``min_inlier_fraction`` of the total run length (furniture and oblique
    walls are the rest)."""
    angle, length = wall_runs(points, sensor, heading, hc, side)
    if len(length) == 0 or length.sum() < hc.min_total_length_m:
        return None
    folded = np.array([wrap_quarter(a) for a in angle])
    dev = np.abs((folded[None, :] - folded[:, None] + 0.25 * np.pi) % QUARTER - 0.25 * np.pi)
    support = (dev <= hc.inlier_angle_rad) @ length
    inl = dev[int(np.argmax(support))] <= hc.inlier_angle_rad
    if length[inl].sum() < max(hc.min_total_length_m, hc.min_inlier_fraction * length.sum()):
        return None
    z = np.sum(length[inl] * np.exp(4j * angle[inl]))
    psi = wrap_quarter(float(np.angle(z)) / 4.0)
    # the inlier runs as independent measurements of one direction, each of run_sigma_rad (a run bends
    # with the odometry's heading drift)
    return psi, hc.run_sigma_rad / float(np.sqrt(inl.sum()))


# A heading factor is a prior on the pose whose position is free: this sigma [m] on x and y.
HEADING_FREE_XY_M = 1.0e3
# The heading filter's drift per metre: prior sigma without calibration [rad/m], random walk [rad/m per m].
HEADING_DRIFT_SIGMA = 0.1
HEADING_DRIFT_WALK = 1.0e-3
# ... and its heading error's growth besides the odometry model's: a random walk [rad/sqrt(m)] and a
# rotation scale error (real odometry is 10-60 times less certain than the default model: docs/experiments.md).
HEADING_WALK = 0.02
HEADING_ROTATION_SCALE = 0.03


class HeadingTracker:
    """The graph builder's use of wall frames (``graph.heading``): the building frame, the front-end's
    heading filter, and the frames' check on a loop's yaw.

    The running estimate's heading is tracked by a two-state Kalman filter along the path: its error and
    the drift per metre the odometry (under the running calibration) still has. The drift is what makes
    the quarter-turn assignment ambiguous after a stretch without walls (3.4 deg/m on intel: 20 deg in
    6 m), so it is predicted and learnt from the residuals, and the gate is the filter's own 3 sigmas (at
    least ``min_gate_rad``, at most ``max_residual_rad``, short of the pi/4 ambiguity)."""

    def __init__(self, hc, calibration_drift_sigma: Optional[float], calibration_drift: float = 0.0) -> None:
        self.hc = hc
        self.building_frame: Optional[float] = None      # Theta, set by the first wall frame
        self.drift = 0.0                                 # drift per metre left in the running estimate
        sd = HEADING_DRIFT_SIGMA if calibration_drift_sigma is None else calibration_drift_sigma
        self.P = np.diag([0.0, sd ** 2])                 # covariance of (heading error, drift)
        self._cal = calibration_drift                    # the calibration drift the filter is relative to

    def first(self, est0: np.ndarray, sm) -> None:
        if sm.wall_frame is not None:
            self.building_frame = wrap_quarter(est0[2] + sm.wall_frame[0])

    def step(self, est_k: np.ndarray, sm, cov_odo: np.ndarray, calibration_drift: Optional[float]
             ) -> tuple[np.ndarray, Optional[tuple[np.ndarray, np.ndarray]], str]:
        """The running estimate of the new anchor predicted (learnt drift) and corrected by its wall frame;
        returns (estimate, heading factor (measured, covariance) or None, reason refused or "")."""
        hc = self.hc
        if calibration_drift is not None and calibration_drift != self._cal:
            self.drift -= calibration_drift - self._cal       # the calibration took over that part
            self._cal = float(calibration_drift)
        ds = sm.distance_m
        F = np.array([[1.0, ds], [0.0, 1.0]])
        q_e = float(cov_odo[2, 2]) + HEADING_WALK ** 2 * ds + (HEADING_ROTATION_SCALE * sm.rotation_rad) ** 2
        P = F @ self.P @ F.T + np.diag([q_e, (HEADING_DRIFT_WALK * ds) ** 2])
        est = est_k.copy()
        est[2] += self.drift * ds                              # the drift the filter has learnt
        self.P = P
        if sm.wall_frame is None:
            return est, None, ""
        psi, sigma = sm.wall_frame
        if self.building_frame is None:
            self.building_frame = wrap_quarter(est[2] + psi)
            return est, None, ""
        r = wrap_quarter(est[2] + psi - self.building_frame)
        sigma = max(sigma, hc.sigma_floor_rad)
        s2 = P[0, 0] + sigma ** 2
        if abs(r) > min(hc.max_residual_rad, max(hc.min_gate_rad, 3.0 * np.sqrt(s2))):
            return est, None, "heading_beyond_residual"
        factor = (np.array([est[0], est[1], est[2] - r]),
                  np.diag([HEADING_FREE_XY_M ** 2, HEADING_FREE_XY_M ** 2, sigma ** 2]))
        gain = P[:, 0] / s2
        est[2] -= gain[0] * r
        self.drift -= gain[1] * r
        self.P = P - np.outer(gain, P[0, :])
        return est, factor, ""

    def frame_near(self, submaps: list, est: list, k: int) -> Optional[tuple[float, float]]:
        """Anchor k's wall frame (psi, sigma), or the nearest one within ``transfer_submaps`` submaps moved to
        anchor k through the estimate's relative yaw (short: its drift is small)."""
        hc = self.hc
        for dk in range(hc.transfer_submaps + 1):
            for j in ((k - dk, k + dk) if dk else (k,)):
                if 0 <= j < len(submaps) and submaps[j].wall_frame is not None:
                    psi, sigma = submaps[j].wall_frame
                    path = abs(submaps[j].path_m - submaps[k].path_m)
                    return (wrap_quarter(psi + est[j][2] - est[k][2]),
                            float(np.hypot(max(sigma, hc.sigma_floor_rad), HEADING_WALK * np.sqrt(path))))
        return None

    def walls_agree(self, submaps: list, est: list, i: int, k: int, yaw: float) -> bool:
        """A loop's relative yaw (anchor k in anchor i's frame) against the two anchors' wall frames, modulo
        pi/2: theta_k - theta_i = psi_i - psi_k. True where either frame is unknown."""
        fi, fk = self.frame_near(submaps, est, i), self.frame_near(submaps, est, k)
        if fi is None or fk is None:
            return True
        e = wrap_quarter(yaw - fi[0] + fk[0])
        return abs(e) <= max(self.hc.min_gate_rad, 3.0 * float(np.hypot(fi[1], fk[1])))


# A wall-frame search is believed when its Rayleigh statistic beats what the best of the searched
# (drift, rotation scale) cells would reach on uniform random frames with this probability.
WALL_SEARCH_FALSE_ALARM = 1e-3


def wall_frame_calibration(submaps: list, odom_t: np.ndarray, odom_pose: np.ndarray, drift_sigma: float,
                           rotation_scale_sigma: float, sigma_floor_rad: float, min_frames: int
                           ) -> tuple[Optional[np.ndarray], dict]:
    """The odometry calibration (drift [rad/m], 0, rotation scale) under which the submaps' wall frames
    agree best modulo pi/2 across the whole run, searched globally; None (and why) where they do not agree
    beyond chance. A start for the graph's calibration variable, which then estimates it jointly.

    Under calibration (b, e) anchor k's heading is ``y_k + e (y_k - y_0) + b s_k`` (``correct_odometry``; y
    the raw odometry yaw unwrapped, s the path, taken at the submap's middle for the drift its frame was
    measured under), and ``heading + psi_k`` is the building frame modulo pi/2 in a rectilinear building.
    The score of (b, e) is the weighted mean resultant length R of ``4 (heading + psi_k)`` (weights
    1 / sigma_k^2), on a lattice over +-2 prior sigmas fine enough that the phase of the farthest frame
    moves at most pi/4 between neighbours. Believed when the Rayleigh statistic ``n_eff R^2`` of the best
    cell exceeds ``ln(cells / WALL_SEARCH_FALSE_ALARM)`` (``n_eff`` the weights' effective count, at most
    the number of straight stretches the frames lie on: frames of one stretch share their walls).
    ``info["drift_step_rad_per_m"]``: the lattice step in drift, the search's resolution.

    The graph's own estimate starts at zero and follows the loops and heading factors it accepts; with
    intel's 3.3 deg/m a start at zero reaches the right basin only when enough wall frames come before the
    first loops (docs/experiments.md, 2026-12-22): this search has no basin to miss."""
    idx = [k for k, s in enumerate(submaps) if s.wall_frame is not None]
    info: dict = {"wall_frames": len(idx)}
    if len(idx) < max(min_frames, 2):
        info["reason"] = "too_few_wall_frames"
        return None, info
    yaw = np.unwrap(np.asarray(odom_pose, dtype=float)[:, 2])
    t = np.array([submaps[k].t_anchor for k in idx])
    y = np.interp(t, odom_t, yaw)
    y_rel = y - np.interp(submaps[0].t_anchor, odom_t, yaw)
    s_mid = np.array([0.5 * (submaps[k].path_m + submaps[k].end_path_m) for k in idx])
    psi = np.array([submaps[k].wall_frame[0] for k in idx])
    w = 1.0 / np.maximum([submaps[k].wall_frame[1] for k in idx], sigma_floor_rad) ** 2
    # Frames along one straight stretch see the same walls, so they are one sample, not many: the count
    # of independent frames is at most the number of stretches (a new one after a turn of pi/4 or more).
    stretches = 1 + int(np.sum(np.abs(np.diff(y)) >= 0.25 * np.pi))
    n_eff = min(float(w.sum() ** 2 / np.sum(w ** 2)), float(stretches))
    span_s = max(float(np.ptp(s_mid)), 1.0)
    span_y = max(float(np.ptp(y_rel)), 1.0)
    db, de = np.pi / (16.0 * span_s), np.pi / (16.0 * span_y)
    b = np.arange(-2.0 * drift_sigma, 2.0 * drift_sigma + 0.5 * db, db)
    e = np.arange(-2.0 * rotation_scale_sigma, 2.0 * rotation_scale_sigma + 0.5 * de, de)
    base = np.exp(4j * (y + psi)) * (w / w.sum())
    by_e = base[None, :] * np.exp(4j * np.outer(e, y_rel))       # (E, K)
    R = np.empty((len(b), len(e)))
    rows = max(1, 2_000_000 // len(idx))                         # (rows, K) complex blocks, ~32 MB
    for r0 in range(0, len(b), rows):
        rot_b = np.exp(4j * np.outer(b[r0:r0 + rows], s_mid))    # (rows, K)
        R[r0:r0 + rows] = np.abs(rot_b @ by_e.T)
    i, j = np.unravel_index(int(np.argmax(R)), R.shape)
    z = n_eff * float(R[i, j]) ** 2
    threshold = float(np.log(R.size / WALL_SEARCH_FALSE_ALARM))
    info.update(drift_rad_per_m=float(b[i]), rotation_scale=float(e[j]), resultant=float(R[i, j]),
                rayleigh=z, threshold=threshold, cells=int(R.size), drift_step_rad_per_m=float(db),
                independent_frames=n_eff)
    if z <= threshold:
        info["reason"] = "frames_do_not_agree"
        return None, info
    return np.array([b[i], 0.0, e[j]]), info
