"""Configuration of the graph back-end, nested by the component that reads it.

``GraphConfig`` has one section per step of ``graph.run`` (``submaps``, ``odometry``, ``matching``,
``sequential``, ``sparse``, ``lines``, ``loops``, ``solver``, ``render``); each step receives its own
section. Why each default is what it is, with the measurements behind it, is in
``docs/experiments.md`` (graph back-end); a line here says what a key does.

A configuration written for the first generation (90 flat keys such as ``submap_max_range_m``) is refused
with a message naming the new key (``LEGACY_KEYS``).
"""
from __future__ import annotations

from typing import Any, Literal, Optional, Union

from pydantic import Field, model_validator

from sonarslam.gridmap.config import StrictModel


class _Section(StrictModel):
    """A section of the graph config: strict values (finite floats, ints, no unknown keys; StrictModel)."""


class SubmapConfig(_Section):
    """Short-term submaps (``graph.submaps``)."""
    max_range_m: Optional[float] = Field(4.5, gt=0.0)          # readings used up to this range (None = sensor max)
    # Readings at or beyond this range give their free cone only, no occupied arc (None = all arcs).
    occupied_max_range_m: Optional[float] = Field(3.0, gt=0.0)
    free_weight: float = Field(0.25, ge=0.0, le=1.0)           # multiplies free-space log-odds in submaps
    # A submap with fewer near occupied cells than this is rebuilt with its far arcs too (an open area).
    sparse_min_points: int = Field(25, ge=0)
    reading_spacing_m: float = Field(0.05, ge=0.0)             # one reading per sensor per this much path
    reading_spacing_rad: float = Field(0.05, ge=0.0)           # ... or this much rotation
    maturity_readings: int = Field(3000, ge=1)                 # a submap closes at this many readings
    max_distance_m: float = Field(2.5, gt=0.0)                 # ... or this much path
    max_rotation_rad: float = Field(1.6, gt=0.0)               # ... or this much summed turning
    occupied_logodds: float = Field(3.0, gt=0.0)               # cells at or above: the submap's points
    # The points a submap is matched with: "arcs", the occupied cells of its fused grid (each reading's
    # arc painted with the sonar model, where the arcs of several readings agree); "axis", each echo's
    # point on its sensor's axis (one cell per echo below occupied_max_range_m), the cone ignored.
    # Measured 2026-12-21 (docs/experiments.md, "cone geometry").
    points: Literal["arcs", "axis"] = "arcs"


