"""The compiled fusion kernel (numba): readings -> summed log-odds on a dense block of the lattice.

Imported lazily by ``fusion.py`` (numba's import and loading the cached machine code cost a few tenths of a
second that a run which never fuses should not pay).

Enumeration: instead of every cell of a cone's bounding box (the numpy model), each row of the box is cut
analytically to the span where the row's line meets the sector (the disk of radius ``reach`` intersected
with the half-planes of the cone's two edges; convex since beta < pi/2), widened by 1 um so that rounding
can never drop a cell the numpy model keeps. Every cell of the span is classified as the numpy model does.

Evaluation, two paths per cell:
- fast (vectorised by LLVM, no libm calls): r = sqrt(dx^2 + dy^2); alpha = atan2 of the cell in the
  sensor frame by a degree-9 polynomial after the usual octant reduction (|error| < 3e-16); the log-odds
  ln(p / (1 - p)) by splitting p and 1 - p into mantissa and exponent (bit casts) and a degree-6
  polynomial of 2 atanh on the mantissa ratio (|error| < 3e-16). Increments agree with the numpy model
  to ~1e-14.
- exact (scalar, libm, the numpy model's expressions in its order): for the few cells within 1e-9 of a
  discontinuity of the model (cone edge alpha = beta, r = reach, r = s - w, P = 0 where the cell stops
  being touched, and the cell at the sensor itself), so that the fast path's rounding cannot put a cell in another region than the numpy
  model does. Its increment is added right after the fast ones of the same reading: each cell still
  receives its increments in reading order.

Threads: row j of the block is handled by thread ``j mod T``; every thread walks all readings in order, so
each cell receives its increments in reading order whatever T is: the result does not depend on the number
of threads (bit for bit).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange, types
from numba.extending import intrinsic

_TWO_PI = 2.0 * math.pi
_SPAN_SLACK_M = 1e-6        # rows' analytic spans widened by this much (>> rounding, << a cell)
_EDGE = 1e-9                # cells this close (rad, m, or in P) to a discontinuity take the exact path
_TAN_PI_8 = math.tan(math.pi / 8.0)
_TAN_3PI_8 = math.tan(3.0 * math.pi / 8.0)
_PI_2 = 0.5 * math.pi
_PI_4 = 0.25 * math.pi
_SQRT2 = math.sqrt(2.0)
_LN2 = math.log(2.0)
# atan(x) = x + x z A(z), z = x^2, |x| <= tan(pi/8): Chebyshev fit of (atan(x)/x - 1)/z, max error 7e-17
_A0, _A1, _A2, _A3, _A4 = (-0.3333333333333118, 0.19999999999172588, -0.14285714191749208,
                           0.11111106173887958, -0.09090765184903149)
_A5, _A6, _A7, _A8, _A9 = (0.07689759912675671, -0.06638007015069049, 0.056745155944818354,
                           -0.043032704038523745, 0.02054192647258299)
# 2 atanh(s) = s (2 + z B(z)), z = s^2, |s| <= (sqrt2 - 1)/(sqrt2 + 1): max error 1.1e-16
_B0, _B1, _B2, _B3, _B4, _B5, _B6 = (0.6666666666665533, 0.4000000001072187, 0.285714256849866,
                                     0.22222553654133037, 0.18163497585567892, 0.15858686355794896,
                                     0.09108642935085241)
_MANT = 0x000FFFFFFFFFFFFF
_ONE_BITS = 0x3FF0000000000000

# Fast-path flags: no NaN or inf reaches these expressions (u > 0 is substituted before dividing);
# 'contract' lets LLVM use FMA (differences of an ulp, inside the stated error).
_FAST = {"nnan", "ninf", "nsz", "contract"}


@intrinsic
def _f64_bits(typingctx, x):
    """The IEEE-754 bits of a float64 as int64 (a bit cast, free)."""
    sig = types.int64(types.float64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.int64))
    return sig, codegen


@intrinsic
def _bits_f64(typingctx, x):
    """The float64 whose IEEE-754 bits are the int64 ``x``."""
    sig = types.float64(types.int64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.float64))
    return sig, codegen


@njit(cache=True, nogil=True, inline="always")
def _row_span(x, dy, reach, n1x, n1y, n2x, n2y, c):
    """(lo, hi) float cell-index bounds of the centres of row ``dy`` that may lie in the sector."""
    h2 = reach * reach - dy * dy
    if h2 < 0.0:
        # |dy| > reach: the row misses the disk (unless by rounding: keep a span of zero width then)
        if abs(dy) - reach > _SPAN_SLACK_M:
            return 1.0, 0.0
        h2 = 0.0
    h = math.sqrt(h2)
    xa = -h
    xb = h
    # half-plane n . d <= 0 for d = (dx, dy): n_x dx <= -n_y dy
    for k in range(2):
        nx_ = n1x if k == 0 else n2x
        ny_ = n1y if k == 0 else n2y
        if nx_ > 1e-9:
            xb = min(xb, -ny_ * dy / nx_)
        elif nx_ < -1e-9:
            xa = max(xa, -ny_ * dy / nx_)
        # |n_x| tiny: the edge is nearly parallel to the row; no bound (a superset is always safe)
    xa -= _SPAN_SLACK_M
    xb += _SPAN_SLACK_M
    if xa > xb:
        return 1.0, 0.0
    return (x + xa) / c - 0.5, (x + xb) / c - 0.5


@njit(cache=True, nogil=True)
def _cell_exact(i, dy, c, xk, yaw, b, Rk, sk, rk, ek, fo, w, max_occupied, lo_p, hi_p):
    """One cell's increment with the numpy model's expressions, before any free weight (0.0: the cell is
    not touched)."""
    dx = (i + 0.5) * c - xk
    r = math.hypot(dx, dy)
    alpha = abs((math.atan2(dy, dx) - yaw + math.pi) % _TWO_PI - math.pi)
    if alpha > b or r > rk:
        return 0.0
    reg1 = False
    if ek:
        reg1 = abs(r - sk) <= w
        if not reg1 and not (r < sk - w):
            return 0.0
    if reg1 and fo:
        return 0.0
    P = ((Rk - r) / Rk + (b - alpha) / b) * 0.5
    P = min(max(P, 0.0), 1.0)
    if reg1:
        p = 0.5 + 0.5 * P * max_occupied
    else:
        p = 0.5 - 0.5 * P
    p = min(max(p, lo_p), hi_p)
    return math.log(p) - math.log1p(-p)


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def _row_fast(orow, flag, ia, ncell, c, xk, dy, cy, sy, b, inv_b, Rk, inv_R, sk, rk, ek, fo, w,
              max_occupied, lo_p, hi_p, free_weight):
    """Fast path over cells ia .. ia + ncell - 1 of one row: adds the certain increments to orow[k]
    (1-D contiguous views: what LLVM vectorises), marks in ``flag[k]`` the cells near a discontinuity (not added), and returns
    (first, last) k that received a non-zero increment (first > last: none) and the number flagged."""
    dy2 = dy * dy
    dycy = dy * cy
    dysy = dy * sy
    s_lo = sk - w                  # region 2 below, region 1 from here (echo readings)
    kmin = ncell
    kmax = -1
    nflag = 0
    for k in range(ncell):
        dx = (np.float64(ia + k) + 0.5) * c - xk
        r = math.sqrt(dx * dx + dy2)
        u = dx * cy + dysy
        v = abs(dycy - dx * sy)
        pos = u > 0.0
        us = u if pos else 1.0
        # alpha = atan2(v, us), v >= 0, us > 0: octant reduction, one division
        big = v > _TAN_3PI_8 * us
        mid = v > _TAN_PI_8 * us
        num = -us if big else (v - us if mid else v)
        den = v if big else (v + us if mid else us)
        xr = num / den
        z = xr * xr
        a = _A9
        a = a * z + _A8
        a = a * z + _A7
        a = a * z + _A6
        a = a * z + _A5
        a = a * z + _A4
        a = a * z + _A3
        a = a * z + _A2
        a = a * z + _A1
        a = a * z + _A0
        alpha = (_PI_2 if big else (_PI_4 if mid else 0.0)) + (xr + xr * z * a)
        inside = pos & (alpha <= b) & (r <= rk)
        reg1 = ek & (abs(r - sk) <= w)
        reg2 = (not ek) | (r < s_lo)
        keep = inside & (reg1 | reg2) & (not (reg1 & fo))
        Praw = ((Rk - r) * inv_R + (b - alpha) * inv_b) * 0.5
        P = min(max(Praw, 0.0), 1.0)
        p = 0.5 + 0.5 * P * max_occupied if reg1 else 0.5 - 0.5 * P
        p = min(max(p, lo_p), hi_p)
        q = 1.0 - p
        # ln(p / q): p = mp 2^ep, q = mq 2^eq, mantissas in [1, 2); ratio brought into [1/sqrt2, sqrt2]
        bp = _f64_bits(p)
        bq = _f64_bits(q)
        mp = _bits_f64((bp & _MANT) | _ONE_BITS)
        mq = _bits_f64((bq & _MANT) | _ONE_BITS)
        e = np.float64((bp >> 52) - (bq >> 52))
        hi = mp > _SQRT2 * mq
        lo = mq > _SQRT2 * mp
        mq2 = mq * 2.0 if hi else mq
        mp2 = mp * 2.0 if lo else mp
        e = e + 1.0 if hi else (e - 1.0 if lo else e)
        sv = (mp2 - mq2) / (mp2 + mq2)
        zz = sv * sv
        bb = _B6
        bb = bb * zz + _B5
        bb = bb * zz + _B4
        bb = bb * zz + _B3
        bb = bb * zz + _B2
        bb = bb * zz + _B1
        bb = bb * zz + _B0
        dl = sv * (2.0 + zz * bb) + e * _LN2
        near = pos & (alpha <= b + _EDGE) & (r <= rk + _EDGE) & (
            (abs(alpha - b) < _EDGE) | (abs(r - rk) < _EDGE) | (ek & (abs(r - s_lo) < _EDGE))
            | (abs(Praw) < _EDGE)) | (r < _EDGE)      # r ~ 0: the numpy model's atan2(0, 0) = 0 decides
        hit = keep & (not near) & (dl != 0.0)
        add = (free_weight * dl if dl < 0.0 else dl) if hit else 0.0
        orow[k] += add
        flag[k] = near
        nflag += 1 if near else 0
        kmin = min(kmin, k if hit else ncell)
        kmax = max(kmax, k if hit else -1)
    return kmin, kmax, nflag


@njit(cache=True, nogil=True, parallel=True)
def fuse_kernel(x, y, yaw, s, beta, R, reach, echo, free_only, layer, bi0, bj0, bi1, bj1,
                c, w, max_occupied, p_floor, free_weight, out, oi0, oj0, nthreads):
    """Add every reading's increments into ``out`` (L, ny, nx) whose element [l, 0, 0] is global (oi0, oj0).

    Per reading n: sensor (x, y, yaw)[n], range s[n] (used only if echo[n]), beta, R, reach (s + w for an
    echo, the free range otherwise), free_only[n] (region-1 cells dropped), layer[n] (which of the L
    grids), cone bounding box bi0..bi1 x bj0..bj1 (inclusive, global). Negative increments are multiplied
    by ``free_weight``. Returns (T, 6) int64 per thread: the touched box (i_min, j_min, i_max, j_max)
    (i_min > i_max if the thread touched nothing), the cells evaluated and those that took the exact path.
    """
    n = len(x)
    touched = np.zeros((nthreads, 6), dtype=np.int64)
    lo_p = p_floor
    hi_p = 1.0 - p_floor
    wmax = 1
    for k in range(n):
        wmax = max(wmax, bi1[k] - bi0[k] + 1)
    for t in prange(nthreads):
        flag = np.zeros(wmax, dtype=np.bool_)
        ti0 = np.int64(1) << 62
        tj0 = np.int64(1) << 62
        ti1 = -(np.int64(1) << 62)
        tj1 = -(np.int64(1) << 62)
        for k in range(n):
            xk = x[k]
            yk = y[k]
            yk_yaw = yaw[k]
            b = beta[k]
            Rk = R[k]
            sk = s[k]
            rk = reach[k]
            ek = echo[k]
            fo = free_only[k]
            lk = layer[k]
            cy = math.cos(yk_yaw)
            sy = math.sin(yk_yaw)
            a1 = yk_yaw + b
            a2 = yk_yaw - b
            n1x = -math.sin(a1)
            n1y = math.cos(a1)
            n2x = math.sin(a2)
            n2y = -math.cos(a2)
            inv_b = 1.0 / b
            inv_R = 1.0 / Rk
            j_first = bj0[k]
            j = j_first + ((t - j_first) % nthreads)     # this thread's first row of the box
            while j <= bj1[k]:
                dy = (j + 0.5) * c - yk
                flo, fhi = _row_span(xk, dy, rk, n1x, n1y, n2x, n2y, c)
                if flo <= fhi:
                    ia = max(bi0[k], np.int64(math.ceil(flo)))
                    ib = min(bi1[k], np.int64(math.floor(fhi)))
                    if ia <= ib:
                        ncell = ib - ia + 1
                        row = j - oj0
                        col0 = ia - oi0
                        orow = out[lk, row, col0:col0 + ncell]
                        kmin, kmax, nflag = _row_fast(orow, flag[:ncell], ia, ncell, c, xk, dy, cy, sy, b,
                                                      inv_b, Rk, inv_R, sk, rk, ek, fo, w, max_occupied,
                                                      lo_p, hi_p, free_weight)
                        touched[t, 4] += ncell
                        touched[t, 5] += nflag
                        if nflag:
                            for kk in range(ncell):
                                if flag[kk]:
                                    dl = _cell_exact(ia + kk, dy, c, xk, yk_yaw, b, Rk, sk, rk, ek, fo, w,
                                                     max_occupied, lo_p, hi_p)
                                    if dl != 0.0:
                                        orow[kk] += free_weight * dl if dl < 0.0 else dl
                                        kmin = min(kmin, kk)
                                        kmax = max(kmax, kk)
                        if kmin <= kmax:
                            ti0 = min(ti0, ia + kmin)
                            ti1 = max(ti1, ia + kmax)
                            tj0 = min(tj0, j)
                            tj1 = max(tj1, j)
                j += nthreads
        touched[t, 0] = ti0
        touched[t, 1] = tj0
        touched[t, 2] = ti1
        touched[t, 3] = tj1
    return touched
