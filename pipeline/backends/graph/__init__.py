"""The ``graph`` back-end: short-term sonar submaps as factors in a GTSAM pose graph.

``run`` is the whole flow; each step is one module of this package and reads its own config section
(``graph.config``):

0. ``time_offset.align_odometry_time`` (``graph.odometry.time_offset_s``): the odometry's time offset
   against the readings, estimated from the readings of turns (or given), added to the odometry stamps;
   the corrected trajectory comes at the moved stamps;
1. ``odometry_prep.prepare_odometry`` (``graph.odometry``): despike, remove a heading drift per metre;
2. ``submaps.build_submaps`` (``graph.submaps``, ``graph.lines``): cut the readings into submaps and
   fuse each in its anchor's frame (``local_map`` sums several in one frame); with wall frames, where the
   frames of the submaps cut under the raw odometry agree on a calibration (``wall_search``), cut and
   fused under the odometry it corrects;
3. ``builder.GraphBuilder`` (``graph.matching``, ``sequential``, ``sparse``, ``lines``, ``loops``): one
   node per anchor, odometry, sequential or sparse, line and loop factors, added one submap at a time
   (``matching`` registers a submap against a local map);
4. ``GraphBuilder.solve`` (``graph.solver``): Levenberg-Marquardt (or GNC) over the whole graph, with the
   odometry calibration (``graph.odometry.calibration``) as variables, then every loop matched again at the
   solution and solved once more (``rematch``, ``graph.loops.rematch_passes``); or the last ISAM2 estimate
   in online mode; with ``odometry.calibration_passes`` the odometry is corrected by the estimate and steps 2-4 run
   again;
5. ``correction.correct_poses``: every odometry pose and every reading's pose corrected through its two
   surrounding anchors; the final grid by ``pipeline.render.render_grid`` (``graph.render``).

With ``graph.heading.enabled: auto`` (the default) steps 1-5 run twice, without and with the right-angle
wall frames (``heading``), and the run with them is returned unless the run without predicts held-out
readings significantly better (``pipeline.heldout``: each 20 s block of readings against the map of the other
blocks; ``heading.auto_off_min_z`` standard errors of the paired difference): the wall frames help in a
rectilinear building and bend the map of any other; no ground truth decides.
"""
from __future__ import annotations

import dataclasses
import os
import pickle
import time
from typing import Optional

import numpy as np

from sonarslam.factors.calibration import correct_odometry, segments_from_odometry
from sonarslam.factors.odometry import path_increments

from ...heldout import heldout_log_likelihood, paired_difference
from ...render import classify_readings, render_grid
from ...recording import Recording
from sonarslam.factors.se2 import interpolate_poses
from ..base import BackendResult, ProgressFn, progress_or_null, usable_cores
from .builder import GraphBuilder
from .heading import wall_frame_calibration
from .config import GraphConfig
from .correction import correct_poses
from .odometry_prep import prepare_odometry
from .submaps import Submap, build_submaps, spaced_readings
from .time_offset import align_odometry_time

__all__ = ["GraphBuilder", "GraphConfig", "Submap", "build_graph", "build_submaps", "correct_poses", "corrected_poses",
           "render_mask", "run", "run_once", "with_heading", "calibration_pass", "finish", "odometry_only"]


def build_graph(submaps: list[Submap], config, progress: Optional[ProgressFn] = None,
                recording: Optional[Recording] = None) -> GraphBuilder:
    """Every submap added to a new ``GraphBuilder`` in time order (the batch use of the builder); with
    ``recording``, each odometry factor carries the odometry samples between its anchors (calibration)."""
    c0, search = wall_search(submaps, recording, config) if recording is not None else (None, None)
    builder = GraphBuilder(config, n_expected=len(submaps), initial_calibration=c0,
                           initial_calibration_sigma=None if c0 is None else 2.0 * search["drift_step_rad_per_m"])
    builder.calibration_search = search
    segments = None
    if recording is not None and config.graph.odometry.calibration and len(submaps) > 1:
        segments = segments_from_odometry(recording.odom_t, recording.odom_pose,
                                          np.array([s.t_anchor for s in submaps]))
    report = progress_or_null(progress)
    for k, sm in enumerate(submaps):
        builder.add_submap(sm, None if segments is None or k == 0 else segments[k - 1])
        report(k + 1, len(submaps), "graph")
    return builder


