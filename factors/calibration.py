"""Odometry calibration as variables of the factor graph: heading drift per metre, distance and rotation scale.

Model. Wheel odometry reports, per sample step i, a body-frame increment u_i = (tx_i, ty_i, w_i) (the relative
pose between consecutive odometry samples) of length d_i = |(tx_i, ty_i)|. Its systematic errors are taken
to be, to first order, those of a differential drive (Borenstein & Feng's UMBmark): unequal wheel diameters
turn a straight drive into an arc of constant curvature (a heading error proportional to distance), a wrong
mean diameter scales every distance, a wrong wheelbase scales every rotation. The calibration vector

    c = (b, s, e):  b  heading drift correction [rad/m]  (index DRIFT)
                    s  distance scale correction [-]     (index DISTANCE_SCALE; 0 = none)
                    e  rotation scale correction [-]     (index ROTATION_SCALE; 0 = none)

maps every odometry step to the true one:

    u_i^c = ((1 + s) tx_i, (1 + s) ty_i, (1 + e) w_i + b d_i).

``b`` has the sign and meaning of the graph back-end's ``odometry_yaw_bias_rad_per_m`` (what is *added* to
the heading per metre of odometry path; ``correct_odometry`` with c = (b, 0, 0) is the back-end's
``correct_yaw_bias`` up to the midpoint rule below). The parametrisation is chosen because (1) c = 0 is
the raw odometry, so a zero-mean prior means "trust the odometry"; (2) the three effects are independent
physical causes and stay separable (b acts per metre, e per radian, s on lengths only; measured: a course
turning one way only still separates them); (3) the heading of a segment is *linear* in c and the
translation is a smooth function of two angles, which makes the factor cheap (below). A common wheel
diameter error scales rotations too; e then absorbs it with the wheelbase error, which is why e is a free
rotation scale rather than a wheelbase.

Segment prediction. Between two anchors the raw odometry has headings Theta_i (unwrapped, relative to the
earlier anchor, at the start of step i), path S_i (from the earlier anchor to the start of step i) and
world-in-anchor steps w_i = exp(j Theta_i) (tx_i + j ty_i) (complex notation). Composing the calibrated steps:

    heading  phi  = (1 + e) Theta_N + b S_N                                   (exact, linear in c)
    position T_c  = (1 + s) sum_i exp(j (e Theta_i + b S_i)) w_i               (exact)

The exponential is expanded to ``order`` (default 4) around c = 0, so that T_c is a polynomial in (b, e)
whose coefficients are the segment's moments M_pq = sum_i Theta_i^p S_i^q w_i, p + q <= order (15 complex
numbers): evaluating the factor costs a 15-term polynomial whatever the number of samples. Truncation
error ~ |a|^(order+1) / (order+1)! * d with |a| = |e Theta + b S| the largest correction angle, measured
against composing every step: 2.5 m straight at 3 deg/m (a = 0.13 rad): 1.3e-7 m (order 4); an extreme
10 deg/m and e = 0.1 on a 2.5 m, 1.6 rad arc: 0.26 mm (order 4; 2.5 mm at order 3, 0.02 mm at order 5).

Within one odometry step the correction (e w_i + b d_i) accrues along the step, so its chord turns by half
of it: Theta_i and S_i above are taken at the step's midpoint (Theta_i + w_i / 2, S_i + d_i / 2). This
makes the discrete model converge to the continuous one as O(step^2); the left-point rule (the graph
back-end's ``correct_yaw_bias``) is off by b/2 * d * step (1.6 mm on 2.5 m at 3 deg/m with 2.5 cm steps).

Two ways to get the moments:
- ``segments_from_odometry``: from the odometry samples between the anchors (exact up to the truncation);
- ``segments_from_increments``: from the raw increment z, path length d and absolute rotation alone,
  taking the segment to be an arc of constant curvature (the moments of the arc with the net heading change
  over the path, rotated and scaled so that M_00 is the actual chord z). Exact (to the truncation) for
  straight segments and arcs. Its error is where the turning happens along the path; measured on 2.5 m
  segments (tests/test_calibration.py ``test_closed_form_error``), b = 3 deg/m: straight 0, 1.6 rad arc 0,
  L (1.25 m, 90 deg turn in place, 1.25 m) 2.6 cm, 1.6 rad turn in place then 2.5 m straight 4.5 cm;
  e = 0.05: L 5.1 cm, turn then straight 10.3 cm. Use the samples when they exist.

``rotation_rad`` (summed absolute rotation) is not needed by either prediction (the heading change is the
net one, exactly); it is kept on the segment for the covariance (``factors.odometry.OdometryNoise``).

Factor. ``calibrated_odometry_factor`` connects Pose2 X_{k-1}, Pose2 X_k and the calibration Vector C with
error Logmap(z_c(C)^-1 * X_{k-1}^-1 * X_k) (GTSAM's BetweenFactorPose2 error with the measurement z_c(C):
identical to it at C = 0), whitened by the segment's odometry covariance, analytic Jacobians (Pose2
Jacobians from GTSAM, dz_c/dc from the polynomial). ``calibration_prior_factor``: the weak zero-mean prior
(``CalibrationPrior``). It is a Python ``gtsam.CustomFactor``: one linearisation costs about 30 us against
3 us for a BetweenFactorPose2 (14 us of it is CustomFactor's own call overhead), which is why
``PoseGraph.optimize`` defaults to the ``reduced`` solver (plain factors for the pose solves, the
calibrated ones linearised once per round); GTSAM's GNC cannot clone it (``PoseGraph._gnc_calibrated``).

Helpers for the back-end: ``correct_odometry`` (every odometry sample under c: the odometry that
``correct_poses`` must compose the anchors with), ``chain_increments`` (initial poses of new anchors),
``fit_calibration`` / ``fit_calibration_relative`` (c from solved poses held fixed).

Everything here is arrays in, arrays out (and gtsam factors out); no I/O.
"""
from __future__ import annotations

