"""Cost and accuracy of odometry calibration in the pose graph (factors/calibration.py), printed.

    nice .venv/bin/python benchmarks/bench_calibration.py [--laps 15] [--repeats 3]

A simulated figure-eight course (8 m x 5 m rectangle counter-clockwise then clockwise, 52 m a lap) with
anchors every 2.5 m of path or 1.6 rad of turning (about 20 a lap: 15 laps = 300 nodes), odometry with an
injected heading drift of 3 deg/m, +2 % distance and -3 % rotation scale plus seeded random-walk noise, and
loop factors from the truth to the two most recent earlier passes within 3 m (Cauchy kernel, the graph's
default). Compared, median wall time of ``--repeats`` runs:

- plain: BetweenFactorPose2 odometry, raw (what the graph does today without a drift correction);
- plain, true c: BetweenFactorPose2 of the odometry corrected by the injected calibration (the cost floor);
- calibrated: calibrated odometry factors (CustomFactor) and the calibration variable, batch from the
  raw odometry with each solver, and ``optimize_growing`` (first 20 nodes, then twice as many, ...);
- ISAM2: the same graph fed in time order, one update per node (plain vs calibrated);
- E: the graph grown in time order and re-optimised (warm) whenever loops arrived, at most every
  ``--every`` nodes: how a batch back-end that closes loops as it goes would use each solver;
- a warm re-optimisation after new nodes (how a back-end that re-optimises when loops arrive runs):
  plain with c fixed, and ``PoseGraph.optimize`` with each ``calibration_solver`` (joint, reduced,
  alternating).

Measured 2026-12-16, 2-core machine shared with other jobs (load 8-10: absolute times are inflated, the
ratios are the figures), median of 3, 301 nodes, 551 loops:
- one linearisation of the whole graph 21.8 ms calibrated vs 0.52 ms plain; linear solve 7.9 vs 6.9 ms;
- A. cold batch: plain 0.26 s; calibrated joint and reduced both fall into a local minimum (ATE 5.58 m);
  optimize_growing 2.55 s, ATE 0.028 m, c = (3.007 deg/m, +1.95 %, -3.00 %) (plain with the true c grown
  the same way 0.82 s);
- B. ISAM2 per node: calibrated 2.16 s (ATE 0.023 m, c = 3.008 deg/m, +1.97 %, -2.98 %) vs plain with the
  true c 1.00 s, plain raw 2.39 s (ATE 7.3 m);
- C. warm re-optimisation: plain at fixed c 0.18 s, reduced 0.30 s, alternating 0.27 s, joint 1.62 s;
- E. time-ordered, 30 solves: plain with the true c 4.8 s, reduced 14.0 s, alternating 16.4 s, joint 32.0 s
  (all ATE 0.028 m).
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from sonarslam.factors import calibration as cal
from sonarslam.factors.pose_graph import Isam2Session, PoseGraph
from sonarslam.factors.odometry import OdometryNoise

DEG = np.pi / 180.0
C_TRUE = np.array([3 * DEG, 0.02, -0.03])
LOOP_SIGMA = np.array([0.02, 0.02, 0.005])


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def between(a, b):
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap(b[..., 2] - a[..., 2])], axis=-1)


def integrate(steps):
    th = np.r_[0.0, np.cumsum(steps[:, 1])]
    chord = steps[:, 0] * np.sinc(steps[:, 1] / (2 * np.pi))
    a = th[:-1] + 0.5 * steps[:, 1]
    xy = np.r_[np.zeros((1, 2)), np.cumsum(chord[:, None] * np.c_[np.cos(a), np.sin(a)], axis=0)]
    return np.c_[xy, wrap(th)]


def course(laps, step=0.05):
    steps = []
    for _ in range(laps):
        for sign in (1.0, -1.0):
            for side in (8.0, 5.0, 8.0, 5.0):
                steps += [(step, 0.0)] * int(round((side - 1.0) / step))
                n = int(round(0.5 * np.pi / 2 / step))
                steps += [(0.5 * np.pi / 2 / n, sign * np.pi / 2 / n)] * n
    return np.array(steps)


def world(laps, seed=0):
    rng = np.random.default_rng(seed)
    st = course(laps)
    b, s, e = C_TRUE
    d_o = st[:, 0] / (1 + s)
    w_o = (st[:, 1] - b * d_o) / (1 + e)
    k = np.sqrt(d_o / 0.05)
    odom = integrate(np.c_[d_o + rng.normal(0, 0.002, len(d_o)) * k, w_o + rng.normal(0, 0.001, len(d_o)) * k])
    truth = integrate(st)
    u = between(odom[:-1], odom[1:])
    idx, ad, ar = [0], 0.0, 0.0
    for i, (dd, rr) in enumerate(zip(np.hypot(u[:, 0], u[:, 1]), np.abs(u[:, 2]))):
        ad, ar = ad + dd, ar + rr
        if ad >= 2.5 or ar >= 1.6:
            idx.append(i + 1)
            ad = ar = 0.0
    ai = np.array(idx)
    ta = truth[ai]
    segs = cal.segments_from_samples([odom[ai[k]:ai[k + 1] + 1] for k in range(len(ai) - 1)])
    loops = []
    for j in range(len(ta)):
        near = [i for i in range(j - 8) if np.hypot(*(ta[j, :2] - ta[i, :2])) < 3.0
                and abs(wrap(ta[j, 2] - ta[i, 2])) < 0.8]
        passes = []                                  # the two most recent earlier passes: one loop each
        for i in reversed(near):
            if not passes or passes[-1] - i > 8:
                passes.append(i)
            if len(passes) == 2:
                break
        for i in passes:
            loops.append((i, j, between(ta[i], ta[j]) + rng.normal(0, 1, 3) * LOOP_SIGMA))
    return odom, ai, ta, segs, loops


def build(odom, ai, ta, segs, loops, mode, c_fixed=None):
    """mode: plain (raw z), fixed (z under c_fixed), calibrated (CustomFactor)."""
    noise = OdometryNoise()
    pg = PoseGraph("cauchy")
    init = odom[ai] if c_fixed is None else cal.correct_odometry(odom, c_fixed)[ai]
    for p in init:
        pg.add_node(p)
    pg.add("prior", 0, 0, ta[0], np.eye(3) * 1e-6)
    if mode == "calibrated":
        pg.enable_calibration()
    zc = cal.calibrated_increments(segs, c_fixed) if c_fixed is not None else segs.z
    for k in range(len(segs)):
        cov = noise.covariance(segs.distance_m[k], segs.rotation_rad[k])
        if mode == "calibrated":
            pg.add_calibrated_odometry(k, k + 1, segs[k], cov)
        else:
            pg.add("odometry", k, k + 1, zc[k], cov)
    for i, j, z in loops:
        pg.add("loop", i, j, z, np.diag(LOOP_SIGMA ** 2))
    return pg


def ate(p, t):
    return float(np.sqrt(np.mean(np.sum((p[:, :2] - t[:, :2]) ** 2, axis=1))))


def isam2(pg):
    """Feed ``pg`` in time order into a fresh graph + ISAM2 session; returns the final estimate."""
    pg2 = PoseGraph("cauchy")
    if pg.calibrated:
        pg2.enable_calibration()
    s = Isam2Session(pg2)
    init = pg.values_to_array(pg.initial)
    by_node = {}
    for rec in pg.records:
        by_node.setdefault(max(rec.i, rec.j), []).append(rec)
    est = None
    for k in range(pg.n_nodes):
        pg2.add_node(init[k] if est is None else
                     np.r_[est[-1][:2] + rot(est[-1][2]) @ between(init[k - 1], init[k])[:2],
                           est[-1][2] + between(init[k - 1], init[k])[2]])
        for rec in by_node.get(k, []):
            if rec.segment is not None:
                pg2.add_calibrated_odometry(rec.i, rec.j, rec.segment, rec.covariance)
            else:
                pg2.add(rec.kind, rec.i, rec.j, rec.measured, rec.covariance)
        est = s.step(extra_updates=3 if k == pg.n_nodes - 1 else 0)
    return est, s.calibration


def rot(a):
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def timed(fn, repeats):
    out, ts = None, []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return out, statistics.median(ts)


def prefix_graph(odom, ai, ta, segs, loops, n, mode, c_fixed=None):
    """The graph of the first ``n`` nodes (the factors among them)."""
    keep = [(i, j, z) for i, j, z in loops if j < n]
    return build(odom, ai[:n], ta[:n], segs[:n - 1], keep, mode, c_fixed)


def time_ordered(odom, ai, ta, segs, loops, mode, solver, every):
    """Grow the graph node by node; re-optimise from the last estimate (new nodes chained by the
    odometry calibrated with the last c) when a loop arrived and ``every`` nodes passed. Returns the final
    estimate, c, the number of solves and the total LM iterations."""
    noise = OdometryNoise()
    c_fixed = C_TRUE if mode == "fixed" else None
    zc = cal.calibrated_increments(segs, c_fixed) if c_fixed is not None else segs.z
    by_j = {}
    for i, j, z in loops:
        by_j.setdefault(j, []).append((i, z))
    pg = PoseGraph("cauchy")
    if mode == "calibrated":
        pg.enable_calibration()
    est = np.zeros((0, 3))
    c = np.zeros(3)
    pending, since, n_solves, its = False, 0, 0, 0
    for k in range(len(ai)):
        if k == 0:
            p = ta[0]
        else:
            step = cal.calibrated_increments(segs[k - 1], c)[0] if mode == "calibrated" else zc[k - 1]
            last = est[-1]
            p = np.r_[last[:2] + rot(last[2]) @ step[:2], wrap(last[2] + step[2])]
        pg.add_node(p)
        est = np.vstack([est, p])
        if k == 0:
            pg.add("prior", 0, 0, ta[0], np.eye(3) * 1e-6)
        else:
            cov = noise.covariance(segs.distance_m[k - 1], segs.rotation_rad[k - 1])
            if mode == "calibrated":
                pg.add_calibrated_odometry(k - 1, k, segs[k - 1], cov)
            else:
                pg.add("odometry", k - 1, k, zc[k - 1], cov)
        for i, z in by_j.get(k, []):
            pg.add("loop", i, k, z, np.diag(LOOP_SIGMA ** 2))
            pending = True
        since += 1
        if (pending and since >= every) or k == len(ai) - 1:
            kw = {"calibration_solver": solver, "initial_calibration": c} if mode == "calibrated" else {}
            r = pg.optimize(initial=est, **kw)
            est, its, n_solves = r.poses, its + r.iterations, n_solves + 1
            if r.calibration is not None:
                c = r.calibration
            pending, since = False, 0
    return est, (c if mode == "calibrated" else None), n_solves, its


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--laps", type=int, default=15)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--new-nodes", type=int, default=15, help="nodes added before the warm re-optimisation")
    ap.add_argument("--every", type=int, default=10, help="E: nodes between re-optimisations at least")
    ap.add_argument("--only", default="ABCDE", help="sections to run")
    a = ap.parse_args()
    odom, ai, ta, segs, loops = world(a.laps)
    print(f"course: {a.laps} laps, {len(ai)} nodes, {len(loops)} loop factors, {len(odom)} odometry samples; "
          f"odometry ATE {ate(odom[ai], ta):.2f} m; injected c = ({C_TRUE[0] / DEG:.2f} deg/m, "
          f"{100 * C_TRUE[1]:+.1f} %, {100 * C_TRUE[2]:+.1f} %); median of {a.repeats}")
    fmt = "  {:<44s} {:>7.3f} s  iters {:>4}  ATE {:>7.3f} m  c = {}"

    def cstr(c):
        return "-" if c is None else f"({c[0] / DEG:.3f} deg/m, {100 * c[1]:+.2f} %, {100 * c[2]:+.2f} %)"

    _, t_s = timed(lambda: cal.segments_from_samples([odom[ai[k]:ai[k + 1] + 1] for k in range(len(ai) - 1)]),
                   a.repeats)
    _, t_b = timed(lambda: build(odom, ai, ta, segs, loops, "calibrated"), a.repeats)
    print(f"segments from samples {t_s:.3f} s; building the calibrated graph {t_b:.3f} s")
    pgc = build(odom, ai, ta, segs, loops, "calibrated")
    pgp = build(odom, ai, ta, segs, loops, "fixed", C_TRUE)
    for name, pg in (("calibrated", pgc), ("plain", pgp)):
        _, tl = timed(lambda: pg.graph.linearize(pg.initial), 5)
        lin = pg.graph.linearize(pg.initial)
        _, ts = timed(lambda: lin.optimize(), 5)
        _, te = timed(lambda: pg.graph.error(pg.initial), 5)
        print(f"one {name} graph: linearise {1e3 * tl:.2f} ms, error {1e3 * te:.2f} ms, "
              f"linear solve {1e3 * ts:.2f} ms")

    if "A" in a.only:
        section_a(a, odom, ai, ta, segs, loops, pgc, pgp, fmt, cstr)
    if "B" in a.only or "C" in a.only:
        isam_c, isam_est = section_b(a, odom, ai, ta, segs, loops, fmt, cstr)
    if "C" in a.only:
        section_c(a, odom, ai, ta, segs, loops, pgc, isam_c, isam_est, fmt, cstr)
    if "E" in a.only:
        section_e(a, odom, ai, ta, segs, loops, fmt, cstr)
    if "D" in a.only:
        section_d(a, ta, segs, cstr)


def section_a(a, odom, ai, ta, segs, loops, pgc, pgp, fmt, cstr):
    print("A. batch LM from the odometry (cold)")
    rows = [("plain, raw odometry", build(odom, ai, ta, segs, loops, "plain"), {}),
            ("plain, odometry corrected by the true c (floor)", pgp, {}),
            ("calibrated, joint, from raw odometry", pgc, {"calibration_solver": "joint"}),
            ("calibrated, reduced, from raw odometry", pgc, {"calibration_solver": "reduced"})]
    for name, pg, kw in rows:
        r, t = timed(lambda: pg.optimize(**kw), a.repeats)
        print(fmt.format(name, t, r.iterations, ate(r.poses, ta), cstr(r.calibration)))
    for name, pg in (("plain, true c, growing", pgp), ("calibrated, reduced, growing", pgc)):
        r, t = timed(lambda: pg.optimize_growing(), a.repeats)
        print(fmt.format(name, t, r.info["growing_iterations"], ate(r.poses, ta), cstr(r.calibration))
              + f"  stages {r.info['growing_stages']}")



def section_b(a, odom, ai, ta, segs, loops, fmt, cstr):
    print("B. ISAM2, one update per node in time order (whole course)")
    isam_c = None
    for name, mode, c in (("plain, raw odometry", "plain", None),
                          ("plain, true c", "fixed", C_TRUE),
                          ("calibrated", "calibrated", None)):
        pg = build(odom, ai, ta, segs, loops, mode, c)
        (est, cc), t = timed(lambda: isam2(pg), a.repeats)
        print(fmt.format(name, t, pg.n_nodes, ate(est, ta), cstr(cc)))
        if cc is not None:
            isam_c, isam_est = cc, est
    return isam_c, isam_est


def section_c(a, odom, ai, ta, segs, loops, pgc, isam_c, isam_est, fmt, cstr):
    n0 = len(ai) - a.new_nodes
    print(f"C. re-optimisation after {a.new_nodes} new nodes: the first {n0} solved (from ISAM2's estimate, "
          f"joint LM), the new ones chained by the odometry calibrated with that solution's c")
    pre = prefix_graph(odom, ai, ta, segs, loops, n0, "calibrated")
    rp = pre.optimize(initial=isam_est[:n0], initial_calibration=isam_c)
    c_prev = rp.calibration
    warm = np.vstack([rp.poses, cal.chain_increments(rp.poses[-1], segs[n0 - 1:], c_prev)[1:]])
    print(f"  previous solution: c = {cstr(c_prev)}")
    pg_fixed = build(odom, ai, ta, segs, loops, "fixed", c_prev)
    r, t = timed(lambda: pg_fixed.optimize(initial=warm), a.repeats)
    print(fmt.format("plain, c fixed at the previous solution's", t, r.iterations, ate(r.poses, ta), "-"))
    for solver in ("joint", "reduced", "alternating"):
        r, t = timed(lambda: pgc.optimize(initial=warm, initial_calibration=c_prev, calibration_solver=solver),
                     a.repeats)
        rounds = r.info.get("calibration_rounds", "")
        print(fmt.format(f"calibrated, {solver}" + (f" ({rounds} rounds)" if rounds else ""), t, r.iterations,
                         ate(r.poses, ta), cstr(r.calibration)))


def section_e(a, odom, ai, ta, segs, loops, fmt, cstr):
    print("E. time-ordered batch: nodes added in time order, re-optimised (warm) when loops arrived and at least"
          f" {a.every} nodes since the last solve; total time")
    for name, mode, solver in (("plain, raw odometry", "plain", None), ("plain, true c", "fixed", None),
                               ("calibrated, reduced", "calibrated", "reduced"),
                               ("calibrated, alternating", "calibrated", "alternating"),
                               ("calibrated, joint", "calibrated", "joint")):
        (est, cc, n_solves, its), t = timed(lambda: time_ordered(odom, ai, ta, segs, loops, mode, solver, a.every), 1)
        print(fmt.format(f"{name} ({n_solves} solves)", t, its, ate(est, ta), cstr(cc)))


def section_d(a, ta, segs, cstr):
    print("D. fit_calibration from the true anchors (poses held fixed)")
    noise = OdometryNoise()
    covs = np.array([noise.covariance(d, r) for d, r in zip(segs.distance_m, segs.rotation_rad)])
    (c_fit, _), t = timed(lambda: cal.fit_calibration(ta, segs, covs), a.repeats)
    print(f"  {t * 1e3:.1f} ms, c = {cstr(c_fit)}")


if __name__ == "__main__":
    main()