def searches_walls(config) -> bool:
    """Whether a run searches the wall frames for a calibration (``wall_search``)."""
    oc = config.graph.odometry
    return bool(oc.calibration and oc.calibration_from_walls and config.graph.heading.enabled is True
                and not config.graph.solver.online)


def wall_search(submaps: list[Submap], recording: Recording, config) -> tuple[Optional[np.ndarray], Optional[dict]]:
    """``heading.wall_frame_calibration`` of the submaps under ``recording``'s odometry where it applies (wall
    frames and calibration on, ``odometry.calibration_from_walls``, batch): (calibration or None, what the
    search found); (None, None) where it does not apply."""
    if not searches_walls(config):
        return None, None
    oc = config.graph.odometry
    return wall_frame_calibration(submaps, recording.odom_t, recording.odom_pose, oc.calibration_drift_sigma_rad_per_m,
                                  oc.calibration_rotation_scale_sigma, config.graph.heading.sigma_floor_rad,
                                  oc.calibration_min_factors)


def with_heading(config, enabled: bool):
    """``config`` with ``graph.heading.enabled`` set to ``enabled`` (a copy)."""
    out = config.model_copy(deep=True)
    out.graph.heading.enabled = bool(enabled)
    return out


def run(recording: Recording, config, progress: Optional[ProgressFn] = None) -> BackendResult:
    """Graph back-end: the odometry's time offset, odometry preparation, submaps, factors, optimisation,
    corrected trajectory, grid; with ``heading.enabled: auto``, the run with wall frames unless the one without
    predicts the held-out readings significantly better (``_choose_heading``; online mode: without)."""
    t0 = time.perf_counter()
    recording, offset = align_odometry_time(recording, config.graph.odometry, online=config.graph.solver.online)
    t_offset = time.perf_counter() - t0
    result = _run_heading(recording, config, progress)
    result.extra["odometry_time_offset"] = offset
    result.timings_s["time_offset"] = t_offset
    return result


def _run_heading(recording: Recording, config, progress: Optional[ProgressFn] = None) -> BackendResult:
    """``run`` after the time offset: one run, or both runs of ``heading.enabled: auto`` and the choice."""
    if config.graph.heading.enabled != "auto":
        return run_once(recording, config, progress)
    if config.graph.solver.online:
        return run_once(recording, with_heading(config, False), progress)
    concurrent = _concurrent(config)
    if concurrent:
        (res_off, sc_off), (res_on, sc_on) = _run_pair_forked(recording, config, progress)
    else:
        res_off, sc_off = _run_scored(recording, config, False, progress)
        res_on, sc_on = _run_scored(recording, config, True, progress)
    runs, scores = [res_off, res_on], [sc_off, sc_on]
    paired = paired_difference(sc_off, sc_on)
    k = _choose_heading(sc_off, sc_on, paired, config.graph.heading.auto_off_min_z)
    chosen = runs[k]
    # the stages' times summed over both runs (both were needed to choose)
    timings = {key: sum(r.timings_s.get(key, 0.0) for r in runs) for key in sorted(set().union(*(r.timings_s for r in runs)))}
    chosen.timings_s.clear()
    chosen.timings_s.update(timings)
    chosen.extra["heading_selection"] = {
        "chosen": "on" if k else "off", "concurrent": concurrent, "on_minus_off": paired.as_dict(),
        **{name: {"heldout_mean_ll": sc.mean_ll, "scored": sc.scored, "unknown": sc.unknown,
                  "loop_closures_accepted": r.extra.get("loop_closures_accepted"),
                  "loop_closures_tried": r.extra.get("loop_closures_tried")}
           for name, sc, r in zip(("off", "on"), scores, runs)}}
    return chosen