class OdometryConfig(_Section):
    """Odometry factors and preparation of the odometry stream (``graph.odometry``)."""
    # Noise: variance linear in distance and rotation (factors.odometry.OdometryNoise).
    floor_xy_m: float = Field(0.005, gt=0.0)
    xy_var_m2_per_m: float = Field(4e-4, ge=0.0)
    floor_yaw_rad: float = Field(0.002, gt=0.0)
    yaw_var_rad2_per_m: float = Field(1e-4, ge=0.0)
    yaw_var_rad2_per_rad: float = Field(4e-4, ge=0.0)
    # Calibration variables in the graph (factors.calibration): heading drift per metre, distance scale and
    # rotation scale, weak zero-mean priors, estimated with the poses; the submaps are then rebuilt from
    # the odometry corrected by the estimate and the graph solved again, up to calibration_passes times.
    calibration: bool = True
    calibration_drift_sigma_rad_per_m: float = Field(0.1, gt=0.0)
    # Distance scale: off in effect (a corridor's line factors at a slight angle pulled it to -2.6 %,
    # hallway ATE 0.48 m against 0.06 m); drift and rotation scale are what the data show.
    calibration_distance_scale_sigma: float = Field(1e-4, gt=0.0)
    calibration_rotation_scale_sigma: float = Field(0.05, gt=0.0)
    # With wall frames on, where the submaps' frames agree beyond chance on a calibration (a global search
    # over drift and rotation scale, heading.wall_frame_calibration), the submaps are fused again under it and
    # the calibration variable starts from the search on those; else at zero.
    calibration_from_walls: bool = True
    calibration_every_submaps: int = Field(10, ge=1)           # re-solve to update the estimate this often
    # A global variable needs broad support: with fewer non-odometry factors than this (lines, sequential,
    # sparse, kept loops) the calibration is held at zero (measured: open-hall's two sparse factors alone
    # pulled the drift to -2 deg/m, ATE 1.26 m against 0.16 m).
    calibration_min_factors: int = Field(10, ge=0)
    # Measured 2026-12-16: one rebuild pass cost fr079 (1.46 -> 1.68 m) and loop seeds 1/2 (0.021 / 0.024
    # -> 0.031 / 0.043 m): off by default.
    calibration_passes: int = Field(0, ge=0)
    # Drop samples that leave the path and come back (graph.odometry.despike_odometry).
    despike: bool = False
    despike_tolerance_m: float = Field(0.01, gt=0.0)
    despike_tolerance_rad: float = Field(0.02, gt=0.0)
    # A known heading drift per metre of path, removed before anything else.
    yaw_bias_rad_per_m: float = 0.0
    # The odometry's time offset against the range readings [s], added to the odometry stamps before
    # anything else: a number, or "auto", estimated from the readings (graph.time_offset; applied only when it
    # makes the end points of turning stretches clearly sharper; none in online mode, which has no whole log),
    # searched within +-time_offset_max_s.
    time_offset_s: Union[Literal["auto"], float] = "auto"
    time_offset_max_s: float = Field(0.5, gt=0.0)

    @model_validator(mode="before")
    @classmethod
    def _refuse_refine_passes(cls, data: Any) -> Any:
        # The first generation's drift refinement from a solved graph is the calibration variable now.
        if isinstance(data, dict):
            for key in ("yaw_bias_refine_passes", "yaw_bias_refine_tol_rad_per_m", "yaw_bias_auto",
                        "yaw_bias_max_rad_per_m", "yaw_bias_step_rad_per_m", "yaw_bias_window_m",
                        "yaw_bias_path_m"):
                if key in data:
                    raise ValueError(f"odometry.{key} is gone: the drift is estimated in the graph "
                                     "(graph.odometry.calibration, calibration_passes)")
        return data


class MatchingConfig(_Section):
    """The registration front-end shared by sequential, sparse and loop matches (``graph.matching``)."""
    front_end: Literal["correlative", "icp", "kiss"] = "correlative"
    icp_method: Literal["point_to_point", "gicp"] = "point_to_point"
    yaw_step_rad: float = Field(0.0087266, gt=0.0)             # 0.5 deg
    field_sigma_m: float = Field(0.05, gt=0.0)
    field_floor: float = Field(0.05, gt=0.0, lt=1.0)
    score_temperature: float = Field(0.25, gt=0.0)
    inlier_distance_m: float = Field(0.07, gt=0.0)
    min_source_points: int = Field(25, ge=1)
    min_target_points: int = Field(25, ge=1)
    # A cropped match is tried only if this fraction of the source's points lies where the target has evidence.
    min_overlap_fraction: float = Field(0.3, ge=0.0, le=1.0)
    icp_max_correspondence_m: float = Field(0.15, gt=0.0)
    # Mutual carving: occupied cells of one side deep in the other's free space dropped (None = none).
    carve_free_logodds: Optional[float] = Field(3.0, gt=0.0)
    carve_margin_cells: int = Field(3, ge=0)
    # The local map of a sequential or sparse match: the submaps of the last this much path.
    local_map_distance_m: float = Field(5.0, gt=0.0)


class SequentialConfig(_Section):
    """Scan-to-map factors between consecutive submaps (``graph.sequential``; off by default)."""
    enabled: bool = False
    crop: bool = True                                          # crop both sides to their common known area
    gate_chi2: Optional[float] = Field(11.34, gt=0.0)          # odometry gate, chi-square 3 dof (None = none)
    robust: bool = False                                       # the loops' robust kernel on these factors
    window_xy_m: float = Field(0.2, ge=0.0)
    window_yaw_rad: float = Field(0.1, ge=0.0)
    prior_sigma_xy_m: Optional[float] = Field(0.1, gt=0.0)     # search prior about the guess
    prior_sigma_yaw_rad: float = Field(0.05, gt=0.0)
    min_inlier_fraction: float = Field(0.45, ge=0.0, le=1.0)
    extra_sigma_xy_m: float = Field(0.0, ge=0.0)               # added in quadrature (sequential and sparse)
    extra_sigma_yaw_rad: float = Field(0.0, ge=0.0)