from dataclasses import dataclass
from math import comb, cos, factorial, sin
from typing import Optional, Sequence

import gtsam
import numpy as np

from sonarslam.errors import SonarslamError

DRIFT, DISTANCE_SCALE, ROTATION_SCALE = 0, 1, 2
CALIBRATION_DIM = 3
DEFAULT_ORDER = 4


class CalibrationError(SonarslamError):
    """Raised for malformed calibration inputs (shapes, non-finite values, bad parameters)."""


# --------------------------------------------------------------------------------------------------
# SE(2) helpers on (..., 3) arrays (factors/ does not import pipeline/; same conventions as
# sonarslam.pipeline.recording).

def _wrap(a):
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def _between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, _wrap(b[..., 2] - a[..., 2])], axis=-1)


def _interpolate(t_query: np.ndarray, t: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Linear in x, y and unwrapped yaw, held at the ends (as ``pipeline.recording.interpolate_poses``)."""
    yaw = np.unwrap(poses[:, 2])
    return np.stack([np.interp(t_query, t, poses[:, 0]), np.interp(t_query, t, poses[:, 1]),
                     _wrap(np.interp(t_query, t, yaw))], axis=-1)


def _se2_log(p: np.ndarray) -> np.ndarray:
    """Logmap of (..., 3) poses (GTSAM's Pose2::Logmap, vectorised)."""
    x, y, w = p[..., 0], p[..., 1], _wrap(p[..., 2])
    small = np.abs(w) < 1e-10
    ws = np.where(small, 1.0, w)
    half = 0.5 * ws
    # V^-1 for SE(2): [[a, b], [-b, a]] with a = (w/2) cot(w/2), b = w/2
    a = np.where(small, 1.0, half * np.cos(half) / np.where(small, 1.0, np.sin(half)))
    bb = np.where(small, 0.0, half)
    return np.stack([a * x + bb * y, -bb * x + a * y, w], axis=-1)


# --------------------------------------------------------------------------------------------------
# Prior

@dataclass(frozen=True)
class CalibrationPrior:
    """Zero-mean Gaussian prior on c = (b, s, e). Defaults are weak against every effect seen so far:
    intel's heading drift (about 3.2 deg/m = 0.056 rad/m) is 0.56 sigma of ``drift_sigma_rad_per_m``;
    wheel scale errors of commercial platforms are a few percent (UMBmark reports 0.5-4 %), 1 sigma = 5 %."""
    drift_sigma_rad_per_m: float = 0.1
    distance_scale_sigma: float = 0.05
    rotation_scale_sigma: float = 0.05

    def __post_init__(self) -> None:
        for k, v in self.__dict__.items():
            if not (np.isfinite(v) and v > 0):
                raise CalibrationError(f"CalibrationPrior.{k} must be finite and > 0, got {v}")

    def sigmas(self) -> np.ndarray:
        """(3,) standard deviations in the order (DRIFT, DISTANCE_SCALE, ROTATION_SCALE)."""
        return np.array([self.drift_sigma_rad_per_m, self.distance_scale_sigma, self.rotation_scale_sigma])


def calibration_key(index: int = 0) -> int:
    """GTSAM key of a calibration variable: ``gtsam.symbol('c', index)``."""
    return gtsam.symbol("c", int(index))


def calibration_prior_factor(key_c: int, prior: CalibrationPrior = CalibrationPrior(),
                             mean: Optional[np.ndarray] = None) -> gtsam.PriorFactorVector:
    """Diagonal Gaussian prior on the calibration Vector at ``key_c`` (mean zero unless given)."""
    m = np.zeros(CALIBRATION_DIM) if mean is None else np.asarray(mean, dtype=float).reshape(CALIBRATION_DIM)
    return gtsam.PriorFactorVector(key_c, m, gtsam.noiseModel.Diagonal.Sigmas(prior.sigmas()))


# --------------------------------------------------------------------------------------------------
# Segments

def _exponents(order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Monomial exponents (p of e, q of b) for p + q <= order, and the series coefficient of each:
    j^n / n! * binom(n, p) with n = p + q (the expansion of exp(j (e Theta + b S)))."""
    p, q, coef = [], [], []
    for n in range(order + 1):
        for pp in range(n + 1):
            p.append(pp)
            q.append(n - pp)
            coef.append((1j ** n) / factorial(n) * comb(n, pp))
    return np.array(p), np.array(q), np.array(coef, dtype=complex)


@dataclass(frozen=True)
class OdometrySegments:
    """K odometry segments between consecutive anchors, ready for prediction under a calibration.

    z            (K, 3) raw odometry increment in the earlier anchor's frame [m, m, rad]; z[:, 2] is the
                 net (unwrapped) heading change, equal to the wrapped one for |change| < pi
    distance_m   (K,) odometry path length of each segment
    rotation_rad (K,) summed absolute heading change
    coeffs       (K, T) complex: series coefficient times moment M_pq for each monomial e^p b^q
    p, q         (T,) exponents; ``order`` = max p + q
    exact        (K,) bool: moments from samples (True) or from the arc model (False)
    """
    z: np.ndarray
    distance_m: np.ndarray
    rotation_rad: np.ndarray
    coeffs: np.ndarray
    p: np.ndarray
    q: np.ndarray
    order: int
    exact: np.ndarray

    def __len__(self) -> int:
        return len(self.z)

    def __getitem__(self, k) -> "OdometrySegments":
        """Segments ``k`` (an int gives a batch of one)."""
        sl = slice(k, k + 1) if isinstance(k, (int, np.integer)) else k
        return OdometrySegments(self.z[sl], self.distance_m[sl], self.rotation_rad[sl], self.coeffs[sl],
                                self.p, self.q, self.order, self.exact[sl])


def concatenate_segments(parts: Sequence[OdometrySegments]) -> OdometrySegments:
    """One batch of the segments of ``parts`` (all of the same ``order``), in order."""
    if not parts:
        raise CalibrationError("concatenate_segments needs at least one batch")
    if len({p.order for p in parts}) != 1:
        raise CalibrationError(f"segments of different series orders: {sorted({p.order for p in parts})}")
    return OdometrySegments(np.concatenate([p.z for p in parts]), np.concatenate([p.distance_m for p in parts]),
                            np.concatenate([p.rotation_rad for p in parts]),
                            np.concatenate([p.coeffs for p in parts]), parts[0].p, parts[0].q, parts[0].order,
                            np.concatenate([p.exact for p in parts]))


def _check_order(order: int) -> int:
    if not (isinstance(order, (int, np.integer)) and 1 <= order <= 8):
        raise CalibrationError(f"order must be an integer in 1..8, got {order!r}")
    return int(order)


def segments_from_samples(samples: Sequence[np.ndarray], order: int = DEFAULT_ORDER) -> OdometrySegments:
    """Segments from their odometry samples: ``samples[k]`` is (M_k, 3), M_k >= 2, odometry poses from the
    earlier anchor (first row) to the later anchor (last row), in any common frame."""
    order = _check_order(order)
    p, q, coef = _exponents(order)
    K = len(samples)
    z = np.zeros((K, 3))
    dist = np.zeros(K)
    rot = np.zeros(K)
    coeffs = np.zeros((K, len(p)), dtype=complex)
    for k, smp in enumerate(samples):
        smp = np.asarray(smp, dtype=float)
        if smp.ndim != 2 or smp.shape[1] != 3 or len(smp) < 2 or not np.all(np.isfinite(smp)):
            raise CalibrationError(f"segment {k}: samples must be finite (M, 3) with M >= 2, got shape "
                                   f"{smp.shape}")
        u = _between(smp[:-1], smp[1:])
        d = np.hypot(u[:, 0], u[:, 1])
        th = np.r_[0.0, np.cumsum(u[:, 2])]                    # heading at each sample, unwrapped
        s = np.r_[0.0, np.cumsum(d)]
        w = np.exp(1j * th[:-1]) * (u[:, 0] + 1j * u[:, 1])      # steps in the earlier anchor's frame
        th0, s0 = th[:-1] + 0.5 * u[:, 2], s[:-1] + 0.5 * d      # the step's midpoint (module docstring)
        coeffs[k] = coef * ((th0[:, None] ** p * s0[:, None] ** q) * w[:, None]).sum(axis=0)
        tz = np.sum(w)
        z[k] = (tz.real, tz.imag, th[-1])
        dist[k] = s[-1]
        rot[k] = np.sum(np.abs(u[:, 2]))
    return OdometrySegments(z, dist, rot, coeffs, p, q, order, np.ones(K, dtype=bool))


def segments_from_odometry(odom_t: np.ndarray, odom_pose: np.ndarray, t_anchor: np.ndarray,
                           order: int = DEFAULT_ORDER) -> OdometrySegments:
    """The K = len(t_anchor) - 1 segments between consecutive anchor stamps ``t_anchor`` (increasing) of the
    odometry (``odom_t`` (N,) increasing, ``odom_pose`` (N, 3)): each one's samples are the odometry
    interpolated at its two anchor stamps (as the back-end's anchors are) and every sample in between."""
    odom_t = np.asarray(odom_t, dtype=float)
    odom_pose = np.asarray(odom_pose, dtype=float)
    t_anchor = np.asarray(t_anchor, dtype=float)
    if odom_pose.ndim != 2 or odom_pose.shape[1] != 3 or len(odom_t) != len(odom_pose) or len(odom_t) < 1:
        raise CalibrationError(f"odometry must be (N,) stamps and (N, 3) poses, got {odom_t.shape} and "
                               f"{odom_pose.shape}")
    if t_anchor.ndim != 1 or np.any(np.diff(t_anchor) < 0):
        raise CalibrationError("t_anchor must be a non-decreasing 1-D array")
    at = _interpolate(t_anchor, odom_t, odom_pose)
    samples = []
    for k in range(len(t_anchor) - 1):
        lo = np.searchsorted(odom_t, t_anchor[k], side="right")
        hi = np.searchsorted(odom_t, t_anchor[k + 1], side="left")
        samples.append(np.vstack([at[k:k + 1], odom_pose[lo:hi], at[k + 1:k + 2]]))
    return segments_from_samples(samples, order)


# Gauss-Legendre nodes on [0, 1] for the arc model's moment integrals (smooth integrands, |phi| <~ 3 rad).
_GL_X, _GL_W = np.polynomial.legendre.leggauss(16)
_GL_U, _GL_W = 0.5 * (_GL_X + 1.0), 0.5 * _GL_W


def segments_from_increments(z: np.ndarray, distance_m: np.ndarray, rotation_rad: np.ndarray,
                             order: int = DEFAULT_ORDER) -> OdometrySegments:
    """Segments from (z (K, 3), path length (K,), absolute rotation (K,)) alone, by the arc model: the
    heading grows uniformly with the path, Theta = z_theta u, S = d u, u in [0, 1], and the moments
    M_pq = z_t * z_theta^p d^q I_{p+q} / I_0 with I_n = int_0^1 u^n exp(j z_theta u) du (scaled so that
    M_00 is the chord z_t). z_theta is taken as given (net change; wrap it yourself if it is not)."""
    order = _check_order(order)
    z = np.atleast_2d(np.asarray(z, dtype=float))
    d = np.atleast_1d(np.asarray(distance_m, dtype=float))
    r = np.atleast_1d(np.asarray(rotation_rad, dtype=float))
    K = len(z)
    if z.shape != (K, 3) or d.shape != (K,) or r.shape != (K,) or not (
            np.all(np.isfinite(z)) and np.all(np.isfinite(d)) and np.all(np.isfinite(r))):
        raise CalibrationError(f"z must be finite (K, 3), distance and rotation (K,), got {z.shape}, "
                               f"{d.shape}, {r.shape}")
    if np.any(d < 0) or np.any(r < 0):
        raise CalibrationError("distance_m and rotation_rad must be >= 0")
    p, q, coef = _exponents(order)
    th = z[:, 2]
    e = np.exp(1j * th[:, None] * _GL_U[None, :])                       # (K, G)
    n = p + q
    I = (e[:, None, :] * _GL_U[None, None, :] ** n[None, :, None]) @ _GL_W   # (K, T): I_{p+q}
    I0 = e @ _GL_W
    zt = z[:, 0] + 1j * z[:, 1]
    # Near a full circle the chord (and I_0) vanish: then the arc's own moments, M_00 = d I_0 ~ z_t.
    scale = np.where(np.abs(I0) > 0.05, zt / np.where(np.abs(I0) > 0.05, I0, 1.0), d)
    M = scale[:, None] * th[:, None] ** p[None, :] * d[:, None] ** q[None, :] * I
    return OdometrySegments(z.copy(), d.copy(), r.copy(), coef[None, :] * M, p, q, order,
                            np.zeros(K, dtype=bool))


# --------------------------------------------------------------------------------------------------
# Prediction

def _check_c(c) -> np.ndarray:
    c = np.asarray(c, dtype=float).reshape(-1)
    if c.shape != (CALIBRATION_DIM,) or not np.all(np.isfinite(c)):
        raise CalibrationError(f"calibration must be 3 finite numbers (b, s, e), got {c}")
    return c


def calibrated_increments(segments: OdometrySegments, c, jacobian: bool = False):
    """The true increments z_c (K, 3) [m, m, rad] the segments' odometry implies under calibration ``c``
    = (b [rad/m], s, e); heading unwrapped. With ``jacobian``: also dz_c/dc (K, 3, 3), rows (x, y, yaw),
    columns (b, s, e)."""
    b, s, e = _check_c(c)
    p, q = segments.p, segments.q
    # Products as multiply-and-sum, not ``@``: a (K, 15) matmul goes to OpenBLAS, whose threads on a
    # loaded 2-core machine took 11 ms for K = 300 against 0.04 ms single-threaded (measured).
    eb = e ** p * b ** q
    T0 = (segments.coeffs * eb).sum(axis=1)                   # (K,) before the distance scale
    out = np.empty((len(segments), 3))
    out[:, 0] = (1.0 + s) * T0.real
    out[:, 1] = (1.0 + s) * T0.imag
    out[:, 2] = (1.0 + e) * segments.z[:, 2] + b * segments.distance_m
    if not jacobian:
        return out
    de = np.where(p > 0, p * e ** np.maximum(p - 1, 0), 0.0) * b ** q
    db = e ** p * np.where(q > 0, q * b ** np.maximum(q - 1, 0), 0.0)
    Tb = (1.0 + s) * (segments.coeffs * db).sum(axis=1)
    Te = (1.0 + s) * (segments.coeffs * de).sum(axis=1)
    J = np.zeros((len(segments), 3, 3))
    J[:, 0, DRIFT], J[:, 1, DRIFT], J[:, 2, DRIFT] = Tb.real, Tb.imag, segments.distance_m
    J[:, 0, DISTANCE_SCALE], J[:, 1, DISTANCE_SCALE] = T0.real, T0.imag
    J[:, 0, ROTATION_SCALE], J[:, 1, ROTATION_SCALE], J[:, 2, ROTATION_SCALE] = Te.real, Te.imag, segments.z[:, 2]
    return out, J


def integrate_increment(samples: np.ndarray, c) -> np.ndarray:
    """Reference: the calibrated increment (3,) of one segment's samples (M, 3) by composing every
    calibrated step (no series). Heading unwrapped."""
    cor = correct_odometry(samples, c, unwrapped=True)
    rel = _between(cor[0], cor[-1])
    return np.array([rel[0], rel[1], cor[-1, 2] - cor[0, 2]])


def correct_odometry(odom_pose: np.ndarray, c, unwrapped: bool = False) -> np.ndarray:
    """Raw odometry (N, 3) re-integrated step by step under calibration ``c`` (see the module docstring),
    from the same first pose; yaw wrapped to [-pi, pi) unless ``unwrapped``. c = 0 returns the input.

    The calibrated odometry since any sample is the calibrated odometry of the steps since it, so the
    back-end's ``correct_poses`` can compose anchors with ``between(corrected[anchor], corrected[t])``."""
    b, s, e = _check_c(c)
    o = np.asarray(odom_pose, dtype=float)
    if o.ndim != 2 or o.shape[1] != 3:
        raise CalibrationError(f"odometry must be (N, 3), got {o.shape}")
    if len(o) < 2:
        return o.copy()
    u = _between(o[:-1], o[1:])
    d = np.hypot(u[:, 0], u[:, 1])
    dphi = (1.0 + e) * u[:, 2] + b * d
    phi = o[0, 2] + np.r_[0.0, np.cumsum(dphi)]                           # heading at each sample
    # the chord of a step turns by half the step's heading correction (midpoint rule)
    chord = phi[:-1] + 0.5 * (dphi - u[:, 2])
    cp, sp = np.cos(chord), np.sin(chord)
    step = (1.0 + s) * np.stack([cp * u[:, 0] - sp * u[:, 1], sp * u[:, 0] + cp * u[:, 1]], axis=-1)
    out = np.empty_like(o)
    out[0, :2] = o[0, :2]
    out[1:, :2] = o[0, :2] + np.cumsum(step, axis=0)
    out[:, 2] = phi if unwrapped else _wrap(phi)
    return out


def chain_increments(start: np.ndarray, segments: OdometrySegments, c) -> np.ndarray:
    """(K+1, 3) poses: ``start`` (3,) composed with the K segments' calibrated increments in turn (the
    initial values of new anchors, from the last solved one and the current calibration)."""
    start = np.asarray(start, dtype=float).reshape(3)
    z = calibrated_increments(segments, c)
    out = np.empty((len(z) + 1, 3))
    out[0] = start
    # compose in sequence, vectorised: headings are cumulative sums, translations rotated by them
    phi = start[2] + np.r_[0.0, np.cumsum(z[:, 2])]
    cp, sp = np.cos(phi[:-1]), np.sin(phi[:-1])
    out[1:, 0] = start[0] + np.cumsum(cp * z[:, 0] - sp * z[:, 1])
    out[1:, 1] = start[1] + np.cumsum(sp * z[:, 0] + cp * z[:, 1])
    out[:, 2] = _wrap(phi)
    return out


# --------------------------------------------------------------------------------------------------
# Factor

def _noise(cov: np.ndarray):
    cov = np.asarray(cov, dtype=float)
    if cov.shape != (3, 3) or not np.all(np.isfinite(cov)) or np.linalg.eigvalsh(0.5 * (cov + cov.T)).min() <= 0:
        raise CalibrationError(f"segment covariance must be a finite positive definite 3x3 matrix, got {cov}")
    return gtsam.noiseModel.Gaussian.Covariance(0.5 * (cov + cov.T))


def calibrated_odometry_factor(key_i: int, key_j: int, key_c: int, segment: OdometrySegments,
                               covariance: np.ndarray, noise_model=None) -> gtsam.CustomFactor:
    """Factor on Pose2 ``key_i`` (earlier anchor), Pose2 ``key_j`` and the calibration Vector ``key_c``:
    error Logmap(z_c(c)^-1 X_i^-1 X_j), whitened by ``covariance`` (3x3, GTSAM tangent order x, y, yaw)
    or by ``noise_model`` if given (e.g. a robust one). ``segment``: a batch of one (``segments[k]``)."""
    if len(segment) != 1:
        raise CalibrationError(f"calibrated_odometry_factor takes one segment, got {len(segment)}")
    model = noise_model if noise_model is not None else _noise(covariance)
    # The callback runs at every linearisation: the series as E^T C B with C[p, q] the coefficient of
    # e^p b^q and E, B the power vectors, the derivatives through the precomputed Cb, Ce (a Python loop
    # over the 15 terms cost 22 us of the 77 us a call took, measured; this form about 6 us: 30 us per
    # linearisation on an idle machine, of which 14 us is CustomFactor's own call overhead).
    order = segment.order
    C = np.zeros((order + 1, order + 1), dtype=complex)
    C[segment.p, segment.q] = segment.coeffs[0]
    powers = np.arange(order + 1, dtype=float)
    Cb = C[:, 1:] * powers[1:]              # d/db: column q-1 holds q C[:, q]
    Ce = C[1:, :] * powers[1:, None]        # d/de: row p-1 holds p C[p, :]
    zth, dist = float(segment.z[0, 2]), float(segment.distance_m[0])
    H1 = np.zeros((3, 3))
    H2 = np.zeros((3, 3))
    Hz = np.zeros((3, 3))
    Hh = np.zeros((3, 3))
    Jz = np.zeros((3, 3))                   # dz_c/dc as a right perturbation of z_c; its last row is fixed
    Jz[2, 0], Jz[2, 2] = dist, zth

    # What depends on the calibration alone (the measurement Z and dz_c/dc) is kept for the last
    # calibration seen (compared by its bytes): the reduced solver evaluates every factor at one c twice
    # (the cost, then the linearisation), and the same numbers need not be made again.
    last = [None, None, None, None, None, None, False]   # c bytes, E, B, T0, k, phi & Z, Jz filled

    def error(this, values, H):
        xi = values.atPose2(key_i)
        xj = values.atPose2(key_j)
        cv = values.atVector(key_c)
        key = cv.tobytes()
        if key != last[0]:
            b, s, e = cv.tolist()
            E = e ** powers
            B = b ** powers
            T0 = complex(E @ (C @ B))
            k = 1.0 + s
            phi = (1.0 + e) * zth + b * dist
            last[:] = [key, E, B, T0, k, (phi, gtsam.Pose2(k * T0.real, k * T0.imag, phi)), False]
        Z = last[5][1]
        if H is None:
            return Z.localCoordinates(xi.between(xj))
        hx = xi.between(xj, H1, H2)
        err = Z.localCoordinates(hx, Hz, Hh)
        if not last[6]:
            E, B, T0, k, phi = last[1], last[2], last[3], last[4], last[5][0]
            Tb = k * complex(E @ (Cb @ B[:-1]))
            Te = k * complex(E[:-1] @ (Ce @ B))
            # translation derivatives rotated into z_c's frame
            cph, sph = cos(phi), sin(phi)
            Jz[0, 0], Jz[1, 0] = cph * Tb.real + sph * Tb.imag, -sph * Tb.real + cph * Tb.imag
            Jz[0, 1], Jz[1, 1] = cph * T0.real + sph * T0.imag, -sph * T0.real + cph * T0.imag
            Jz[0, 2], Jz[1, 2] = cph * Te.real + sph * Te.imag, -sph * Te.real + cph * Te.imag
            last[6] = True
        H[0] = Hh @ H1
        H[1] = Hh @ H2                      # (H2 is the identity for Pose2.between)
        H[2] = Hz @ Jz
        return err

    return gtsam.CustomFactor(model, [key_i, key_j, key_c], error)


# --------------------------------------------------------------------------------------------------
# Calibration from solved anchors (the alternating scheme's second half)

def fit_calibration(anchors: np.ndarray, segments: OdometrySegments, covariances: np.ndarray,
                    prior: CalibrationPrior = CalibrationPrior(), c0=None, iterations: int = 5
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The calibration that best explains solved anchor poses ``anchors`` (K+1, 3) given the K segments
    between consecutive ones (``fit_calibration_relative`` with their relative poses)."""
    anchors = np.asarray(anchors, dtype=float)
    if anchors.shape != (len(segments) + 1, 3):
        raise CalibrationError(f"anchors must be ({len(segments) + 1}, 3) for {len(segments)} segments, "
                               f"got {anchors.shape}")
    return fit_calibration_relative(_between(anchors[:-1], anchors[1:]), segments, covariances, prior, c0,
                                    iterations)


def fit_calibration_relative(relative: np.ndarray, segments: OdometrySegments, covariances: np.ndarray,
                             prior: CalibrationPrior = CalibrationPrior(), c0=None, iterations: int = 5
                             ) -> tuple[np.ndarray, np.ndarray]:
    """The calibration c that minimises sum_k |Logmap(z_c_k^-1 relative_k)|^2_{cov_k} + the prior, poses
    held fixed: Gauss-Newton from ``c0`` (default 0), vectorised over the segments. ``relative`` (K, 3):
    the solved relative pose each segment should explain; ``covariances`` (K, 3, 3). This is the odometry
    part of the joint cost, so alternating it with a pose solve at fixed c converges to the joint optimum.
    Returns (c (3,), covariance of c (3, 3) with the poses held fixed)."""
    rel = np.asarray(relative, dtype=float)
    K = len(segments)
    if rel.shape != (K, 3) or not np.all(np.isfinite(rel)):
        raise CalibrationError(f"relative must be finite ({K}, 3), got {rel.shape}")
    cov = np.asarray(covariances, dtype=float)
    if cov.shape != (K, 3, 3):
        raise CalibrationError(f"covariances must be ({K}, 3, 3), got {cov.shape}")
    L = np.linalg.cholesky(np.linalg.inv(cov))          # information = L L^T: whitened r = L^T r
    c = np.zeros(3) if c0 is None else _check_c(c0).copy()
    w2 = 1.0 / prior.sigmas() ** 2

    def residual(cc):
        r = _se2_log(_between(calibrated_increments(segments, cc), rel))
        return np.einsum("kji,kj->ki", L, r).reshape(-1)

    A = np.diag(w2)
    h = 1e-7
    for _ in range(iterations):
        r0 = residual(c)
        J = np.stack([(residual(c + h * np.eye(3)[a]) - r0) / h for a in range(3)], axis=1)
        A = np.einsum("ki,kj->ij", J, J) + np.diag(w2)       # einsum: no BLAS threads (see above)
        step = -np.linalg.solve(A, np.einsum("ki,k->i", J, r0) + w2 * c)
        c = c + step
        if np.max(np.abs(step) * np.sqrt(w2)) < 1e-10:
            break
    return c, np.linalg.inv(A)
