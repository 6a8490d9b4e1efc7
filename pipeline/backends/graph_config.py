"""Configuration of the graph back-end (short-term sonar submaps in a GTSAM pose graph).

Defaults and why (numbers measured with ``benchmarks/bench_graph.py`` and experiments on the four
built-in scenarios, seeds 0, 1 and 2):
- Submaps use readings up to ``submap_max_range_m`` (4.5 m), not the final map's 2 m model cut
  (``sonar_model.model_max_range_m``): the 30 deg sonar of ``thesis-ez0-5`` sees a 2.7 m corridor's
  wall 1.9-2.7 m away, so the longer range gives each submap 3-4 m of every side wall. Readings at or
  beyond ``submap_occupied_max_range_m`` (3 m) give free space only: a far reading's arc (2 beta r
  wide, 2.3 m at 4.5 m) spans a corridor and lies wherever the nearest surface in the cone happens to
  be; matched as a wall it pulled every registration.
- Free-space evidence is weighted by ``submap_free_weight`` (0.25): a wall at grazing incidence
  returns no echo (specular), so the wide cones of readings that pass it carve it away at full weight
  (measured: the side walls of the ``loop`` corridor vanished from their submaps).
- A sensor's reading enters a submap only once the robot has moved ``submap_reading_spacing_m``
  (5 cm) or turned ``submap_reading_spacing_rad`` since that sensor's last one: at 80 mm/s and 20 Hz
  consecutive readings are 4 mm apart and say the same thing, and the cost grows with the path, not
  the rate (the 20-minute log costs what the 9-minute one does). 10 cm left too few wall cells for
  the line fits. The final map likewise fuses one reading per sensor per 2 cm / 0.02 rad
  (``render_reading_spacing_*``; measured, seed 0: map F1 0.479 vs 0.474 with every reading on
  ``loop``, 0.152 vs 0.152 on ``thesis-hallway``; the render of the 20-minute log about 4x faster).
- Submaps close at ``submap_max_distance_m`` (2.5 m) or ``submap_max_rotation_rad`` of travel, or at
  ``submap_maturity_readings`` readings (the thesis' count rule; it only matters for a robot that stands
  still). Within 2.5 m the simulator's 1 % slip and wheelbase errors move a point by millimetres.
- Odometry noise: variance linear in distance and in rotation (random walk). sigma_xy = 2 cm after 1 m
  (``odometry_xy_var_m2_per_m`` 4e-4), sigma_yaw 0.01 rad after 1 m and 0.02 rad after 1 rad of turning:
  about twice the simulator's slip and wheelbase errors.
- Sequential scan-to-map registration (``sequential``) is off: with forward-looking sonars a stretch of
  wall is seen from one place only, consecutive submaps share a band of about 1 m of wall seen by
  different sonars (different arc biases), and the matches measured 5-30 cm and 1-5 deg off the truth
  where the odometry between the same anchors was within 1 cm and 0.5 deg; on the ``thesis-room`` runs
  they made the ATE worse than odometry.
- Open areas (``sparse_*``, ``submap_sparse_min_points``): a submap whose near readings (below
  ``submap_occupied_max_range_m``) give fewer than 25 occupied cells is rebuilt with its far arcs too and
  marked *sparse*: with no wall in reach the corridor failure of far arcs cannot happen, and its far
  echoes come from isolated objects, where the summed arcs of several readings meet. (Measured, seed 0:
  no submap of ``thesis-hallway``, ``thesis-room`` or ``loop`` is sparse; 8 of 16 on ``open-hall``.)
  A submap that is sparse, or whose local map (the last ``local_map_distance_m``) holds a sparse one, is
  matched against that local map uncropped (overlap tested at the result, inlier fraction >= 0.3: the
  corner matches of a pillar seen from 4.5 m and then 2 m abeam measured 0.33-0.44), and the *sparse* factor
  ties it to the submap that holds most of the matched cells, not to k-1 (at a corner k-1 is the turn,
  which saw nothing). Its covariance is the score surface's: one isolated object fixes one or two
  translation directions to 5-10 cm and leaves yaw at the unconstrained floor, so the factor is strong
  only where the surface says so. Cauchy kernel, no odometry gate (``sparse_gate_chi2`` None): measured
  on ``open-hall`` seeds 0/1/2, graph ATE 0.157/0.212/0.202 m without the gate, 0.162/0.218/0.227 with
  the 11.34 gate (odometry 0.218/0.243/0.237). With the gate and tied to k-1 instead, the same
  matches measured 0.204/0.233/0.244: the information is about the submap that saw the object.
- Line factors: walls of 1 m or more (25 cells, 4 cm band, sagitta <= 1.5 cm so that an arc is not
  taken for a wall) of a submap paired with collinear walls (within 0.05 rad and 15 cm across, at most
  3 m apart along) of each of the previous 3 submaps. Two submaps that see the same straight wall from
  3-4 m each fix their relative yaw to a fraction of a degree without sharing a single wall point,
  and the errors of a chain of such factors do not add up (each submap's wall error enters two factors
  with opposite signs). Measured on ``thesis-hallway``: ATE 0.136 -> 0.075 m (seed 0).
- Loop closures: each submap against a local map of the old submaps within ``loop_search_radius_m``
  (4 m) of its estimate, not cropped (the guess is off by the drift: 1.7 m and 11 deg after a lap of
  the ``loop`` scenario), accepted if 60 % of the source points that land on the old map's known area
  land within 7 cm of its walls. Window: ``loop_drift_*_per_m`` (4 %, 0.006 rad/m: the drift measured
  on the scenarios' odometry, with margin) times the path since the estimate was last tied down, within
  [0.3 m, 2 m] and [0.06, 0.25] rad; a Gaussian search prior of half the window keeps flat directions
  at the guess. Cauchy kernel with c = 1 (whitened): a loop 3 sigma off has weight 0.1 and a gross
  false loop next to nothing; GNC (TLS) as an alternative in batch mode.
- ``loop_extra_sigma_*`` / ``sequential_extra_sigma_*`` (0 = off): independent noise added in quadrature
  to a match's score-surface covariance. Tried on intel through the virtual ring (0.1 m / 0.03 rad on
  loops, 0.03 m / 0.01 rad on sequential matches): relation error 5.52 m vs 5.38 m without; kept as
  knobs, off by default. The ``real`` suite sets 0.05 m / 0.05 rad on sequential matches (their measured
  yaw error against a relation-derived reference; see evaluation/suites/real.yaml).
- ``sequential_robust`` (off): the sequential factors carry the loops' Cauchy kernel too. Measured with the
  ``real`` suite's virtual-ring settings: relation error intel 6.48 m (5.38 without), aces 0.345 m
  (0.512), fr079 5.79 m (5.72): it helps where a false sequential match does harm, costs where the
  matches are right but disagree with an overconfident neighbour.
- Odometry preprocessing (both off by default; the simulator's odometry needs neither):
  ``odometry_despike`` drops odometry samples that leave the path and come back (a sample out of order:
  the path via it exceeds the direct path between its neighbours by ``odometry_despike_tolerance_m`` or
  its heading by ``_rad``). Measured on the Freiburg intel bag: 2576 of 26915 /odom samples, the
  summed path 675 m -> 513 m (the reference trajectory's: 503 m). It also removes the one sample at a
  genuine reversal of direction, so it is for logs whose stamps are known to be jittered.
  ``odometry_yaw_bias_rad_per_m``: a known heading drift per metre of path, added to the odometry's
  heading increments (a wheel-diameter mismatch turns a straight drive into an arc of constant
  curvature). ``odometry_yaw_bias_auto``: estimate that drift from the readings (graph.estimate_yaw_bias):
  the readings of the first ``odometry_yaw_bias_path_m`` (100 m) of path are fused into long submaps
  (``odometry_yaw_bias_window_m``, 10 m of path each, no rotation limit) under each candidate drift on a
  grid of ``odometry_yaw_bias_step_rad_per_m`` (1 deg/m) within +-``odometry_yaw_bias_max_rad_per_m``
  (4 deg/m); the drift whose submaps have the fewest cells of positive log-odds (the sharpest maps: a
  wall seen twice under a wrong drift lies in two places) wins, refined by a parabola through the minimum
  and its neighbours. The range must stay small against the window (a drift that folds a window's path
  onto itself piles every reading up: measured on intel, 20 m windows and +-6 deg/m, the blur fell all the
  way to -6 deg/m). Measured (first 100 m, despiked): intel's blur minimum at 3 deg/m (46682 cells, 46753
  at 2, 46798 at 4; parabola 2.88 deg/m) where the heading drift against a reference trajectory solved
  from intel.relations is 3.17 deg/m of despiked path, linear along the whole log; aces and fr079 at
  0 deg/m. ``odometry_yaw_bias_refine_passes``: after the graph is solved, the drift left between the
  optimised anchors and the odometry (graph.residual_yaw_bias) is removed and the graph solved again.
- ``debug_injected_loops``: loop factors added by hand (tests and the benchmark of the robust kernel:
  a false loop must not wreck the trajectory). Empty in normal use.
"""
from __future__ import annotations