class SparseConfig(_Section):
    """Open-area factors: a sparse submap matched uncropped, tied to the submap it matched (``graph.sparse``)."""
    enabled: bool = True
    min_inlier_fraction: float = Field(0.3, ge=0.0, le=1.0)
    gate_chi2: Optional[float] = Field(None, gt=0.0)           # odometry gate (None = the Cauchy kernel alone)


class LinesConfig(_Section):
    """Collinear-wall factors between a submap and its previous neighbours (``graph.lines``)."""
    enabled: bool = True
    neighbours: int = Field(3, ge=1)
    # The lines' direction sigmas times this. At the simulated truth the line factors' median chi2 is 3.5
    # times a right covariance's at 1.0 (1.25 at 2.0); 2.0 improves every simulated run but made aces'
    # heading choice fail on 2 of 7 perturbed draws (0.27, 0.15 m), and with the paired heading choice and
    # the free building frame it gives intel 0.087 m: not changed (docs/experiments.md, 2026-12-22 night, late).
    sigma_scale: float = Field(1.0, gt=0.0)
    occupied_logodds: float = Field(1.5, gt=0.0)
    inlier_m: float = Field(0.04, gt=0.0)
    min_points: int = Field(25, ge=2)
    min_length_m: float = Field(1.0, gt=0.0)
    max_rotation_rad: float = Field(0.3, ge=0.0)               # submaps that turned more give no lines
    max_sagitta_m: float = Field(0.015, gt=0.0)
    max_angle_rad: float = Field(0.05, gt=0.0)
    max_offset_m: float = Field(0.15, gt=0.0)
    max_gap_m: float = Field(3.0, ge=0.0)


class HeadingConfig(_Section):
    """``heading``: walls that meet at right angles fix each submap's heading (a rectilinear building).
    ``auto`` (default): the run with them and the run without; the one with them kept unless the one without
    predicts held-out readings significantly better (``graph.run``; docs/experiments.md, 2026-12-16 and
    2026-12-22 late); the online mode runs without."""
    enabled: Union[bool, Literal["auto"]] = "auto"             # measure the submaps' wall frames
    # auto: its two runs at once, the one without the frames in a forked process (the same results)
    auto_concurrent: bool = True
    # auto: the run without the frames is kept only where it predicts the held-out readings better by at
    # least this many standard errors (paired over the readings both score, errors over 20-s blocks)
    auto_off_min_z: float = Field(2.0, ge=0.0)
    factors: bool = True                                       # heading factors from them
    # the map's yaw left to the heading factors' consensus instead of the first anchor's (whose building
    # frame, one wall frame's, would bend the map by its error); the result turned back onto the start
    free_building_frame: bool = True
    loop_check: bool = True                                    # loops whose yaw contradicts them refused
    transfer_submaps: int = Field(2, ge=0)                     # a neighbour's frame serves within this
    echo_max_range_m: float = Field(3.0, gt=0.0)               # echo points up to this range
    inlier_m: float = Field(0.05, gt=0.0)                      # a run's points within this of its chord
    max_rms_m: float = Field(0.02, gt=0.0)                     # ... and this rms of its fitted line
    min_points: int = Field(5, ge=3)
    min_line_length_m: float = Field(0.5, gt=0.0)
    max_gap_m: float = Field(0.3, gt=0.0)                      # between consecutive points of a run
    max_run_turn_rad: float = Field(0.1, ge=0.0)               # the robot turned at most this along a run
    side_run_turn_rad: float = Field(0.3, ge=0.0)              # ... for a side-looking sensor
    min_total_length_m: float = Field(1.0, gt=0.0)             # summed run length a submap needs
    inlier_angle_rad: float = Field(0.09, gt=0.0)              # runs within this of the mode, folded
    min_inlier_fraction: float = Field(0.6, gt=0.0, le=1.0)    # ... hold this much of the run length
    run_sigma_rad: float = Field(0.05, gt=0.0)                 # one run's direction about the wall's
    sigma_floor_rad: float = Field(0.03, gt=0.0)               # a submap's wall frame, at best
    min_gate_rad: float = Field(0.15, gt=0.0)                  # the residual gate, at least
    robust: bool = True                                        # the loops' kernel on heading factors
    max_residual_rad: float = Field(0.6, gt=0.0, lt=0.785)     # gate cap, short of the pi/4 ambiguity