def _choose_heading(sc_off, sc_on, paired, off_min_z: float) -> int:
    """1 (the run with wall frames) unless the run without predicts the held-out readings better by at
    least ``off_min_z`` standard errors of the paired difference (``heldout.paired_difference``); 0 where
    the run with them scored nothing. Within the noise the wall frames stay (docs/experiments.md)."""
    if not sc_on.scored:
        return 0
    if not sc_off.scored:
        return 1
    if not np.isfinite(paired.z):        # too short a log for an error (under two blocks): the means
        return 1 if sc_on.mean_ll >= sc_off.mean_ll else 0
    return 0 if paired.z <= -off_min_z else 1


def _run_scored(recording: Recording, config, enabled: bool, progress: Optional[ProgressFn] = None):
    """One run of ``auto`` (wall frames ``enabled`` or not) and its held-out readings' score."""
    res = run_once(recording, with_heading(config, enabled), progress)
    t1 = time.perf_counter()
    score = heldout_log_likelihood(recording, res.t, res.poses, config)
    res.timings_s["heading_select"] = time.perf_counter() - t1
    return res, score


def _concurrent(config) -> bool:
    """Whether ``auto`` runs its two runs at once: ``heading.auto_concurrent``, $SONARSLAM_GRAPH_PROCESSES not
    1 (the suite runners and Ray workers set it), ``fork`` available, more than one core for this process,
    and not inside a daemonic worker (the suite runners' forked workers run
    one job per core already, and a daemonic process may not have children)."""
    if not config.graph.heading.auto_concurrent:
        return False
    if os.environ.get("SONARSLAM_GRAPH_PROCESSES", "").strip() == "1":
        return False                       # a runner that gives each job one core (evaluation.threads)
    import multiprocessing as mp
    if "fork" not in mp.get_all_start_methods() or mp.current_process().daemon:
        return False
    return usable_cores() > 1


def _pair_child(conn, recording: Recording, config) -> None:   # runs in the forked child
    try:
        out = ("result", _run_scored(recording, config, False))
    except BaseException as e:  # noqa: BLE001 - everything goes back to the parent
        import traceback
        try:
            pickle.dumps(e)
            out = ("error", e, traceback.format_exc())
        except Exception:  # noqa: BLE001 - an exception that does not pickle
            out = ("error", RuntimeError(f"{type(e).__name__}: {e}"), traceback.format_exc())
    conn.send(out)
    conn.close()


def _run_pair_forked(recording: Recording, config, progress: Optional[ProgressFn]):
    """The runs without and with wall frames at once: without in a forked child (the recording shared,
    not copied; its result pickled back), with in this process (which reports the progress). Each run is
    the same computation as in a serial ``run``, so the results do not depend on the scheduling."""
    import multiprocessing as mp
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    p = ctx.Process(target=_pair_child, args=(child, recording, config), daemon=True)
    p.start()
    child.close()
    try:
        on = _run_scored(recording, config, True, progress)
        try:
            msg = parent.recv()
        except EOFError:
            msg = None
    except BaseException:
        p.kill()                 # this run failed (or was interrupted): the other one is not needed
        raise
    finally:
        parent.close()
        p.join()
    if msg is None:
        raise RuntimeError(f"graph: the run without wall frames (forked) exited with code {p.exitcode} "
                           "without a result")
    if msg[0] == "error":
        raise msg[1] from RuntimeError(f"in the forked run without wall frames:\n{msg[2]}")
    return msg[1], on


