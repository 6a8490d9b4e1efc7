"""The compiled fusion kernel (numba): readings -> summed log-odds on a dense block of the lattice.

Imported lazily by ``fusion.py`` (numba's import and start-up cost about a second that a run which never
fuses should not pay).

Enumeration: instead of every cell of a cone's bounding box (the numpy model), each line of the box is cut
analytically to the span where it meets the sector (the disk of radius ``reach`` intersected with the
half-planes of the cone's two edges; convex since beta < pi/2), widened by 1 um so that rounding can never
drop a cell the numpy model keeps. A reading whose axis is nearer the y axis is walked along columns, else
along rows, so that the lines are long; each line's cells get their coordinates in the sensor frame
(u along the axis, v across; each cell's own expression, so a value never depends on where a line starts,
i.e. on the threads' bands), and all the reading's cells are then evaluated in one flat loop, which LLVM
vectorises (per line, a 20-cell loop spent most of its time in the scalar tail). Per-line loops index
views of the buffers: numba wraps negative indices, and an index such as ``tot + k`` it cannot prove
non-negative costs a compare and a select per access and keeps a loop scalar (4x slower in isolation; in
the kernel the per-line overhead dominates either way).

Evaluation, two paths per cell:
- fast (vectorised, no libm calls): r = sqrt(u^2 + v^2); alpha = atan(|v| / u) by a degree-9 polynomial
  after the usual octant reduction (|error| < 3e-16); the log-odds ln(p / (1 - p)), p = 0.5 +- 0.5 x,
  as ln((1 + x) / (1 - x)) with one division (2^k from the float bits, then 2 atanh of a ratio within
  |s| <= 0.2003 by a degree-6 polynomial, |error| < 1e-16); polynomials by Estrin's scheme (a short
  dependency chain). Increments agree with the numpy model to ~1e-14 (sums on the corridor log: 2.3e-13).
- exact (scalar, libm, the numpy model's expressions in its order): for the few cells within 1e-9 of a
  discontinuity of the model (cone edge alpha = beta, r = reach, r = s - w, P = 0 where the cell stops
  being touched) or within 0.1 mm of the sensor, so that the fast path's rounding cannot put a cell in
  another region than the numpy model does. Its increment is written before the reading's increments are
  added: each cell still receives its increments in reading order.

The per-cell loop is compiled twice: ``_cells_narrow`` for the usual cone (beta < pi/8, reach short of
the range where P reaches 0), without the octant reduction and the P test, and ``_cells_fast`` with both
(runtime flags that LLVM left inside the loop). Where the time goes, measured: docs/experiments.md
(2026-12-16, issue 15).

Sums: readings walked along rows add into ``out``, those walked along columns into its transpose
``outT`` (contiguous adds); each is summed in reading order and the caller adds the two.

Threads: the block's rows are cut into bands of about equal work; band t's rows (of ``out``, and the
same rows of the columns of ``outT``) are written by thread t only, which walks all readings in order:
the result does not depend on the number of threads (bit for bit). ``fuse_kernel`` runs the bands one
after another and never starts numba's thread pool; ``fuse_kernel_parallel`` runs them on it.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange, types
from numba.extending import intrinsic

_TWO_PI = 2.0 * math.pi
_SPAN_SLACK_M = 1e-6        # rows' analytic spans widened by this much (>> rounding, << a cell)
_EDGE = 1e-9                # cells this close (rad, m, or in P) to a discontinuity take the exact path
_APEX_M = 1e-4              # and cells whose centre is this close to the sensor (atan2 at the apex)
_TAN_PI_8 = math.tan(math.pi / 8.0)
_TAN_3PI_8 = math.tan(3.0 * math.pi / 8.0)
_PI_2 = 0.5 * math.pi
_PI_4 = 0.25 * math.pi
_LN2 = math.log(2.0)
# atan(x) = x + x z A(z), z = x^2, |x| <= tan(pi/8): Chebyshev fit of (atan(x)/x - 1)/z, max error 7e-17
_A0, _A1, _A2, _A3, _A4 = (-0.3333333333333118, 0.19999999999172588, -0.14285714191749208,
                           0.11111106173887958, -0.09090765184903149)
_A5, _A6, _A7, _A8, _A9 = (0.07689759912675671, -0.06638007015069049, 0.056745155944818354,
                           -0.043032704038523745, 0.02054192647258299)
# 2 atanh(s) = s (2 + z B(z)), z = s^2, |s| <= 0.2025: least-squares fit on Chebyshev nodes, max error 6e-17
_B0, _B1, _B2, _B3, _B4, _B5, _B6 = (0.6666666666666705, 0.3999999999922869, 0.28571428871069077,
                                     0.22222178643927507, 0.1818482800871955, 0.1527846659857683,
                                     0.15165341709606978)
_EXP_BIAS = 1023
_HALF_EXP = 1 << 51         # 0.5 in units of the exponent field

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


@njit(cache=True, nogil=True)
def _cell_exact(i, j, c, xk, yk, yaw, b, Rk, sk, rk, ek, fo, w, max_occupied, lo_p, hi_p):
    """Cell (i, j)'s increment with the numpy model's expressions, before any free weight (0.0: the cell
    is not touched)."""
    dx = (i + 0.5) * c - xk
    dy = (j + 0.5) * c - yk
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


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy", inline="always")
def _atan_core(xr):
    """atan(xr) for |xr| <= tan(pi/8) (the polynomial after the octant reduction)."""
    z = xr * xr
    z2 = z * z                 # Estrin's scheme: a short dependency chain (the loop is latency-bound)
    z4 = z2 * z2
    a = (((_A0 + _A1 * z) + (_A2 + _A3 * z) * z2) + ((_A4 + _A5 * z) + (_A6 + _A7 * z) * z2) * z4
         + (_A8 + _A9 * z) * (z4 * z4))
    return xr + xr * z * a


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy", inline="always")
def _ln_ratio(x):
    """ln((1 + x) / (1 - x)) for 0 <= x < 1 (see ``_cells_fast``)."""
    # k = round(log2(Bp / A)) from the bits (a float's bits / 2^52 are log2 of it within 0.0861), then
    # Bp / (2^k A) is within 2^(+-0.5861) of 1 and ln of it = 2 atanh(sv), sv = (2^-k Bp - A) / (2^-k Bp + A),
    # |sv| <= 0.2003
    Bp = 1.0 + x
    A = 1.0 - x
    kk = (_f64_bits(Bp) - _f64_bits(A) + _HALF_EXP) >> 52
    Bs = Bp * _bits_f64((_EXP_BIAS - kk) << 52)
    sv = (Bs - A) / (Bs + A)
    zz = sv * sv
    zz2 = zz * zz
    bb = ((_B0 + _B1 * zz) + (_B2 + _B3 * zz) * zz2) + ((_B4 + _B5 * zz) + _B6 * zz2) * (zz2 * zz2)
    return sv * (2.0 + zz * bb) + np.float64(kk) * _LN2


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def _cells_fast(lbuf, flag, U, V, ncell, b, half_inv_b, half_inv_R, s_lo, rk, occ_ok,
                max_occupied, x_max, free_weight, reduce_octants, check_p):
    """Fast path over ``ncell`` cells given by their coordinates (U, V) in the sensor's frame (U along
    the acoustic axis): lbuf[k] = the weighted increment if certain, else 0 with flag[k] set (a cell near
    a discontinuity: the caller takes the exact path); returns whether any cell was flagged.
    ``s_lo`` = s - w (1e300 without an echo): region 2 below, region 1 from it up to ``rk`` = s + w.
    ``x_max`` = 1 - 2 p_floor. ``reduce_octants``: beta >= pi/8, the atan needs its octant reduction
    (else t is capped at tan(pi/8), which puts every cell past it outside the cone). ``check_p``: the cone
    reaches P = 0 (reach near R or beyond), where cells stop being touched. ``_cells_narrow`` is this
    loop without either (the common case, compiled without their branches).

    The increment ln(p / (1 - p)), p = 0.5 +- 0.5 x (x = P Max_occupied in region 1, P in region 2,
    capped at x_max: the probability floor), is +-ln(y), y = (1 + x) / (1 - x) in [1, 99]: y = 2^k m with
    m in [1/sqrt2, sqrt2) by integer operations on its bits (k = (bits(y) - bits(sqrt(1/2))) >> 52), then
    ln m = 2 atanh((m - 1) / (m + 1)). Two divisions instead of one, but no mantissa juggling: the loop is
    bound by its instruction count, not by the divider (replacing every division by a product does not
    make it faster)."""
    anynear = False
    for k in range(ncell):
        u = U[k]
        vs = V[k]
        r = math.sqrt(u * u + vs * vs)
        v = abs(vs)
        us = max(u, 1e-300)        # u <= 0: alpha comes out >= pi/8 > b (or 0 at the apex: flagged)
        # alpha = atan2(v, us), v >= 0, us > 0
        if reduce_octants:
            big = v > _TAN_3PI_8 * us
            mid = v > _TAN_PI_8 * us
            num = -us if big else (v - us if mid else v)
            den = v if big else (v + us if mid else us)
            off = _PI_2 if big else (_PI_4 if mid else 0.0)
        else:
            num = min(v, _TAN_PI_8 * us)
            den = us
            off = 0.0
        alpha = off + _atan_core(num / den)
        Praw = 1.0 - r * half_inv_R - alpha * half_inv_b       # <= 1: r, alpha >= 0
        P = max(Praw, 0.0)
        free = r < s_lo                        # region 2; region 1 between s_lo and rk
        keep = (alpha <= b) & (r <= rk) & (free | occ_ok)
        L = _ln_ratio(min(P if free else P * max_occupied, x_max))
        dmin = min(min(abs(alpha - b), abs(r - rk)), abs(r - s_lo))
        if check_p:
            dmin = min(dmin, abs(Praw))
        near = (dmin < _EDGE) | (r < _APEX_M)
        wdl = L * (-free_weight if free else 1.0)
        lbuf[k] = wdl if (keep & (not near)) else 0.0
        flag[k] = near
        anynear |= near
    return anynear


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def _cells_narrow(lbuf, flag, U, V, ncell, b, half_inv_b, half_inv_R, s_lo, rk, occ_ok,
                  max_occupied, x_max, free_weight):
    """``_cells_fast`` for beta < pi/8 and a cone that stays short of P = 0 (the same expressions, compiled
    without the octant reduction and the P test: the runtime flags left both in the loop)."""
    anynear = False
    for k in range(ncell):
        u = U[k]
        vs = V[k]
        r = math.sqrt(u * u + vs * vs)
        v = abs(vs)
        us = max(u, 1e-300)
        alpha = _atan_core(min(v, _TAN_PI_8 * us) / us)
        P = max(1.0 - r * half_inv_R - alpha * half_inv_b, 0.0)
        free = r < s_lo
        keep = (alpha <= b) & (r <= rk) & (free | occ_ok)
        L = _ln_ratio(min(P if free else P * max_occupied, x_max))
        dmin = min(min(abs(alpha - b), abs(r - rk)), abs(r - s_lo))
        near = (dmin < _EDGE) | (r < _APEX_M)
        wdl = L * (-free_weight if free else 1.0)
        lbuf[k] = wdl if (keep & (not near)) else 0.0
        flag[k] = near
        anynear |= near
    return anynear


@njit(cache=True, nogil=True, error_model="numpy")
def cone_boxes(x, y, yaw, reach, beta, c):
    """The cones' bounding boxes, as ``sonar_model.cone_bounding_boxes`` (apex, the arc's two ends, the
    arc's points at the axis directions it spans) but never smaller: an axis direction counts as spanned
    within 1e-12 of the edge, and the bounds have a 2e-9 cell slack (numpy: 1e-9), so every cell the
    numpy model examines is in the box. Returns (4, N) int64 rows i_min, j_min, i_max, j_max, and (4, N)
    float64 rows cos(yaw), sin(yaw), cos(beta), sin(beta), which the kernel reuses (four libm calls per
    reading instead of ten)."""
    n = len(x)
    out = np.empty((4, n), dtype=np.int64)
    trig = np.empty((4, n))
    eps = 2e-9
    for k in range(n):
        xk = x[k]
        yk = y[k]
        rk = reach[k]
        cy = math.cos(yaw[k])
        sy = math.sin(yaw[k])
        cb = math.cos(beta[k])
        sb = math.sin(beta[k])
        trig[0, k] = cy
        trig[1, k] = sy
        trig[2, k] = cb
        trig[3, k] = sb
        c1 = cy * cb + sy * sb        # the edges' directions: yaw - beta and yaw + beta
        s1 = sy * cb - cy * sb
        c2 = cy * cb - sy * sb
        s2 = sy * cb + cy * sb
        xmin = min(xk, min(xk + rk * c1, xk + rk * c2))
        xmax = max(xk, max(xk + rk * c1, xk + rk * c2))
        ymin = min(yk, min(yk + rk * s1, yk + rk * s2))
        ymax = max(yk, max(yk + rk * s1, yk + rk * s2))
        lim = cb - 1e-12              # cos(phi - yaw) >= cos(beta): the direction phi is in the cone
        if cy >= lim:
            xmax = max(xmax, xk + rk)
        if -cy >= lim:
            xmin = min(xmin, xk - rk)
        if sy >= lim:
            ymax = max(ymax, yk + rk)
        if -sy >= lim:
            ymin = min(ymin, yk - rk)
        out[0, k] = np.int64(math.ceil(xmin / c - 0.5 - eps))
        out[2, k] = np.int64(math.floor(xmax / c - 0.5 + eps))
        out[1, k] = np.int64(math.ceil(ymin / c - 0.5 - eps))
        out[3, k] = np.int64(math.floor(ymax / c - 0.5 + eps))
    return out, trig


@njit(cache=True, nogil=True, error_model="numpy")
def _fuse_band(t, x, y, yaw, trig, s, beta, R, reach, echo, free_only, layer, bi0, bj0, bi1, bj1, c, w, max_occupied,
               lo_p, hi_p, free_weight, of, oTf, nx, ny, oi0, oj0, band, amax, lmax, touched):
    """The readings' increments on the rows of band t (see ``fuse_kernel``); one thread's work."""
    n = len(x)
    inv_c = 1.0 / c
    x_max = 1.0 - 2.0 * lo_p
    lbuf = np.zeros(amax)
    flag = np.zeros(amax, dtype=np.bool_)
    U = np.zeros(amax)
    V = np.zeros(amax)
    line_q = np.zeros(lmax, dtype=np.int64)      # per line of the reading: its index, first cell,
    line_a = np.zeros(lmax, dtype=np.int64)      # cell count and offset in the flat buffers
    line_n = np.zeros(lmax, dtype=np.int64)
    line_o = np.zeros(lmax, dtype=np.int64)
    jlo = band[t]
    jhi = band[t + 1] - 1
    ti0 = np.int64(1) << 62
    tj0 = np.int64(1) << 62
    ti1 = -(np.int64(1) << 62)
    tj1 = -(np.int64(1) << 62)
    n_eval = 0
    n_exact = 0
    for k in range(n):
        if bj1[k] < jlo or bj0[k] > jhi:
            continue
        xk = x[k]
        yk = y[k]
        yawk = yaw[k]
        b = beta[k]
        Rk = R[k]
        rk = reach[k]
        ek = echo[k]
        fo = free_only[k]
        lk = layer[k]
        cy = trig[0, k]
        sy = trig[1, k]
        cb = trig[2, k]
        sb = trig[3, k]
        swap = abs(sy) > abs(cy)      # lines along y (columns)
        if swap:                      # the frame (p, q) = (y, x): the axis at pi/2 - yaw
            xp, yq, cu, su = yk, xk, sy, cy
            q0, q1, p0, p1 = bi0[k], bi1[k], max(bj0[k], jlo), min(bj1[k], jhi)
        else:
            xp, yq, cu, su = xk, yk, cy, sy
            q0, q1, p0, p1 = max(bj0[k], jlo), min(bj1[k], jhi), bi0[k], bi1[k]
        # the cone's edges as bounds on the line axis: n . (dp, dq) <= 0
        n1p = -(su * cb + cu * sb)
        n1q = cu * cb - su * sb
        n2p = su * cb - cu * sb
        n2q = -(cu * cb + su * sb)
        g1 = -n1q / n1p if abs(n1p) > 1e-9 else 0.0
        g2 = -n2q / n2p if abs(n2p) > 1e-9 else 0.0
        # 1. the lines' spans, and the cells' coordinates in the sensor frame
        nl = 0
        tot = 0
        for iq in range(q0, q1 + 1):
            dq = (iq + 0.5) * c - yq
            h2 = rk * rk - dq * dq
            if h2 < 0.0:
                if abs(dq) - rk > _SPAN_SLACK_M:
                    continue
                h2 = 0.0
            h = math.sqrt(h2)
            xa = -h
            xb = h
            if n1p > 1e-9:
                xb = min(xb, g1 * dq)
            elif n1p < -1e-9:
                xa = max(xa, g1 * dq)
            if n2p > 1e-9:
                xb = min(xb, g2 * dq)
            elif n2p < -1e-9:
                xa = max(xa, g2 * dq)
            xa -= _SPAN_SLACK_M
            xb += _SPAN_SLACK_M
            if xa > xb:
                continue
            ia = max(p0, np.int64(math.ceil((xp + xa) * inv_c - 0.5)))
            ib = min(p1, np.int64(math.floor((xp + xb) * inv_c - 0.5)))
            if ia > ib:
                continue
            m = ib - ia + 1
            line_q[nl] = iq
            line_a[nl] = ia
            line_n[nl] = m
            line_o[nl] = tot
            nl += 1
            qs = dq * su
            qc = dq * cu
            Ul = U[tot:tot + m]       # views: indices from range() need no negative-index wrap
            Vl = V[tot:tot + m]
            for kk in range(m):       # each cell's own expression: the same values whatever the band
                dp = (ia + kk + 0.5) * c - xp
                Ul[kk] = dp * cu + qs
                Vl[kk] = qc - dp * su
            tot += m
        if tot == 0:
            continue
        n_eval += tot
        # 2. every cell of the reading in one vectorised pass
        s_lo = s[k] - w if ek else 1e300
        wide = b >= 0.125 * math.pi
        reach_p0 = rk >= Rk * (1.0 - 1e-6)
        if wide or reach_p0:
            anynear = _cells_fast(lbuf, flag, U, V, tot, b, 0.5 / b, 0.5 / Rk, s_lo, rk, not fo,
                                  max_occupied, x_max, free_weight, wide, reach_p0)
        else:
            anynear = _cells_narrow(lbuf, flag, U, V, tot, b, 0.5 / b, 0.5 / Rk, s_lo, rk, not fo,
                                    max_occupied, x_max, free_weight)
        # 3. the flagged cells by the numpy model's expressions
        if anynear:
            for li in range(nl):
                o = line_o[li]
                for kk in range(line_n[li]):
                    if flag[o + kk]:
                        n_exact += 1
                        ip = line_a[li] + kk
                        iq = line_q[li]
                        if swap:
                            dl = _cell_exact(iq, ip, c, xk, yk, yawk, b, Rk, s[k], rk, ek, fo, w,
                                             max_occupied, lo_p, hi_p)
                        else:
                            dl = _cell_exact(ip, iq, c, xk, yk, yawk, b, Rk, s[k], rk, ek, fo, w,
                                             max_occupied, lo_p, hi_p)
                        lbuf[o + kk] = free_weight * dl if dl < 0.0 else dl
        # 4. add each line's span to the grid (zeros included), and track the touched cells' box
        for li in range(nl):
            o = line_o[li]
            m = line_n[li]
            k0 = 0
            while k0 < m and lbuf[o + k0] == 0.0:
                k0 += 1
            if k0 == m:
                continue
            k1 = m - 1
            while lbuf[o + k1] == 0.0:
                k1 -= 1
            iq = line_q[li]
            ia = line_a[li]
            if swap:
                base = (lk * nx + iq - oi0) * ny + ia - oj0
                ti0 = min(ti0, iq)
                ti1 = max(ti1, iq)
                tj0 = min(tj0, ia + k0)
                tj1 = max(tj1, ia + k1)
                arr = oTf
            else:
                base = (lk * ny + iq - oj0) * nx + ia - oi0
                ti0 = min(ti0, ia + k0)
                ti1 = max(ti1, ia + k1)
                tj0 = min(tj0, iq)
                tj1 = max(tj1, iq)
                arr = of
            dst = arr[base:base + m]
            lb = lbuf[o:o + m]
            for kk in range(m):
                dst[kk] += lb[kk]
    touched[t, 0] = ti0
    touched[t, 1] = tj0
    touched[t, 2] = ti1
    touched[t, 3] = tj1
    touched[t, 4] = n_eval
    touched[t, 5] = n_exact


@njit(cache=True, nogil=True, error_model="numpy")
def _work_sizes(bi0, bj0, bi1, bj1):
    """The largest cone bounding box (cells) and its longest side: the per-reading work buffers' sizes."""
    amax = 1
    lmax = 1
    for k in range(len(bi0)):
        amax = max(amax, (bi1[k] - bi0[k] + 1) * (bj1[k] - bj0[k] + 1))
        lmax = max(lmax, bi1[k] - bi0[k] + 1, bj1[k] - bj0[k] + 1)
    return amax, lmax