class InjectedLoop(_Section):
    """A loop factor between the submaps nearest to two fractions of the run (0 = first, 1 = last),
    measuring ``pose`` (later anchor in the earlier anchor's frame) with the given sigmas."""
    from_fraction: float = Field(ge=0.0, le=1.0)
    to_fraction: float = Field(ge=0.0, le=1.0)
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sigma_xy_m: float = Field(0.03, gt=0.0)
    sigma_yaw_rad: float = Field(0.01, gt=0.0)


class LoopsConfig(_Section):
    """Loop closures (``graph.loops``): ``search`` picks the front-end (``graph.loops`` module docstring)."""
    enabled: bool = True
    # local_map (default): the submap against a local map of the old submaps near its estimate, correlative
    # search in a window growing with the path since the last tie-down (first generation); bnb: the last
    # query_distance_m of submaps against every old submap in reach, branch and bound over grid stacks,
    # window from the odometry uncertainty, pairwise-consistent sets only (graph.loops). Measured 2026-12-16
    # (docs/experiments.md): local_map better on thesis-room (0.048 vs 0.185 m), loop (0.020 vs 0.030 m) and
    # intel with a known drift (1.00 vs 2.73 m); bnb finds almost no sonar matches above its score threshold.
    search: Literal["bnb", "local_map"] = "local_map"
    query_distance_m: float = Field(5.0, gt=0.0)
    # The target of a search: each old submap in reach with its path neighbours (grid stacks cached), or
    # the local map of every old submap in reach together (one search per query, built for it).
    target: Literal["submap", "local_map"] = "submap"
    target_span_m: float = Field(2.5, ge=0.0)                  # neighbours of a target submap within this path
    grid_cell_m: float = Field(0.1, gt=0.0)                    # branch-and-bound lattice cell
    bnb_depth: int = Field(7, ge=0, le=12)
    max_filter_cells: int = Field(3, ge=1)
    min_score: float = Field(0.6, gt=0.0, le=1.0)              # lattice score in [0, 1]
    window_sigmas: float = Field(3.0, gt=0.0)                  # window = this many odometry sigmas
    min_window_xy_m: float = Field(0.3, ge=0.0)
    max_window_xy_m: float = Field(5.0, gt=0.0)
    min_window_yaw_rad: float = Field(0.06, ge=0.0)
    max_window_yaw_rad: float = Field(1.0, gt=0.0)
    # A candidate whose chi-square distance from the odometry chain's prediction (both covariances) exceeds
    # this is not added (None = no gate).
    odometry_gate_chi2: Optional[float] = Field(None, gt=0.0)
    # Pairwise consistency (PCM): two loops agree when their cycle through the odometry is within this
    # chi-square (3 dof); only the largest agreeing set enters the graph, once it holds min_consistent.
    consistency: bool = False          # the local_map search's loops through PCM too (bnb: always)
    consistency_chi2: float = Field(11.34, gt=0.0)
    min_consistent: int = Field(2, ge=1)
    # At the solution, loops whose squared whitened residual exceeds this are dropped, solve again (None = no).
    prune_chi2: Optional[float] = Field(11.34, gt=0.0)
    # --- local_map search (first generation) ---
    search_radius_m: float = Field(4.0, ge=0.0)                # old submaps within this of the estimate
    min_separation_m: float = Field(8.0, ge=0.0)               # ... and at least this much path ago
    window_xy_m: float = Field(2.0, ge=0.0)                    # largest search window
    window_yaw_rad: float = Field(0.25, ge=0.0)
    # The window grows with the path since the estimate was last tied down, from the tracking window:
    # "graph", the path between the two anchors that no kept loop spans (the shortest way through the kept
    # loops); "last_loop" (first generation), the path since the latest kept loop anywhere.
    drift_path: Literal["graph", "last_loop"] = "graph"
    drift_xy_per_m: float = Field(0.04, ge=0.0)
    drift_yaw_per_m: float = Field(0.006, ge=0.0)
    tracking_window_xy_m: float = Field(0.3, ge=0.0)
    tracking_window_yaw_rad: float = Field(0.06, ge=0.0)
    min_inlier_fraction: float = Field(0.6, ge=0.0, le=1.0)
    # Refuse a loop match whose score surface is flat in yaw (its structure too near the anchor to fix a
    # heading; the matcher caps its sigma). Off: on the Freiburg logs 3 of 18 such loops were true and it
    # raises their loop precision, but the crazyflie rice log's held-out likelihood drops 0.13 nats per
    # reading without them (docs/experiments.md, 2026-12-22 midday).
    refuse_unconstrained_yaw: bool = False
    max_per_submap: int = Field(1, ge=0)
    extra_sigma_xy_m: float = Field(0.0, ge=0.0)               # added in quadrature to the measured covariance
    extra_sigma_yaw_rad: float = Field(0.0, ge=0.0)
    kernel: Literal["cauchy", "gnc"] = "cauchy"
    kernel_scale: float = Field(1.0, gt=0.0)                   # whitened units
    accept_weight: float = Field(0.5, gt=0.0, lt=1.0)          # robust weight below this: counted rejected
    # The loops matched again at the solution, this many times, each followed by a solve (graph/rematch.py):
    # both ends as local maps of the submaps within rematch_span_m of path, in a window about the solution's
    # relative pose; the new pose replaces the measurement, the covariance stays (docs/experiments.md,
    # 2026-12-22 evening: intel 0.084 -> 0.075 m, loop precision up on all three Freiburg logs).
    rematch_passes: int = Field(1, ge=0)
    rematch_span_m: float = Field(5.0, ge=0.0)
    rematch_window_xy_m: float = Field(0.3, ge=0.0)
    rematch_window_yaw_rad: float = Field(0.1, ge=0.0)
    debug_injected: list[InjectedLoop] = Field(default_factory=list)   # tests and benchmarks only


