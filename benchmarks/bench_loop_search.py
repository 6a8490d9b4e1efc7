"""Cost per loop-search query: branch and bound (factors/branch_bound.py) against exhaustive search.

Target: the wall points (every half cell) of the simulator's ``loop`` world within a 16 m x 16 m box.
Query: a sonar-like multi-scan, 72 rays of 5 m from each of 6 poses along the last 2.5 m of a path,
subsampled to ``--points`` points, in the frame of the last pose. ``match``: the guess is off the
truth by (0.7 m, -0.4 m, 0.2 rad); ``no match``: a query cast in the ``thesis-hallway`` world (another
geometry) with the same guess, the case most loop-search queries are in. Windows +-2 m / +-0.5 rad and +-5 m / +-1 rad,
0.05 m and 0.1 m cells, yaw step arccos(1 - c^2 / 2 d_max^2), min_score 0.55, stack depth 7.

Branch and bound: median of ``--repeats`` runs, numpy search and (if numba is installed) the compiled
depth-first search; the compiled one's first call in a process (compile or cache load) is timed apart. Exhaustive: one run, scored on every yaw when the
lattice has at most ``--max-exhaustive`` poses, otherwise timed on 9 yaws spread over the window and
scaled by (yaws in window / 9) -- its cost is the same for every yaw -- and marked "extrapolated".

Then the consistent-set selection (factors/consistency.py, PCM) on a 40 m out-and-back corridor with
nodes every 0.5 m (163 nodes, 1 % odometry scale error): K candidates of which 20 % are aliased by one
5 m door period; time per ``select_consistent`` call (median of ``--repeats``), loops kept / refused.

With ``--sim``: loop search on simulated sonar (the ``loop`` scenario, seed 0, pioneer-front8 ring,
driven twice round the loop). Readings are placed on the beam axis through odometry; lap 1 gives 6 m
submaps, lap 2 a query every 1 m (the last 5 m of readings in the current odometry frame); both thinned
to one point per 0.05 m cell. Every (query, submap) pair whose true poses are within 10 m is searched
+-5 m / +-1 rad about the odometry guess; a match is true when within 0.3 m and 5 deg of the truth.
Precision and recall per min_score, then the matches above ``--sim-min-score`` at 0.1 m refined
(refine_match at 0.05 m) and passed through select_consistent on an odometry chain of their nodes.

    nice .venv/bin/python benchmarks/bench_loop_search.py [--sim]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from sonarslam.evaluation.sim.scenarios import scenario_world
from scipy.spatial import cKDTree

from sonarslam.evaluation.sim.scenarios import simulate
from sonarslam.factors.branch_bound import (HAVE_NUMBA, angular_step_rad, build_grid_stack, grid_stack_from_values,
                                            match_branch_bound, match_exhaustive, refine_match, thin_points)
from sonarslam.factors.consistency import CHI2_3DOF_99, OdometryChain, select_consistent
from sonarslam.factors.odometry import OdometryNoise
from sonarslam.factors.registration import MatchParams, to_between_covariance, transform_points
from sonarslam.factors.se2 import between, compose, interpolate_poses, inverse, wrap_angle


def wall_points(world, step: float) -> np.ndarray:
    pts = []
    for x0, y0, x1, y1 in world.segments:
        n = int(np.hypot(x1 - x0, y1 - y0) / step) + 1
        t = np.linspace(0.0, 1.0, n)
        pts.append(np.c_[x0 + t * (x1 - x0), y0 + t * (y1 - y0)])
    return np.vstack(pts)


def query(world, start: np.ndarray, heading: float, n_points: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(source points in the last pose's frame, last pose in the world)."""
    rng = np.random.default_rng(seed)
    poses = np.array([[start[0] + s * np.cos(heading), start[1] + s * np.sin(heading), heading]
                      for s in np.linspace(0.0, 2.5, 6)])
    angles = np.linspace(-np.pi, np.pi, 72, endpoint=False)
    hits = []
    for p in poses:
        r, _, _ = world.cast(np.repeat(p[None, :2], len(angles), axis=0), p[2] + angles, 5.0)
        ok = np.isfinite(r)
        a = p[2] + angles[ok]
        hits.append(np.c_[p[0] + r[ok] * np.cos(a), p[1] + r[ok] * np.sin(a)])
    hits = np.vstack(hits)
    hits = hits[rng.permutation(len(hits))[:n_points]]
    last = poses[-1]
    return transform_points(inverse(last), hits), last


