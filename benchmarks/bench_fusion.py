"""Fused readings per second: the compiled kernel against the numpy model it replaced (a benchmark, not a test).

    .venv/bin/python benchmarks/bench_fusion.py [--runs 3] [--no-intel] [--no-templates] [--compare-rev REV]

Inputs: the simulated corridor log ``thesis-hallway`` (seed 0, thesis-ez0-5 ring, 15 deg half-cone) and,
if freiburg/intel/intel.orig.bag under the datasets root (or --intel PATH) exists, the Intel lab log
(pioneer-front8 ring), both with the default configuration (35 mm cells, 2 m model range); readings
placed at their odometry poses. "Fused readings" are the readings that pass ``classify_readings``.

For each input, median (and min) of --runs runs, wall and CPU time of this process:
- kernel: ``gridmap.fuse_readings`` on all fused readings at once (1 and 2 threads) vs the numpy
  reference (``model_cells`` + ``OccupancyGrid.add``, one chunk of RENDER_CHUNK_READINGS at a time),
  and with --compare-rev the ``fuse_readings`` of gridmap/ at that git revision (loaded from a temporary
  copy, timed in turn with this one: a before/after in one process), with the cost per evaluated cell;
- render_grid: the whole final-map path (filter, sensor poses, kernel, clamp per chunk) vs the same path
  with the numpy model (the pipeline before the kernel);
and the largest log-odds difference between the two maps. Then what beam templates would give (the
cells and weights of a cone precomputed per sub-cell position bin and yaw bin, stamped by a gather-add):
the exact model at each reading's template pose (the sensor at the centre of its sub-cell bin, the yaw at
its bin, the range exact), against the exact map: largest log-odds difference, thresholded cells that
differ, and the templates' size at that resolution (--no-templates skips it). Then the JIT cost of the
first call in a fresh process (machine code from numba's cache, and compiled from scratch), and on intel
the other fixed costs: reading the bag, writing result.mcap.

Timings on a shared machine are upper bounds; CPU time excludes the time the process waited for a core.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from sonarslam.evaluation.datasets import default_datasets_root

INTEL = default_datasets_root() / "freiburg" / "intel" / "intel.orig.bag"


def timed(fn, runs: int) -> tuple[float, float, float, object]:
    """(median wall, min wall, median CPU) [s] of ``fn()`` over ``runs`` runs, and its last result."""
    walls, cpus, out = [], [], None
    for _ in range(runs):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    return statistics.median(walls), min(walls), statistics.median(cpus), out


def reference_render(rec, poses, config):
    """render_grid as it was before the kernel: model_cells + OccupancyGrid.add per chunk."""
    from sonarslam.gridmap import model_cells
    from sonarslam.pipeline.render import RENDER_CHUNK_READINGS, ReadingProjector, new_grid
    from sonarslam.factors.se2 import compose
    proj = ReadingProjector(rec, config)
    idx = np.flatnonzero(proj.used)
    grid = new_grid(config)
    for a in range(0, len(idx), RENDER_CHUNK_READINGS):
        b = idx[a:a + RENDER_CHUNK_READINGS]
        sp = compose(poses[b], proj.mount[b])
        _, i, j, dl = model_cells(sp, rec.range_m[b], proj.beta[b], proj.R[b], proj.cell_size_m, proj.params)
        grid.add(i, j, dl)
    return grid


def reference_kernel(sp, s, beta, R, c, params, chunk):
    from sonarslam.gridmap import OccupancyGrid, model_cells
    g = OccupancyGrid(c, -6.0, 6.0)
    for a in range(0, len(sp), chunk):
        sl = slice(a, a + chunk)
        _, i, j, dl = model_cells(sp[sl], s[sl], beta[sl], R[sl], c, params)
        g.add(i, j, dl)
    return g


def row(name: str, n: int, med: float, mn: float, cpu: float, ref_cpu: float | None = None) -> None:
    speed = f"  x{ref_cpu / cpu:6.1f} (CPU)" if ref_cpu else ""
    print(f"  {name:34s} {med:8.3f} {mn:8.3f} {cpu:8.3f} {n / med:12,.0f} {n / cpu:12,.0f}{speed}")


def bench_input(label: str, rec, runs: int, compare=None, templates: bool = True) -> None:
    from sonarslam.gridmap import fuse_readings
    from sonarslam.gridmap import fusion as fusion_mod
    from sonarslam.pipeline.config import Config
    from sonarslam.pipeline.render import RENDER_CHUNK_READINGS, ReadingProjector, render_grid
    from sonarslam.factors.se2 import compose

    config = Config()
    poses = rec.reading_poses()
    proj = ReadingProjector(rec, config)
    idx = np.flatnonzero(proj.used)
    n = len(idx)
    sp = compose(poses[idx], proj.mount[idx])
    s, beta, R, c = rec.range_m[idx], proj.beta[idx], proj.R[idx], proj.cell_size_m
    fuse_readings(sp[:10], s[:10], beta[:10], R[:10], c, proj.params)     # JIT / cache load outside timing
    print(f"\n{label}: {rec.n_readings:,} readings, {n:,} fused (pass classify_readings), ring {rec.ring.name} "
          f"(half-cone {np.degrees(np.median(beta)):.1f} deg), cell {c * 1000:.0f} mm, model range "
          f"{config.sonar_model.model_max_range_m} m; {runs} runs; load average {os.getloadavg()[0]:.1f}")
    print(f"  {'':34s} {'wall med':>8s} {'wall min':>8s} {'CPU med':>8s} {'readings/s wall':>12s} "
          f"{'readings/s CPU':>12s}")
    rm, rn, rc, g_ref = timed(lambda: reference_kernel(sp, s, beta, R, c, proj.params, RENDER_CHUNK_READINGS),
                              runs)
    row("kernel: numpy reference", n, rm, rn, rc)
    cpu1 = 0.0
    for T in (1, 2):
        m, mn, cpu, (acc, off) = timed(lambda: fuse_readings(sp, s, beta, R, c, proj.params, threads=T), runs)
        row(f"kernel: fuse_readings, {T} thread{'s' if T > 1 else ''}", n, m, mn, cpu, rc)
        cpu1 = cpu if T == 1 else cpu1
    cells = fusion_mod._LAST_STATS.get("cells_evaluated", 0)
    print(f"  ({cells / max(n, 1):.0f} cells evaluated per reading; "
          f"{fusion_mod._LAST_STATS.get('cells_exact', 0)} by the exact path; one thread "
          f"{cpu1 / max(cells, 1) * 1e9:.1f} ns CPU per cell)")
    if compare is not None:
        rev, old_fuse = compare
        ts = {"old": [], "new": []}
        old_fuse(sp[:10], s[:10], beta[:10], R[:10], c, proj.params)      # compiles (its own cache)
        for _ in range(max(runs, 5)):           # interleaved: both see the same load
            for k, f in (("old", old_fuse), ("new", fuse_readings)):
                c0 = time.process_time()
                f(sp, s, beta, R, c, proj.params, threads=1)
                ts[k].append(time.process_time() - c0)
        a_old, o_old = old_fuse(sp, s, beta, R, c, proj.params)
        a_new, o_new = fuse_readings(sp, s, beta, R, c, proj.params)
        same = o_old == o_new and a_old.shape == a_new.shape
        d = float(np.abs(a_old - a_new).max()) if same else float("nan")
        mo, mn_ = statistics.median(ts["old"]), statistics.median(ts["new"])
        print(f"  kernel at {rev} vs this tree, 1 thread, interleaved, CPU median of {len(ts['old'])}: "
              f"{mo:.4f} s ({n / mo:,.0f} readings/s) vs {mn_:.4f} s ({n / mn_:,.0f} readings/s), x{mo / mn_:.2f}; "
              f"same block {same}, max |difference| {d:.1e}")
    rm2, rn2, rc2, g_old = timed(lambda: reference_render(rec, poses, config), runs)
    row("render_grid: numpy model (before)", n, rm2, rn2, rc2)
    for T in (1, 2):
        os.environ["SONARSLAM_FUSION_THREADS"] = str(T)
        m, mn, cpu, (g_new, _) = timed(lambda: render_grid(rec, poses, config), runs)
        row(f"render_grid: kernel, {T} thread{'s' if T > 1 else ''}", n, m, mn, cpu, rc2)
    os.environ.pop("SONARSLAM_FUSION_THREADS", None)
    same = g_new.offset == g_old.offset and g_new.shape == g_old.shape
    d = float(np.abs(g_new.logodds - g_old.logodds).max()) if same else float("nan")
    thr = same and np.array_equal(g_new.thresholded(0.7, 0.3), g_old.thresholded(0.7, 0.3))
    print(f"  maps: same block {same}, max |log-odds difference| {d:.2e}, thresholded maps identical {thr}")
    if templates:
        template_check(sp, s, beta, R, c, proj.params, config)
    print(f"  (load average after this input {os.getloadavg()[0]:.1f})")


TEMPLATE_BINS = ((4, 0.5), (16, 0.1), (64, 0.02), (256, 0.005))   # (sub-cell bins per cell side, yaw bin deg)


def template_check(sp, s, beta, R, c, params, config) -> None:
    """The map a beam-template method would give at each resolution of TEMPLATE_BINS, against the exact one
    (both through fuse_into_grid, clamped per chunk as render_grid): a template holds the cone's cells
    sorted by range with their free and occupied increments, so that a reading takes a prefix (free) and
    the next cells up to s + w (occupied); its values are the model's at the bin's pose."""
    from sonarslam.gridmap import OccupancyGrid, fuse_into_grid
    from sonarslam.pipeline.render import RENDER_CHUNK_READINGS

    def grid(p):
        g = OccupancyGrid(c, config.grid.logodds_min, config.grid.logodds_max)
        fuse_into_grid(g, p, s, beta, R, params, chunk_readings=RENDER_CHUNK_READINGS)
        return g

    lo, hi = config.grid.free_prob, config.grid.occupied_prob
    ref = grid(sp)
    reach = float(np.nanmax(s)) + params.region1_half_width_cells * c
    cone_cells = float(np.max(beta)) * reach ** 2 / c ** 2
    print(f"  beam templates (exact model at the template pose; {ref.known().sum():,} cells known):")
    for S, deg in TEMPLATE_BINS:
        q = sp.copy()
        q[:, :2] = (np.floor(sp[:, :2] / (c / S)) + 0.5) * (c / S)
        q[:, 2] = np.round(sp[:, 2] / np.radians(deg)) * np.radians(deg)
        g = grid(q)
        i0, j0 = min(g.offset[0], ref.offset[0]), min(g.offset[1], ref.offset[1])
        nx = max(g.offset[0] + g.shape[1], ref.offset[0] + ref.shape[1]) - i0
        ny = max(g.offset[1] + g.shape[0], ref.offset[1] + ref.shape[0]) - j0
        a, b = g.window(i0, j0, nx, ny), ref.window(i0, j0, nx, ny)
        ta = OccupancyGrid.from_logodds(a, (0, 0), c).thresholded(hi, lo)
        tb = OccupancyGrid.from_logodds(b, (0, 0), c).thresholded(hi, lo)
        # templates per sub-cell bin and yaw bin over 45 deg (the lattice's 8 symmetries give the rest),
        # each the cone to the largest reach: cell offset (4 B) and two increments (2 x 8 B) a cell
        size = S * S * (45.0 / deg) * cone_cells * 20
        print(f"    sub-cell 1/{S:<3d} yaw {deg:5.3f} deg: max |log-odds difference| {np.abs(a - b).max():6.3f}, "
              f"thresholded cells differing {int((ta != tb).sum()):6,d}, touched cells differing "
              f"{int(((a != 0) != (b != 0)).sum()):5,d}; templates {size / 2**20:12,.0f} MiB")


def first_call_cost() -> None:
    code = ("import time; t=time.perf_counter(); import numpy as np; "
            "from sonarslam.gridmap import fuse_readings; t1=time.perf_counter(); "
            "fuse_readings(np.zeros((1, 3)), np.array([1.0]), 0.26, 6.5, 0.035); "
            "print(f'{t1 - t:.3f} {time.perf_counter() - t1:.3f}')")
    print("\nfirst call in a fresh process (import sonarslam.gridmap, then the first fuse_readings) [s]:")
    for label, env in (("machine code from numba's cache", {}),
                       ("compiled from scratch (empty cache)", {"NUMBA_CACHE_DIR": tempfile.mkdtemp()})):
        if not env:      # make sure the cache is filled
            subprocess.run([sys.executable, "-c", code], env=dict(os.environ), capture_output=True)
        out = subprocess.run([sys.executable, "-c", code], env={**os.environ, **env}, capture_output=True,
                             text=True, check=True).stdout.split()
        print(f"  {label:38s} import {float(out[0]):.2f}, first call {float(out[1]):.2f}")


def intel_fixed_costs(path: Path, rec, runs: int) -> None:
    from sonarslam.pipeline.config import Config
    from sonarslam.pipeline.readers import load_recording
    from sonarslam.pipeline.render import render_grid
    from sonarslam.pipeline.rings import ring_from_name
    from sonarslam.pipeline.result_mcap import write_results_mcap
    print(f"\nintel fixed costs ({runs} runs):")
    m, mn, cpu, _ = timed(lambda: load_recording(path, ring=ring_from_name("pioneer-front8")), runs)
    print(f"  read the bag ({path.stat().st_size / 1e6:.1f} MB)       wall med {m:.2f} s (min {mn:.2f}), CPU {cpu:.2f} s")
    grid, _ = render_grid(rec, rec.reading_poses(), Config())
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "result.mcap"
        m, mn, cpu, _ = timed(lambda: write_results_mcap(out, rec, rec.odom_t, rec.odom_pose, grid, 0.7, 0.3), runs)
        print(f"  write result.mcap ({out.stat().st_size / 1e6:.1f} MB)  wall med {m:.2f} s (min {mn:.2f}), CPU {cpu:.2f} s")


def fuse_at_revision(rev: str):
    """``fuse_readings`` of gridmap/ at git revision ``rev``, imported from a temporary copy (the package's
    own modules only; its numba cache goes to the temporary directory)."""
    import importlib
    root = Path(__file__).resolve().parents[1]
    names = subprocess.run(["git", "ls-tree", "--name-only", f"{rev}:gridmap"], cwd=root, capture_output=True,
                           text=True, check=True).stdout.split()
    d = Path(tempfile.mkdtemp()) / "gridmap_at_rev"
    d.mkdir()
    for name in names:
        if name.endswith(".py"):
            (d / name).write_bytes(subprocess.run(["git", "show", f"{rev}:gridmap/{name}"], cwd=root,
                                                  capture_output=True, check=True).stdout)
    sys.path.insert(0, str(d.parent))
    return importlib.import_module("gridmap_at_rev").fuse_readings


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--intel", type=Path, default=INTEL)
    ap.add_argument("--no-intel", action="store_true")
    ap.add_argument("--no-templates", action="store_true", help="skip the beam-template comparison")
    ap.add_argument("--compare-rev", default=None, help="also time fuse_readings of gridmap/ at this git revision")
    args = ap.parse_args()
    compare = None
    if args.compare_rev:
        old = fuse_at_revision(args.compare_rev)
        compare = (args.compare_rev, old)
    from sonarslam.evaluation.sim import simulate
    from sonarslam.gridmap import fusion_backend
    print(f"fusion backend: {fusion_backend()}; machine: {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.1f}")
    bench_input("thesis-hallway (simulated corridor, seed 0)", simulate("thesis-hallway", seed=0), args.runs,
                compare, not args.no_templates)
    if not args.no_intel and args.intel.exists():
        from sonarslam.pipeline.readers import load_recording
        from sonarslam.pipeline.rings import ring_from_name
        rec = load_recording(args.intel, ring=ring_from_name("pioneer-front8"))
        bench_input(f"intel ({args.intel.name})", rec, args.runs, compare, not args.no_templates)
        intel_fixed_costs(args.intel, rec, args.runs)
    elif not args.no_intel:
        print(f"\nintel: {args.intel} not found, skipped")
    first_call_cost()


if __name__ == "__main__":
    main()