class SolverConfig(_Section):
    """Optimisation (``graph.solver``)."""
    online: bool = False                                       # ISAM2, one update per submap, in time order
    max_iterations: int = Field(100, ge=1)
    relative_error_tol: float = Field(1e-6, gt=0.0)
    prior_sigma_xy_m: float = Field(0.001, gt=0.0)             # prior on the first anchor
    prior_sigma_yaw_rad: float = Field(0.001, gt=0.0)
    # The kernel of the last batch solve over every loop the run made (None: loops.kernel, as during the
    # run). GNC starts convex, so a true loop far from the drifted running estimate can still pull, where
    # Cauchy from that estimate switches it off (docs/experiments.md, "the last solve under GNC").
    final_kernel: Optional[Literal["cauchy", "gnc"]] = "gnc"
    # Every this many loops added, the running estimate is solved again by GNC after its Cauchy solve (None:
    # never), so that the loop searches after it look where a true loop the Cauchy estimate could not reach
    # has put the robot (docs/experiments.md, "GNC every 20 loops on the running estimate"). Batch mode only.
    gnc_every_loops: Optional[int] = Field(20, ge=1)


class RenderConfig(_Section):
    """The final map (``graph.render``): one reading per sensor per this much motion (0 and 0: every one)."""
    reading_spacing_m: float = Field(0.02, ge=0.0)
    reading_spacing_rad: float = Field(0.02, ge=0.0)