def timed(f, repeats: int):
    ts, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = f()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--points", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--max-exhaustive", type=int, default=1_500_000)
    ap.add_argument("--sim", action="store_true", help="also the simulated-sonar precision study (~2 min)")
    ap.add_argument("--sim-min-score", type=float, default=0.55)
    args = ap.parse_args()

    loop = scenario_world("loop")
    hall = scenario_world("thesis-hallway")
    centre = np.array([7.8, 4.8])
    src_match, truth = query(loop, np.array([4.0, 0.0]), 0.0, args.points, 0)
    src_none, _ = query(hall, np.array([14.2, -8.0]), -np.pi / 2, args.points, 1)
    guess_match = truth + np.array([0.7, -0.4, 0.2])
    guess_none = guess_match
    print(f"query: {len(src_match)} points (match), {len(src_none)} points (no match); "
          f"max range {np.max(np.hypot(*src_match.T)):.2f} m")
    kernels = ["numpy"] + (["numba"] if HAVE_NUMBA else [])
    if HAVE_NUMBA:
        t = time.perf_counter()
        match_branch_bound(grid_stack_from_values(np.ones((4, 4)), np.zeros(2), 0.1, depth=1), np.ones((2, 2)),
                           np.zeros(3), 0.1, 0.1, 0.1, kernel="numba")
        print(f"numba kernel: first call (compile, or load from numba's cache) {time.perf_counter() - t:.2f} s")
    for cell in (0.05, 0.1):
        tgt = wall_points(loop, cell / 2)
        tgt = tgt[np.all(np.abs(tgt - centre) <= 8.0, axis=1)]
        t_build, stack = timed(lambda: build_grid_stack(tgt, cell, depth=7), args.repeats)
        print(f"\ncell {cell} m: target {len(tgt)} points, 16 m x 16 m; stack {stack.shape[1]} x {stack.shape[0]} "
              f"cells, depth {stack.depth}, {stack.nbytes / 1e6:.2f} MB, built in {t_build * 1e3:.1f} ms")
        for wxy, wyaw in ((2.0, 0.5), (5.0, 1.0)):
            for case, src, guess in (("match", src_match, guess_match), ("no match", src_none, guess_none)):
                per, found = {}, {}
                for kern in kernels:
                    t_bb, m = timed(lambda: match_branch_bound(stack, src, guess, wxy, wxy, wyaw, 0.55, kernel=kern),
                                    args.repeats)
                    st = {}
                    match_branch_bound(stack, src, guess, wxy, wxy, wyaw, 0.55, stats=st, kernel=kern)
                    per[kern] = (t_bb, st["evaluations"])
                    found[kern] = m
                step = angular_step_rad(src, cell)
                k_max = int(np.ceil(wyaw / step - 1e-9))
                n_yaw = 2 * k_max + 1
                if st["lattice_size"] <= args.max_exhaustive:
                    t_ex, ref = timed(lambda: match_exhaustive(stack, src, guess, wxy, wxy, wyaw, 0.55), 1)
                    how = "measured"
                    same = all((ref is None and f is None) or (ref is not None and f is not None and ref.offset == f.offset)
                               for f in found.values())
                else:
                    ks = np.unique(np.linspace(-k_max, k_max, 9).round().astype(int))
                    t0 = time.perf_counter()
                    for k in ks:
                        match_exhaustive(stack, src, np.r_[guess[:2], guess[2] + k * step], wxy, wxy, 0.0, 0.55,
                                         yaw_step_rad=step)
                    t_ex = (time.perf_counter() - t0) * n_yaw / len(ks)
                    how = f"extrapolated from {len(ks)} yaws"
                    same = None if len(found) == 1 else all(
                        (a is None and b is None) or (a is not None and b is not None and a.offset == b.offset)
                        for a, b in zip(found.values(), list(found.values())[1:]))
                err = ""
                if m is not None and case == "match":
                    e = np.abs(m.pose[:2] - truth[:2]).max()
                    err = f" err {e:.3f} m {abs(wrap_angle(m.pose[2] - truth[2])):.4f} rad"
                res = "None" if m is None else f"score {m.score:.3f}{err}"
                bb = "; ".join(f"{kern} {t * 1e3:.1f} ms ({ev} nodes, x{t_ex / t:.0f})" for kern, (t, ev) in per.items())
                print(f"  +-{wxy} m +-{wyaw} rad {case:8s}: {n_yaw} yaws x {(2 * int(np.ceil(wxy / cell - 1e-9)) + 1) ** 2} "
                      f"translations = {st['lattice_size']} poses; exhaustive {t_ex:.2f} s ({how}); {bb}; "
                      f"same optimum: {same}; {res}", flush=True)
        m = match_branch_bound(stack, src_match, guess_match, 2.0, 2.0, 0.5, 0.55)
        params = MatchParams(cell_size_m=cell / 2 if cell > 0.05 else 0.035)
        t_ref, r = timed(lambda: refine_match(m, src_match, tgt, params), args.repeats)
        print(f"  refine_match at {params.cell_size_m} m: {t_ref * 1e3:.0f} ms, ok {r.ok}, "
              f"err {np.abs(r.pose[:2] - truth[:2]).max():.4f} m {abs(wrap_angle(r.pose[2] - truth[2])):.4f} rad, "
              f"sigma xy {np.sqrt(np.diag(r.covariance_target)[:2]).round(4).tolist()} m")

    bench_pcm(args.repeats)
    if args.sim:
        sim_study(args.sim_min_score)