@njit(cache=True, nogil=True, error_model="numpy")
def fuse_kernel(x, y, yaw, trig, s, beta, R, reach, echo, free_only, layer, bi0, bj0, bi1, bj1,
                c, w, max_occupied, p_floor, free_weight, out, outT, oi0, oj0, band):
    """Add every reading's increments into ``out`` (L, ny, nx) whose element [l, 0, 0] is global (oi0, oj0),
    or, for the readings walked along columns, into its transpose ``outT`` (L, nx, ny) (contiguous
    columns; the caller adds the two).

    Per reading n: sensor (x, y, yaw)[n], trig[:, n] = cos(yaw), sin(yaw), cos(beta), sin(beta) (from
    ``cone_boxes``), range s[n] (used only if echo[n]), beta, R, reach (s + w for an
    echo, the free range otherwise), free_only[n] (region-1 cells dropped), layer[n] (which of the L
    grids), cone bounding box bi0..bi1 x bj0..bj1 (inclusive, global). Negative increments are multiplied
    by ``free_weight``. ``band`` (T + 1,) global row bounds: thread t adds to rows band[t] .. band[t+1]-1.
    A reading whose axis is nearer the y axis is walked along columns, else along rows (long lines);
    the cells of all its lines are evaluated in one vectorised pass. Returns (T, 6) int64 per thread: the
    touched box (i_min, j_min, i_max, j_max) (i_min > i_max if the thread touched nothing), the cells
    evaluated and those that took the exact path.
    """
    nthreads = len(band) - 1
    L, ny, nx = out.shape
    of = out.reshape(L * ny * nx)
    oTf = outT.reshape(L * nx * ny)
    touched = np.zeros((nthreads, 6), dtype=np.int64)
    lo_p = p_floor
    hi_p = 1.0 - p_floor
    amax, lmax = _work_sizes(bi0, bj0, bi1, bj1)
    for t in range(nthreads):
        _fuse_band(t, x, y, yaw, trig, s, beta, R, reach, echo, free_only, layer, bi0, bj0, bi1, bj1, c, w,
                   max_occupied, lo_p, hi_p, free_weight, of, oTf, nx, ny, oi0, oj0, band, amax, lmax,
                   touched)
    return touched


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def fuse_kernel_parallel(x, y, yaw, trig, s, beta, R, reach, echo, free_only, layer, bi0, bj0, bi1, bj1,
                         c, w, max_occupied, p_floor, free_weight, out, outT, oi0, oj0, band):
    """``fuse_kernel`` with the bands on numba's threads (the same result). Only for threads > 1: a
    process that never calls it never starts numba's thread pool (which a fork would inherit)."""
    nthreads = len(band) - 1
    L, ny, nx = out.shape
    of = out.reshape(L * ny * nx)
    oTf = outT.reshape(L * nx * ny)
    touched = np.zeros((nthreads, 6), dtype=np.int64)
    lo_p = p_floor
    hi_p = 1.0 - p_floor
    amax, lmax = _work_sizes(bi0, bj0, bi1, bj1)
    for t in prange(nthreads):
        _fuse_band(t, x, y, yaw, trig, s, beta, R, reach, echo, free_only, layer, bi0, bj0, bi1, bj1, c, w,
                   max_occupied, lo_p, hi_p, free_weight, of, oTf, nx, ny, oi0, oj0, band, amax, lmax,
                   touched)
    return touched


@njit(cache=True, nogil=True, error_model="numpy")
def combine_block(out, outT, ti0, tj0, lo, hi, clamp, res):
    """res[l, j, i] = out[l, tj0 + j, ti0 + i] + outT[l, ti0 + i, tj0 + j], clipped to [lo, hi] if
    ``clamp``, cast to res's dtype; the cells read are set back to zero (the scratch buffers are reused:
    every cell a kernel call writes outside the touched box stays +0.0, so they end all zero)."""
    L, nyt, nxt = res.shape
    for l in range(L):
        for j in range(nyt):
            row = out[l, tj0 + j, ti0:ti0 + nxt]
            for i in range(nxt):
                v = row[i] + outT[l, ti0 + i, tj0 + j]
                if clamp:
                    v = min(max(v, lo), hi)
                res[l, j, i] = v
                row[i] = 0.0
        for i in range(nxt):
            outT[l, ti0 + i, tj0:tj0 + nyt] = 0.0