# First-generation flat key -> (section, key). Kept only to refuse old files with a useful message.
LEGACY_KEYS: dict[str, tuple[str, str]] = {
    **{f"submap_{k}": ("submaps", k) for k in (
        "max_range_m", "occupied_max_range_m", "free_weight", "sparse_min_points", "reading_spacing_m",
        "reading_spacing_rad", "maturity_readings", "max_distance_m", "max_rotation_rad", "occupied_logodds")},
    **{f"odometry_{k}": ("odometry", k) for k in (
        "floor_xy_m", "xy_var_m2_per_m", "floor_yaw_rad", "yaw_var_rad2_per_m", "yaw_var_rad2_per_rad",
        "despike", "despike_tolerance_m", "despike_tolerance_rad", "yaw_bias_rad_per_m")},
    **{f"odometry_{k}": ("odometry", "calibration") for k in (
        "yaw_bias_auto", "yaw_bias_max_rad_per_m", "yaw_bias_step_rad_per_m", "yaw_bias_window_m",
        "yaw_bias_path_m")},
    "odometry_yaw_bias_refine_passes": ("odometry", "calibration"),
    "odometry_yaw_bias_refine_tol_rad_per_m": ("odometry", "calibration"),
    **{k: ("solver", k) for k in ("prior_sigma_xy_m", "prior_sigma_yaw_rad", "online", "max_iterations",
                                  "relative_error_tol")},
    "registration": ("matching", "front_end"),
    **{k: ("matching", k) for k in (
        "icp_method", "yaw_step_rad", "field_sigma_m", "field_floor", "score_temperature", "inlier_distance_m",
        "min_source_points", "min_target_points", "min_overlap_fraction", "icp_max_correspondence_m",
        "carve_free_logodds", "carve_margin_cells", "local_map_distance_m")},
    "sequential": ("sequential", "enabled"),
    "min_inlier_fraction": ("sequential", "min_inlier_fraction"),
    **{f"sequential_{k}": ("sequential", k) for k in (
        "crop", "gate_chi2", "robust", "window_xy_m", "window_yaw_rad", "prior_sigma_xy_m",
        "prior_sigma_yaw_rad", "extra_sigma_xy_m", "extra_sigma_yaw_rad")},
    "sparse_sequential": ("sparse", "enabled"),
    "sparse_min_inlier_fraction": ("sparse", "min_inlier_fraction"),
    "sparse_gate_chi2": ("sparse", "gate_chi2"),
    "line_factors": ("lines", "enabled"),
    **{f"line_{k}": ("lines", k) for k in (
        "neighbours", "sigma_scale", "occupied_logodds", "inlier_m", "min_points", "min_length_m",
        "max_rotation_rad", "max_sagitta_m", "max_angle_rad", "max_offset_m", "max_gap_m")},
    "loop_closures": ("loops", "enabled"),
    "debug_injected_loops": ("loops", "debug_injected"),
    **{f"loop_{k}": ("loops", k) for k in (
        "search_radius_m", "min_separation_m", "window_xy_m", "window_yaw_rad", "drift_xy_per_m",
        "drift_yaw_per_m", "tracking_window_xy_m", "tracking_window_yaw_rad", "min_inlier_fraction",
        "max_per_submap", "extra_sigma_xy_m", "extra_sigma_yaw_rad", "kernel", "kernel_scale", "accept_weight")},
    **{f"render_{k}": ("render", k) for k in ("reading_spacing_m", "reading_spacing_rad")},
}


class GraphConfig(_Section):
    submaps: SubmapConfig = Field(default_factory=SubmapConfig)
    odometry: OdometryConfig = Field(default_factory=OdometryConfig)
    matching: MatchingConfig = Field(default_factory=MatchingConfig)
    sequential: SequentialConfig = Field(default_factory=SequentialConfig)
    sparse: SparseConfig = Field(default_factory=SparseConfig)
    lines: LinesConfig = Field(default_factory=LinesConfig)
    heading: HeadingConfig = Field(default_factory=HeadingConfig)
    loops: LoopsConfig = Field(default_factory=LoopsConfig)
    solver: SolverConfig = Field(default_factory=SolverConfig)
    render: RenderConfig = Field(default_factory=RenderConfig)

    @model_validator(mode="before")
    @classmethod
    def _refuse_legacy_keys(cls, data: Any) -> Any:
        # ``sequential`` is both an old flat bool and a new section: only a non-mapping value is the old key.
        if isinstance(data, dict):
            for key, value in data.items():
                if key in LEGACY_KEYS and not (key == "sequential" and isinstance(value, dict)):
                    section, new = LEGACY_KEYS[key]
                    raise ValueError(f"graph.{key} is a first-generation key: use graph.{section}.{new}")
        return data