def bench_pcm(repeats: int) -> None:
    rng = np.random.default_rng(0)
    out = np.c_[np.arange(0, 40.01, 0.5), np.zeros(81), np.zeros(81)]
    back = np.c_[np.arange(40, -0.01, -0.5), np.full(81, 0.3), np.full(81, np.pi)]
    truth = np.vstack([out, [[40.3, 0.15, np.pi / 2]], back])
    odo = np.zeros_like(truth)
    for k in range(1, len(truth)):
        st = between(truth[k - 1], truth[k]) * np.array([1.01, 1.0, 1.0])
        odo[k] = compose(odo[k - 1], st + np.array([0.0, 0.0, 0.0005]) + rng.normal(0, [0.005, 0.005, 0.002]))
    chain = OdometryChain.from_noise(odo, OdometryNoise())
    sig = np.array([0.05, 0.03, 0.01])
    print(f"\nPCM: corridor of {len(truth)} nodes")
    for k_total in (20, 50, 100, 200):
        n_false = k_total // 5
        xs = rng.uniform(1.0, 34.0, k_total)
        i = np.round(xs / 0.5).astype(int)
        shift = np.r_[np.zeros(k_total - n_false), np.full(n_false, 5.0)]
        j = 82 + np.round((40 - (xs + shift)) / 0.5).astype(int)
        z = between(truth[i], truth[j]) - np.c_[shift, np.zeros((k_total, 2))] + rng.normal(0, sig, (k_total, 3))
        cov = np.repeat(np.diag(sig ** 2)[None], k_total, axis=0)
        t, r = timed(lambda: select_consistent(i, j, z, cov, chain), repeats)
        kept = r.indices
        print(f"  {k_total:3d} candidates ({n_false} aliased): {t * 1e3:.0f} ms; kept {np.sum(kept < k_total - n_false)}"
              f"/{k_total - n_false} true, {np.sum(kept >= k_total - n_false)}/{n_false} aliased; exact {r.exact}",
              flush=True)