from typing import Literal, Optional

from pydantic import BaseModel, ConfigDict, Field


class InjectedLoop(BaseModel):
    """A loop factor between the submaps nearest to two fractions of the run (0 = first, 1 = last),
    measuring ``pose`` (later anchor in the earlier anchor's frame) with the given sigmas."""

    model_config = ConfigDict(extra="forbid")
    from_fraction: float = Field(ge=0.0, le=1.0)
    to_fraction: float = Field(ge=0.0, le=1.0)
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sigma_xy_m: float = Field(0.03, gt=0.0)
    sigma_yaw_rad: float = Field(0.01, gt=0.0)


class GraphConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    # --- submaps ---------------------------------------------------------------------------------
    submap_max_range_m: Optional[float] = Field(4.5, gt=0.0)     # None = each sensor's max range
    # Readings at or beyond this range give their free cone only, no occupied arc (None = all arcs).
    submap_occupied_max_range_m: Optional[float] = Field(3.0, gt=0.0)
    # Free-space log-odds are multiplied by this in submap grids (see graph.build_submaps).
    submap_free_weight: float = Field(0.25, ge=0.0, le=1.0)
    # A submap with fewer near occupied cells than this is rebuilt with its far arcs too (an open area).
    submap_sparse_min_points: int = Field(25, ge=0)
    submap_reading_spacing_m: float = Field(0.05, ge=0.0)
    submap_reading_spacing_rad: float = Field(0.05, ge=0.0)
    submap_maturity_readings: int = Field(3000, ge=1)
    submap_max_distance_m: float = Field(2.5, gt=0.0)
    submap_max_rotation_rad: float = Field(1.6, gt=0.0)
    submap_occupied_logodds: float = Field(3.0, gt=0.0)
    # --- odometry factors (see the module docstring) -----------------------------------------------
    odometry_floor_xy_m: float = Field(0.005, gt=0.0)
    odometry_xy_var_m2_per_m: float = Field(4e-4, ge=0.0)
    odometry_floor_yaw_rad: float = Field(0.002, gt=0.0)
    odometry_yaw_var_rad2_per_m: float = Field(1e-4, ge=0.0)
    odometry_yaw_var_rad2_per_rad: float = Field(4e-4, ge=0.0)
    # --- odometry preprocessing (graph.prepare_odometry; see the module docstring) -----------------------
    odometry_despike: bool = False
    odometry_despike_tolerance_m: float = Field(0.01, gt=0.0)
    odometry_despike_tolerance_rad: float = Field(0.02, gt=0.0)
    odometry_yaw_bias_rad_per_m: float = 0.0
    odometry_yaw_bias_auto: bool = False
    odometry_yaw_bias_max_rad_per_m: float = Field(0.07, gt=0.0)       # 4 deg/m
    odometry_yaw_bias_step_rad_per_m: float = Field(0.0175, gt=0.0)    # 1 deg/m
    odometry_yaw_bias_window_m: float = Field(10.0, gt=0.0)
    odometry_yaw_bias_path_m: float = Field(100.0, gt=0.0)
    # After the graph is solved, re-estimate the drift left (graph.residual_yaw_bias) and solve again, up to
    # this many times, until the change is below the tolerance.
    odometry_yaw_bias_refine_passes: int = Field(0, ge=0)
    odometry_yaw_bias_refine_tol_rad_per_m: float = Field(0.0009, gt=0.0)    # 0.05 deg/m
    # Prior on the first node (the map frame = the odometry frame at the first anchor).
    prior_sigma_xy_m: float = Field(0.001, gt=0.0)
    prior_sigma_yaw_rad: float = Field(0.001, gt=0.0)
    # --- registration ------------------------------------------------------------------------------
    registration: Literal["correlative", "icp", "kiss"] = "correlative"
    icp_method: Literal["point_to_point", "gicp"] = "point_to_point"
    sequential: bool = False
    # Sparse factors (open areas, see the module docstring): a submap that is sparse or whose local map
    # holds a sparse one is matched uncropped and tied to the submap holding the matched objects.
    sparse_sequential: bool = True
    sparse_min_inlier_fraction: float = Field(0.3, ge=0.0, le=1.0)
    # Odometry gate on sparse factors (chi-square, 3 dof); None = none, the Cauchy kernel alone.
    sparse_gate_chi2: Optional[float] = Field(None, gt=0.0)
    # Crop source and local map to their common known area at the guess (graph.crop_to_common).
    sequential_crop: bool = True
    local_map_distance_m: float = Field(5.0, gt=0.0)
    # A sequential match whose squared Mahalanobis distance from the odometry (both covariances) is
    # above this is dropped (11.34: chi-square 99 %, 3 dof); None = no gate.
    sequential_gate_chi2: Optional[float] = Field(11.34, gt=0.0)
    # Sequential factors with the loops' robust kernel (a false scan-to-map match is weighed down, not obeyed).
    sequential_robust: bool = False
    sequential_window_xy_m: float = Field(0.2, ge=0.0)
    sequential_window_yaw_rad: float = Field(0.1, ge=0.0)
    # Prior about the guess on the search (MatchParams.prior_sigma_*): where the score is flat the
    # match stays at the guess instead of the window's edge.
    sequential_prior_sigma_xy_m: Optional[float] = Field(0.1, gt=0.0)
    sequential_prior_sigma_yaw_rad: float = Field(0.05, gt=0.0)
    yaw_step_rad: float = Field(0.0087266, gt=0.0)           # 0.5 deg
    field_sigma_m: float = Field(0.05, gt=0.0)
    field_floor: float = Field(0.05, gt=0.0, lt=1.0)
    score_temperature: float = Field(0.25, gt=0.0)
    inlier_distance_m: float = Field(0.07, gt=0.0)
    min_source_points: int = Field(25, ge=1)
    min_target_points: int = Field(25, ge=1)
    min_inlier_fraction: float = Field(0.45, ge=0.0, le=1.0)
    # A match is tried only if this fraction of the source's points lies where the target has evidence
    # too (at the guess).
    min_overlap_fraction: float = Field(0.3, ge=0.0, le=1.0)
    icp_max_correspondence_m: float = Field(0.15, gt=0.0)
    # Mutual carving before a match: occupied cells of one side on cells of the other at or below
    # -carve_free_logodds, carve_margin_cells deep, are dropped (None = no carving).
    carve_free_logodds: Optional[float] = Field(3.0, gt=0.0)
    carve_margin_cells: int = Field(3, ge=0)
    # --- line factors (factors.lines): collinear walls of consecutive submaps --------------------------
    line_factors: bool = True
    line_neighbours: int = Field(3, ge=1)      # each submap's lines against those of the previous n
    line_sigma_scale: float = Field(1.0, gt=0.0)
    line_occupied_logodds: float = Field(1.5, gt=0.0)
    line_inlier_m: float = Field(0.04, gt=0.0)
    line_min_points: int = Field(25, ge=2)
    line_min_length_m: float = Field(1.0, gt=0.0)
    line_max_rotation_rad: float = Field(0.3, ge=0.0)    # submaps that turned more give no lines
    line_max_sagitta_m: float = Field(0.015, gt=0.0)
    line_max_angle_rad: float = Field(0.05, gt=0.0)
    line_max_offset_m: float = Field(0.15, gt=0.0)
    line_max_gap_m: float = Field(3.0, ge=0.0)
    # --- loop closures -----------------------------------------------------------------------------
    loop_closures: bool = True
    loop_search_radius_m: float = Field(4.0, ge=0.0)
    loop_min_separation_m: float = Field(8.0, ge=0.0)
    loop_window_xy_m: float = Field(2.0, ge=0.0)
    loop_window_yaw_rad: float = Field(0.25, ge=0.0)
    # The loop window grows with the path since the estimate was last tied down (graph.loop_search_params):
    # drift_per_m times that path, between the tracking window and loop_window_*; the search prior's
    # sigmas are half the window.
    loop_drift_xy_per_m: float = Field(0.04, ge=0.0)
    loop_drift_yaw_per_m: float = Field(0.006, ge=0.0)
    loop_tracking_window_xy_m: float = Field(0.3, ge=0.0)
    loop_tracking_window_yaw_rad: float = Field(0.06, ge=0.0)
    loop_min_inlier_fraction: float = Field(0.6, ge=0.0, le=1.0)
    loop_max_per_submap: int = Field(1, ge=0)
    # Added in quadrature to every loop / sequential factor's covariance (x, y in the target frame, yaw):
    # the score surface's covariance assumes the points independent and the map exact; 0 = as measured.
    loop_extra_sigma_xy_m: float = Field(0.0, ge=0.0)
    loop_extra_sigma_yaw_rad: float = Field(0.0, ge=0.0)
    sequential_extra_sigma_xy_m: float = Field(0.0, ge=0.0)
    sequential_extra_sigma_yaw_rad: float = Field(0.0, ge=0.0)
    loop_kernel: Literal["cauchy", "gnc"] = "cauchy"
    loop_kernel_scale: float = Field(1.0, gt=0.0)              # whitened units
    # A loop whose robust weight at the solution is below this is counted as rejected by the kernel.
    loop_accept_weight: float = Field(0.5, gt=0.0, lt=1.0)
    debug_injected_loops: list[InjectedLoop] = Field(default_factory=list)
    # --- final map -----------------------------------------------------------------------------------
    # The final map fuses one reading per sensor per this much motion (0 and 0: every reading).
    render_reading_spacing_m: float = Field(0.02, ge=0.0)
    render_reading_spacing_rad: float = Field(0.02, ge=0.0)
    # --- optimisation ------------------------------------------------------------------------------
    online: bool = False                    # ISAM2, one update per submap, in time order
    max_iterations: int = Field(100, ge=1)
    relative_error_tol: float = Field(1e-6, gt=0.0)
