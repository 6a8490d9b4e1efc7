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


def wall_runs(points: np.ndarray, sensor: np.ndarray, heading: np.ndarray, hc,
              side: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray]:
    """(angles, lengths) of the straight runs that each sensor's echo points (N, 2, in time order, with the
    robot's heading at each) trace while the robot does not turn: consecutive points of one sensor closer
    than ``max_gap_m``, split where they leave the chord by more than ``inlier_m``, runs of at least
    ``min_points`` points and ``min_line_length_m`` over which the robot turned at most ``max_run_turn_rad``,
    whose points lie within ``max_rms_m`` (rms) of their fitted line. A side-looking sensor (``side``, (S,)
    bool by sensor index) may turn up to ``side_run_turn_rad``: its axis point stays on the wall's foot
    (off it by r (1 - cos turn) inward), where an oblique sensor's point slides across the wall."""
    angles, lengths = [], []
    for s in np.unique(sensor):
        sel = np.flatnonzero(sensor == s)
        p, h = points[sel], heading[sel]
        if len(p) < hc.min_points:
            continue
        gaps = np.flatnonzero(np.hypot(*np.diff(p, axis=0).T) > hc.max_gap_m)
        bounds = np.r_[0, gaps + 1, len(p)]
        for a, b in zip(bounds[:-1], bounds[1:]):
            if b - a < hc.min_points:
                continue
            pieces: list = []
            _split(p[a:b], hc.inlier_m, pieces, a)
            for u, v in pieces:
                if v - u < hc.min_points:
                    continue
                d = p[v - 1] - p[u]
                length = float(np.hypot(d[0], d[1]))
                turn = float(np.ptp(np.unwrap(h[u:v])))
                limit = hc.side_run_turn_rad if side is not None and side[s] else hc.max_run_turn_rad
                if length < hc.min_line_length_m or turn > limit:
                    continue
                c = p[u:v] - p[u:v].mean(axis=0)
                _, sv, vt = np.linalg.svd(c, full_matrices=False)
                if sv[1] / np.sqrt(v - u) > hc.max_rms_m:
                    continue
                angles.append(float(np.arctan2(vt[0, 1], vt[0, 0])))
                lengths.append(length)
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

