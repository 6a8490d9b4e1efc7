"""Configuration of the graph back-end (short-term sonar submaps in a GTSAM pose graph).

Defaults and why:
- Submaps close at ``submap_maturity_readings`` valid readings (the thesis back-end's count rule, larger:
  a registration factor needs structure, an STM of 45 readings has a handful of occupied cells) or at
  ``submap_max_distance_m`` / ``submap_max_rotation_rad`` travelled, whichever comes first: odometry
  drift inside a submap stays small (1 m at the simulator's 1 % slip is millimetres of translation; the
  1 % wheelbase error is 0.5 deg in a 0.8 rad turn), and a robot parked in place does not pile readings
  into one submap for ever (the count rule alone would).
- Odometry noise: variance linear in distance and in rotation (random walk). sigma_xy = 2 cm after 1 m
  (``odometry_xy_var_m2_per_m`` 4e-4), sigma_yaw 0.01 rad after 1 m and 0.02 rad after 1 rad of turning:
  about twice the simulator's slip and wheelbase errors (so a registration outweighs odometry where it
  is constrained and odometry holds where it is not) and the magnitude of a well-calibrated indoor
  differential drive.
- Registration: the search window must contain the odometry error between a submap and its local map
  (sequential: +-0.2 m, +-0.1 rad) or between two visits (loops: +-0.6 m, +-0.2 rad after a lap of
  ~50 m at the error rates above). The likelihood field's sigma (5 cm) is about the sonar's range noise
  plus the width of a region-1 arc (1 cell on each side of 35 mm).
- Loop closures: a Cauchy kernel with c = 1 (whitened), so a loop 3 sigma off has weight 0.1 and a
  gross false loop next to nothing; GNC (TLS) as an alternative in batch mode.
"""
from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class GraphConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    # --- submaps ---------------------------------------------------------------------------------
    submap_maturity_readings: int = Field(400, ge=1)
    submap_max_distance_m: float = Field(1.0, gt=0.0)
    submap_max_rotation_rad: float = Field(0.8, gt=0.0)
    # Cells of a submap's own log-odds grid at or above this log-odds are its occupied points
    # (ln(0.8/0.2) = 1.39: more than one reading's region-1 evidence in most of the cone).
    submap_occupied_logodds: float = Field(1.4, gt=0.0)
    # Free-space evidence of this fraction of a submap's reading count before and after it is added to
    # its grid (only to cells the submap itself observed), to carve arcs that move with the robot.
    submap_carve_fraction: float = Field(0.5, ge=0.0, le=2.0)
    # --- odometry factors (see the module docstring) -----------------------------------------------
    odometry_floor_xy_m: float = Field(0.005, gt=0.0)
    odometry_xy_var_m2_per_m: float = Field(4e-4, ge=0.0)
    odometry_floor_yaw_rad: float = Field(0.002, gt=0.0)
    odometry_yaw_var_rad2_per_m: float = Field(1e-4, ge=0.0)
    odometry_yaw_var_rad2_per_rad: float = Field(4e-4, ge=0.0)
    # Prior on the first node (the map frame = the odometry frame at the first anchor).
    prior_sigma_xy_m: float = Field(0.001, gt=0.0)
    prior_sigma_yaw_rad: float = Field(0.001, gt=0.0)
    # --- registration ------------------------------------------------------------------------------
    registration: Literal["correlative", "icp", "kiss"] = "correlative"
    icp_method: Literal["point_to_point", "gicp"] = "point_to_point"
    # Sequential: each submap against the union of its previous k submaps (0 = no sequential factors).
    sequential_submaps: int = Field(3, ge=0)
    sequential_window_xy_m: float = Field(0.2, ge=0.0)
    sequential_window_yaw_rad: float = Field(0.1, ge=0.0)
    yaw_step_rad: float = Field(0.0087266, gt=0.0)           # 0.5 deg
    field_sigma_m: float = Field(0.05, gt=0.0)
    field_floor: float = Field(0.05, gt=0.0, lt=1.0)
    score_temperature: float = Field(0.25, gt=0.0)
    inlier_distance_m: float = Field(0.07, gt=0.0)
    min_source_points: int = Field(25, ge=1)
    min_target_points: int = Field(25, ge=1)
    min_inlier_fraction: float = Field(0.45, ge=0.0, le=1.0)
    # A match is tried only if this fraction of the source's points lies where the target has evidence
    # too (at the guess): consecutive sonar submaps tile a wall rather than overlap it.
    min_overlap_fraction: float = Field(0.5, ge=0.0, le=1.0)
    icp_max_correspondence_m: float = Field(0.15, gt=0.0)
    # --- loop closures -----------------------------------------------------------------------------
    loop_closures: bool = True
    loop_search_radius_m: float = Field(2.0, ge=0.0)
    # Candidates must be at least this many submaps older than the current one (not sequential).
    loop_min_separation_submaps: int = Field(10, ge=1)
    loop_window_xy_m: float = Field(0.6, ge=0.0)
    loop_window_yaw_rad: float = Field(0.2, ge=0.0)
    loop_min_inlier_fraction: float = Field(0.6, ge=0.0, le=1.0)
    # Target of a loop match: the candidate submap and this many neighbours on each side.
    loop_target_neighbours: int = Field(1, ge=0)
    loop_max_per_submap: int = Field(1, ge=0)
    loop_kernel: Literal["cauchy", "gnc"] = "cauchy"
    loop_kernel_scale: float = Field(1.0, gt=0.0)              # whitened units
    # A loop whose robust weight at the solution is below this is counted as rejected by the kernel.
    loop_accept_weight: float = Field(0.5, gt=0.0, lt=1.0)
    # --- optimisation ------------------------------------------------------------------------------
    online: bool = False                    # ISAM2, one update per submap, in time order
    max_iterations: int = Field(100, ge=1)
    relative_error_tol: float = Field(1e-6, gt=0.0)
