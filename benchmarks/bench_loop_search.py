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

    nice .venv/bin/python benchmarks/bench_loop_search.py
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from sonarslam.evaluation.sim.scenarios import scenario_world
from sonarslam.factors.branch_bound import (HAVE_NUMBA, angular_step_rad, build_grid_stack, grid_stack_from_values,
                                            match_branch_bound, match_exhaustive, refine_match)
from sonarslam.factors.consistency import OdometryChain, select_consistent
from sonarslam.factors.odometry import OdometryNoise
from sonarslam.factors.registration import MatchParams, transform_points
from sonarslam.pipeline.recording import between, compose, inverse, wrap_angle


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


if __name__ == "__main__":
    main()