def sim_study(min_score_pcm: float) -> None:
    rec = simulate("loop", seed=0)
    ok = np.isfinite(rec.range_m)
    sens = np.array([[s.x_m, s.y_m, s.yaw_rad] for s in rec.ring.sensors])
    maxr = np.array([s.max_range_m for s in rec.ring.sensors])
    ok &= rec.range_m < 0.98 * maxr[rec.range_sensor]
    t, sid, r = rec.range_t[ok], rec.range_sensor[ok], rec.range_m[ok]
    odo = interpolate_poses(t, rec.odom_t, rec.odom_pose)
    tru = interpolate_poses(t, rec.truth_t, rec.truth_pose)
    sp = compose(odo, sens[sid])
    pts = sp[:, :2] + r[:, None] * np.c_[np.cos(sp[:, 2]), np.sin(sp[:, 2])]      # odometry frame
    s_tru = np.r_[0, np.cumsum(np.hypot(*np.diff(tru[:, :2], axis=0).T))]
    half, total = s_tru[-1] / 2, s_tru[-1]

    def local(anchor: int, a: int, b: int) -> np.ndarray:
        return thin_points(transform_points(inverse(odo[anchor]), pts[a:b]), 0.05)

    subs = []
    for e in np.arange(0, half - 3, 6.0):
        a, b, mid = np.searchsorted(s_tru, [e, e + 6.0, e + 3.0])
        subs.append((mid, local(mid, a, b)))
    queries = []
    for e in np.arange(half + 5.0, total, 1.0):
        a, b = np.searchsorted(s_tru, [e - 5.0, e])
        queries.append((b - 1, local(b - 1, a, b)))
    print(f"\nsimulated sonar, loop scenario: {len(t)} echoes, {total:.1f} m; {len(subs)} submaps, {len(queries)} "
          f"queries; points (thinned at 0.05 m) per query median {int(np.median([len(q[1]) for q in queries]))}, "
          f"per submap {int(np.median([len(p) for _, p in subs]))}")
    found = {}
    for cell in (0.05, 0.1):
        stacks = [build_grid_stack(p, cell) for _, p in subs]
        rows, t_search = [], []
        for qi, (qn, qp) in enumerate(queries):
            for si, (sn, sp_) in enumerate(subs):
                if np.hypot(*(tru[qn, :2] - tru[sn, :2])) > 10.0:
                    continue
                true_rel = between(tru[sn], tru[qn])
                t0 = time.perf_counter()
                m = match_branch_bound(stacks[si], qp, between(odo[sn], odo[qn]), 5.0, 5.0, 1.0, min_score=0.5)
                t_search.append(time.perf_counter() - t0)
                d, _ = cKDTree(sp_).query(transform_points(true_rel, qp), k=1)
                good = m is not None and (np.hypot(*(m.pose[:2] - true_rel[:2])) < 0.3
                                          and abs(wrap_angle(m.pose[2] - true_rel[2])) < np.deg2rad(5))
                rows.append((qi, si, 0.0 if m is None else m.score, good, float(np.mean(d < 0.2)), m))
        sc = np.array([x[2] for x in rows])
        good = np.array([x[3] for x in rows])
        ov = np.array([x[4] for x in rows]) >= 0.5
        print(f"  cell {cell} m: {len(rows)} pairs within 10 m, {int(ov.sum())} overlapping >= 50 % at the truth; "
              f"search median {np.median(t_search) * 1e3:.1f} ms per pair (min_score 0.5)")
        for thr in (0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8):
            acc = sc >= thr
            print(f"    min_score {thr:.2f}: {int(acc.sum()):3d} accepted, {int((acc & good).sum()):3d} true, precision "
                  f"{(acc & good).sum() / max(acc.sum(), 1):.3f}, recall over overlapping pairs "
                  f"{(acc & good & ov).sum() / max(ov.sum(), 1):.3f}")
        found[cell] = rows
    rows = [x for x in found[0.1] if x[2] >= min_score_pcm]
    nodes = sorted({queries[x[0]][0] for x in rows} | {subs[x[1]][0] for x in rows})
    node_of = {n: k for k, n in enumerate(nodes)}
    s_odo = np.r_[0, np.cumsum(np.hypot(*np.diff(odo[:, :2], axis=0).T))]
    rot = np.r_[0, np.cumsum(np.abs(wrap_angle(np.diff(odo[:, 2]))))]
    chain = OdometryChain.from_noise(odo[nodes], OdometryNoise(), np.r_[0, np.diff(s_odo[nodes])],
                                     np.r_[0, np.diff(rot[nodes])])
    cand = []
    t0 = time.perf_counter()
    for qi, si, score, _, _, m in rows:
        (qn, qp), (sn, sp_) = queries[qi], subs[si]
        rr = refine_match(m, qp, sp_, MatchParams(cell_size_m=0.05))
        if rr.ok:
            true_rel = between(tru[sn], tru[qn])
            good = (np.hypot(*(rr.pose[:2] - true_rel[:2])) < 0.3
                    and abs(wrap_angle(rr.pose[2] - true_rel[2])) < np.deg2rad(5))
            cand.append((node_of[sn], node_of[qn], rr.pose, to_between_covariance(rr.pose, rr.covariance_target), good))
    t_ref = time.perf_counter() - t0
    i, j = np.array([c[0] for c in cand]), np.array([c[1] for c in cand])
    z, cov = np.array([c[2] for c in cand]), np.array([c[3] for c in cand])
    g = np.array([c[4] for c in cand])
    print(f"  0.1 m matches >= {min_score_pcm}: {len(rows)}, refined in {t_ref:.1f} s ({t_ref / max(len(rows), 1):.2f} s "
          f"each): {len(cand)} ok, {int(g.sum())} true (precision {g.mean():.3f})")
    for name, kw in (("PCM", {}), ("PCM + lone odometry check", dict(odometry_threshold=CHI2_3DOF_99))):
        t0 = time.perf_counter()
        res = select_consistent(i, j, z, cov, chain, **kw)
        k = res.indices
        print(f"  {name} ({(time.perf_counter() - t0) * 1e3:.0f} ms): kept {len(k)}, {int(g[k].sum())} true, "
              f"{int((~g[k]).sum())} false; precision {g[k].mean() if len(k) else float('nan'):.3f}, "
              f"true loops kept {g[k].sum() / max(g.sum(), 1):.3f}; exact {res.exact}")


if __name__ == "__main__":
    main()