def run_once(recording: Recording, config, progress: Optional[ProgressFn] = None) -> BackendResult:
    """One graph run with the heading model as configured (``heading.enabled`` true or false)."""
    cfg = config.graph
    timings: dict[str, float] = {}

    def add_time(key: str, t_start: float) -> None:
        timings[key] = timings.get(key, 0.0) + time.perf_counter() - t_start

    t0 = time.perf_counter()
    original = recording
    prepared, odo_info = prepare_odometry(original, config)
    add_time("prepare_odometry", t0)
    extra: dict = {"registration": cfg.matching.front_end, "online": bool(cfg.solver.online), **odo_info}
    calibration = np.zeros(3)          # applied to the prepared odometry before the submaps are cut
    passes = []
    recording = prepared
    for n_pass in range(cfg.odometry.calibration_passes + 1 if cfg.odometry.calibration else 1):
        t0 = time.perf_counter()
        if n_pass == 0 and searches_walls(config):
            # The wall frames of the submaps cut under the raw odometry (nothing fused): where they agree on
            # a calibration, the submaps are cut and fused under the odometry it corrects, and the graph
            # estimates what is left.
            c0, search = wall_search(build_submaps(recording, config, fuse=False), recording, config)
            if c0 is not None:
                extra["calibration_wall_search"] = search
                calibration = c0
                recording = dataclasses.replace(prepared, odom_pose=correct_odometry(prepared.odom_pose, c0))
        submaps = build_submaps(recording, config, progress)
        add_time("submaps", t0)
        extra["submaps"] = len(submaps)
        if not submaps:
            return odometry_only(original, recording, config, timings, extra)
        t0 = time.perf_counter()
        builder = build_graph(submaps, config, progress, recording)
        add_time("graph", t0)
        for k, v in builder.timings.items():
            timings[f"graph_{k}"] = timings.get(f"graph_{k}", 0.0) + v
        t0 = time.perf_counter()
        solution = builder.solve()
        add_time("optimize", t0)
        if solution.calibration is None:      # off, or held at zero for want of support
            break
        passes.append(calibration_pass(builder, solution))
        if n_pass == cfg.odometry.calibration_passes or len(submaps) < 2:
            break
        # The submaps were fused under the raw odometry: cut and fuse them again from the odometry corrected
        # by the estimate, and let the graph estimate what is left.
        calibration = calibration + solution.calibration
        t0 = time.perf_counter()
        recording = dataclasses.replace(prepared, odom_pose=correct_odometry(prepared.odom_pose, calibration))
        add_time("prepare_odometry", t0)
    if passes:
        extra["calibration_passes"] = passes
    return finish(original, recording, submaps, builder, solution, config, timings, extra, calibration, progress)


def calibration_pass(builder: GraphBuilder, solution) -> dict:
    """What a solve estimated of the odometry calibration: the estimate, its chi-square against zero and its
    sigmas (the graph's marginal covariance; None where it has none)."""
    cov = builder.calibration_covariance(solution)
    chi2 = float(solution.calibration @ np.linalg.solve(cov, solution.calibration)) if cov is not None else 0.0
    return {"calibration": [float(v) for v in solution.calibration], "chi2": chi2,
            "sigmas": None if cov is None else np.sqrt(np.diag(cov)).tolist()}


