"""Configuration of the thesis back-end (continuous localisation, THESIS.md 4.1.2)."""
from __future__ import annotations

from typing import Literal, Optional

import math

from pydantic import Field

from sonarslam.gridmap.config import StrictModel


class ThesisConfig(StrictModel):
    # A short-term map matures after this many valid readings (a count, not a time): readings with an
    # echo that pass every filter of pipeline.render (no-echo readings used as free space do not count).
    maturity_readings: int = Field(45, ge=1)
    # Pose generator: +-search_xy_cells at 1 cell steps in x and y, +-search_yaw_rad at step_yaw_rad
    # in heading: 3 x 3 x 7 = 63 candidates with the defaults.
    search_xy_cells: int = Field(1, ge=0, le=1000)
    search_yaw_rad: float = Field(0.05235987755982988, ge=0.0, le=math.pi)   # 3 deg
    step_yaw_rad: float = Field(0.017453292519943295, gt=0.0, le=math.pi)    # 1 deg
    # Score of a candidate over the cells known in both maps (eq. 18 is the sum of |P_LTM - P_STM|):
    # "mean" divides by the number of shared cells, "sum" is eq. 18 as written. The plain sum rewards a
    # candidate that shares fewer cells (fewer terms), e.g. one that pushes the STM off the known map.
    score: Literal["mean", "sum", "agreement"] = "mean"
    # Which shared cells are scored: "known" = every cell known in both maps (eq. 18 as written);
    # "occupied" = those that at least one of the two maps holds as occupied (p > 0.5): free-free cells
    # agree for any small offset and their fading evidence (eqs. 10, 13) biases the sum (measured: see
    # the module docstring of thesis.py).
    score_cells: Literal["known", "occupied", "ltm_occupied", "common"] = "occupied"
    # A candidate that shares fewer known cells with the long-term map is invalid (>= 1: a candidate with
    # no overlap never wins). If no candidate is valid the STM is fused without correction.
    min_overlap_cells: int = Field(20, ge=1)
    # Hysteresis: keep the zero offset unless the best candidate beats its score by this fraction
    # (0 = the thesis: the best candidate always wins).
    min_relative_improvement: float = Field(0.0, ge=0.0, lt=1.0)
    # Model range cut of the short-term maps and of the LTM used for registration; None = the shared
    # ``sonar_model.model_max_range_m`` (the thesis' 2 m cut, the default). The final map always uses the
    # shared cut, so that it compares with the other back-ends' maps. A longer cut (the sensor's 6.45 m)
    # removes most of the registration bias against perfect poses but costs ~10x the time and did not
    # beat odometry in closed loop (measured: see "Registration bias" in thesis.py).
    localisation_max_range_m: Optional[float] = Field(None, gt=0.0)
