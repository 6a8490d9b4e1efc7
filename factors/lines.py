"""Straight walls in a submap's points, and the relative pose they give between two submaps.

A sonar ring whose sensors look forward sees each stretch of a side wall once, from one place (the
30 and 60 deg sonars of a 5-sonar front ring see a corridor wall 1.4 m and 0.4 m ahead): two
consecutive submaps share only a short band of wall points, too little to fix their relative yaw by
point matching. But each submap sees 3-4 m of the same straight wall, and the direction of a 3 m line
fitted to a few hundred points is known to a small fraction of a degree. If two submaps' lines are
collinear at the odometry guess (same direction within ``max_angle_rad``, offset across within
``max_offset_m``, extents overlapping or within ``max_gap_m`` along the line), they are taken to be the
same wall, and the pair measures the relative yaw and the offset across the wall; nothing along it.

``extract_lines``: RANSAC (seeded) then a total-least-squares refit on the inliers, repeated on the
remaining points. ``match_lines``: the measurement (yaw correction, offsets across) of line pairs.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .registration import transform_points


@dataclass(frozen=True)
class Line:
    """A fitted wall: centroid, unit direction, extent along the direction, and fit statistics."""

    centroid: np.ndarray       # (2,) [m]
    direction: np.ndarray      # (2,) unit
    t_min: float               # extent along direction relative to the centroid [m]
    t_max: float
    n: int                     # inlier points
    rms_m: float               # rms distance of the inliers from the line [m]

    @property
    def length_m(self) -> float:
        return self.t_max - self.t_min

    @property
    def angle(self) -> float:
        return float(np.arctan2(self.direction[1], self.direction[0]))

    @property
    def sigma_angle_rad(self) -> float:
        """Standard deviation of the direction of a least-squares line: rms / sqrt(sum of t^2), with
        points spread uniformly over the length (sum t^2 = n L^2 / 12)."""
        return float(self.rms_m / np.sqrt(max(self.n, 1) * self.length_m ** 2 / 12.0))

    def transformed(self, pose: np.ndarray) -> "Line":
        c, s = np.cos(pose[2]), np.sin(pose[2])
        R = np.array([[c, -s], [s, c]])
        return Line(transform_points(pose, self.centroid[None])[0], R @ self.direction, self.t_min, self.t_max,
                    self.n, self.rms_m)


def _tls(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    return c, vt[0]


def extract_lines(points: np.ndarray, seed: int = 0, inlier_m: float = 0.04, min_points: int = 40,
                  min_length_m: float = 1.5, max_lines: int = 4, iterations: int = 200,
                  max_gap_m: float = 0.3, max_sagitta_m: float = 0.015) -> list[Line]:
    """Up to ``max_lines`` lines in ``points`` (N, 2), longest support first.

    A line keeps its inliers within ``inlier_m``, cut at the first gap of more than ``max_gap_m`` along it
    (the longest run is kept), and needs ``min_points``, ``min_length_m`` and a sagitta (of a parabola
    fitted to the run) of at most ``max_sagitta_m``. Deterministic for a seed.
    """
    rng = np.random.default_rng(seed)
    pts = np.asarray(points, dtype=float)
    out: list[Line] = []
    for _ in range(max_lines):
        if len(pts) < min_points:
            break
        a = rng.integers(0, len(pts), iterations)
        b = rng.integers(0, len(pts), iterations)
        d = pts[b] - pts[a]
        ln = np.hypot(d[:, 0], d[:, 1])
        ok = ln > 0.3
        if not np.any(ok):
            break
        a, d, ln = a[ok], d[ok], ln[ok]
        nrm = np.c_[-d[:, 1], d[:, 0]] / ln[:, None]
        # (iterations, N) distances of every point to every hypothesis line
        dist = np.abs(nrm @ pts.T - np.sum(nrm * pts[a], axis=1)[:, None])
        counts = (dist <= inlier_m).sum(axis=1)
        best = int(np.argmax(counts))
        inl = dist[best] <= inlier_m
        found = None
        for _refit in range(2):
            if inl.sum() < 2:
                break
            c, u = _tls(pts[inl])
            n = np.array([-u[1], u[0]])
            inl = np.abs((pts - c) @ n) <= inlier_m
        if inl.sum() >= min_points:
            c, u = _tls(pts[inl])
            t = (pts[inl] - c) @ u
            order = np.argsort(t)
            ts = t[order]
            gaps = np.flatnonzero(np.diff(ts) > max_gap_m)
            bounds = np.r_[0, gaps + 1, len(ts)]
            run = int(np.argmax(np.diff(bounds)))
            sel_local = order[bounds[run]:bounds[run + 1]]
            idx_inl = np.flatnonzero(inl)[sel_local]
            if len(idx_inl) >= min_points:
                c, u = _tls(pts[idx_inl])
                if u[0] < 0 or (u[0] == 0 and u[1] < 0):
                    u = -u                           # a canonical direction (lines are undirected)
                n = np.array([-u[1], u[0]])
                t = (pts[idx_inl] - c) @ u
                rms = float(np.sqrt(np.mean(((pts[idx_inl] - c) @ n) ** 2)))
                # Straightness: the sagitta of a parabola fitted across the run. A sonar arc (radius =
                # the range, 1-2 m) is curved; a wall is not.
                dn = (pts[idx_inl] - c) @ n
                half = 0.5 * (t.max() - t.min())
                sag = abs(np.polyfit(t, dn, 2)[0]) * half ** 2 if len(t) >= 3 else 0.0
                if t.max() - t.min() >= min_length_m and sag <= max_sagitta_m:
                    found = Line(c, u, float(t.min()), float(t.max()), len(idx_inl), max(rms, 1e-3))
                remove = np.zeros(len(pts), dtype=bool)
                remove[idx_inl] = True
                pts = pts[~remove]
        if found is None:
            if inl.sum() < min_points:
                break
            continue
        out.append(found)
    return out


@dataclass
class LineMatch:
    """The relative pose ``a_T_b`` that lines of submap b (frame b) and submap a (frame a) give."""

    ok: bool
    pose: np.ndarray               # (3,) a_T_b
    covariance: np.ndarray         # (3, 3) over (x, y, yaw) in frame a (the "target" frame)
    pairs: int = 0
    reason: str = ""


def _wrap_half(a: np.ndarray | float) -> np.ndarray | float:
    """Angles of undirected lines: wrapped to [-pi/2, pi/2)."""
    return (np.asarray(a) + np.pi / 2) % np.pi - np.pi / 2


def match_lines(lines_a: list[Line], lines_b: list[Line], guess: np.ndarray, max_angle_rad: float = 0.05,
                max_offset_m: float = 0.15, max_gap_m: float = 1.0, offset_floor_m: float = 0.02,
                along_sigma_m: float = 1.0, sigma_scale: float = 1.0) -> LineMatch:
    """Pair the lines of b (moved by ``guess`` = a_T_b) with collinear lines of a and measure a_T_b.

    A pair: directions within ``max_angle_rad``, offset across a's line below ``max_offset_m``, extents
    along a's line overlapping or apart by at most ``max_gap_m``; each line of b pairs with the nearest
    such line of a. The yaw is the guess corrected by the weighted mean direction difference (weights
    1 / (sigma_a^2 + sigma_b^2)); the translation is then corrected along the pairs' normals (least
    squares); along a direction no pair constrains (one corridor wall, or two parallel ones) the
    variance is ``along_sigma_m`` squared. Translation variance across: the offset's own
    (``offset_floor_m``) plus the yaw's through the lever arm from b's origin to the pair.
    ``sigma_scale`` multiplies the lines' direction sigmas: the points of one sonar arc are not
    independent (neighbouring cells of one reading), so the least-squares sigma is optimistic.
    """
    guess = np.asarray(guess, dtype=float)
    nofit = LineMatch(False, guess.copy(), np.full((3, 3), np.nan))
    if not lines_a or not lines_b:
        nofit.reason = "no_lines"
        return nofit
    moved = [lb.transformed(guess) for lb in lines_b]
    pairs = []
    for ib, lb in enumerate(moved):
        best = None
        for la in lines_a:
            dth = float(_wrap_half(lb.angle - la.angle))
            if abs(dth) > max_angle_rad:
                continue
            n = np.array([-la.direction[1], la.direction[0]])
            off = float((lb.centroid - la.centroid) @ n)
            if abs(off) > max_offset_m:
                continue
            ends = [(lb.centroid + t * lb.direction - la.centroid) @ la.direction for t in (lb.t_min, lb.t_max)]
            lo, hi = min(ends), max(ends)
            gap = max(lo - la.t_max, la.t_min - hi, 0.0)
            if gap > max_gap_m:
                continue
            if best is None or abs(off) < abs(best[2]):
                best = (la, ib, off, dth)
        if best is not None:
            pairs.append(best)
    if not pairs:
        nofit.reason = "no_collinear_pair"
        return nofit
    var = sigma_scale ** 2 * np.array([la.sigma_angle_rad ** 2 + lines_b[ib].sigma_angle_rad ** 2
                                       for la, ib, _, _ in pairs])
    w = 1.0 / var
    dth = float(np.sum(w * np.array([p[3] for p in pairs])) / np.sum(w))
    yaw = guess[2] - dth
    var_yaw = float(1.0 / np.sum(w))
    # Offsets across, after the yaw correction (rotate b's lines about b's origin, i.e. about the guess
    # translation in frame a).
    pose = np.array([guess[0], guess[1], yaw])
    info = np.zeros((2, 2))
    rhs = np.zeros(2)
    for la, ib, _, _ in pairs:
        lb = lines_b[ib].transformed(pose)
        n = np.array([-la.direction[1], la.direction[0]])
        off = float((lb.centroid - la.centroid) @ n)
        lever = float(np.hypot(*(lb.centroid - pose[:2])))
        v = offset_floor_m ** 2 + (lever ** 2) * var_yaw
        info += np.outer(n, n) / v
        rhs += n * (-off) / v
    info += np.eye(2) / along_sigma_m ** 2
    dt = np.linalg.solve(info, rhs)
    pose[:2] += dt
    cov = np.zeros((3, 3))
    cov[:2, :2] = np.linalg.inv(info)
    cov[2, 2] = var_yaw
    return LineMatch(True, pose, cov, pairs=len(pairs))