def finish(original: Recording, recording: Recording, submaps: list[Submap], builder: GraphBuilder, solution,
           config, timings: dict, extra: dict, calibration: Optional[np.ndarray] = None,
           progress: Optional[ProgressFn] = None) -> BackendResult:
    """From a solved graph to the result (the batch run's last steps; the live mapper ends with them too):
    the calibration summary, ``recording``'s odometry corrected by the last solve's calibration, the
    trajectory and the readings corrected through the anchors, the final grid, the extras. ``calibration``:
    what earlier passes already applied to ``recording`` (default none)."""
    def add_time(key: str, t_start: float) -> None:
        timings[key] = timings.get(key, 0.0) + time.perf_counter() - t_start

    if config.graph.odometry.calibration:
        last = np.zeros(3) if solution.calibration is None else solution.calibration
        total = last if calibration is None else calibration + last
        extra["calibration"] = {"drift_rad_per_m": float(total[0]), "distance_scale": float(total[1]),
                                "rotation_scale": float(total[2]), "held_at_zero": solution.calibration is None}
        if builder.calibration_search is not None:
            extra["calibration"]["wall_search"] = builder.calibration_search
        if np.any(last != 0):
            # the odometry between anchors, under the last pass's residual calibration
            recording = dataclasses.replace(recording, odom_pose=correct_odometry(recording.odom_pose, last))
    t0 = time.perf_counter()
    anchors = builder.on_start(solution.poses)
    t_anchor = np.array([s.t_anchor for s in submaps])
    poses, poses_r = corrected_poses(original, recording, t_anchor, anchors)
    add_time("correct", t0)
    t0 = time.perf_counter()
    grid, counts = render_grid(recording, poses_r, config, mask=render_mask(recording, config), progress=progress)
    add_time("render_map", t0)
    extra.update(builder.details(solution))
    extra.update({"submap_points_mean": float(np.mean([len(s.points) for s in submaps])),
                  "anchor_t": t_anchor.tolist(), "anchor_end_t": [float(recording.range_t[s.stop - 1]) for s in submaps],
                  "anchor_odom": [s.anchor_odom.tolist() for s in submaps], "anchor_poses": anchors.tolist()})
    return BackendResult("graph", original.odom_t.copy(), poses, grid, counts, timings, extra,
                         pose_graph=(anchors.copy(), builder.edges()))


def corrected_poses(original: Recording, recording: Recording, t_anchor: np.ndarray, anchors: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The corrected trajectory at every odometry stamp of ``original`` and the corrected pose of every
    reading, each through its two surrounding anchors; ``recording`` is the odometry the submaps were cut
    from (``original`` prepared and calibrated, or ``original`` itself)."""
    anchor_odom = interpolate_poses(t_anchor, recording.odom_t, recording.odom_pose)
    odom_out = (original.odom_pose if recording is original
                else interpolate_poses(original.odom_t, recording.odom_t, recording.odom_pose))
    poses = correct_poses(original.odom_t, odom_out, t_anchor, anchor_odom, anchors)
    poses_r = correct_poses(recording.range_t, recording.reading_poses(), t_anchor, anchor_odom, anchors)
    return poses, poses_r


def render_mask(recording: Recording, config) -> Optional[np.ndarray]:
    """One reading per sensor per ``render.reading_spacing_*`` of motion: a slow robot's consecutive
    readings repeat each other, and the render's cost should grow with the path, not the sample rate. The
    readings left out are counted by render_grid as masked_out. None: every used reading."""
    rc = config.graph.render
    if rc.reading_spacing_m <= 0 and rc.reading_spacing_rad <= 0:
        return None
    used, _ = classify_readings(recording, config.sonar_model)
    cum_d, cum_r = path_increments(recording.odom_pose)
    return spaced_readings(recording, used, np.interp(recording.range_t, recording.odom_t, cum_d),
                           np.interp(recording.range_t, recording.odom_t, cum_r),
                           rc.reading_spacing_m, rc.reading_spacing_rad)


def odometry_only(original: Recording, recording: Recording, config, timings: dict, extra: dict) -> BackendResult:
    """No readings: the odometry is all there is (one node, nothing to optimise)."""
    grid, counts = render_grid(recording, np.zeros((0, 3)), config)
    extra.update({"nodes": 0, "factors": {}, "loop_closures_accepted": 0, "loop_closures_rejected": 0,
                  "optimizer_iterations": 0, "final_error": 0.0, "registration_rejected": {}, "loops": []})
    return BackendResult("graph", original.odom_t.copy(), original.odom_pose.copy(), grid, counts, timings, extra)
