"""Configuration sections of the occupancy grid and the inverse sonar model (units in the key names)."""
from __future__ import annotations

from typing import Optional

from pydantic import BaseModel, ConfigDict, Field


class GridConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    # 35 mm cells: the thesis' experiments (section 4.1.2).
    cell_size_m: float = Field(0.035, gt=0.0, le=1.0)
    # Clamp of the log-odds per cell, so that a wall seen 1000 times can still be revised.
    logodds_min: float = Field(-6.0, lt=0.0)
    logodds_max: float = Field(6.0, gt=0.0)
    # Final map: a cell is occupied above occupied_prob (the thesis listing thresholds at 0.7),
    # free below free_prob, unknown between.
    occupied_prob: float = Field(0.7, gt=0.5, lt=1.0)
    free_prob: float = Field(0.3, gt=0.0, lt=0.5)


class SonarModelConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    # Eq. 10: scale of the occupancy evidence in region 1 (thesis: 0.98).
    max_occupied: float = Field(0.98, gt=0.0, le=1.0)
    # Half thickness of region 1 around the measured range, in cells (thesis listing: +-1 cell).
    region1_half_width_cells: float = Field(1.0, ge=0.5)
    # Readings at or beyond this range are left out of the map (thesis listing: 2000 mm). None = the
    # sensor's own max range.
    model_max_range_m: Optional[float] = Field(2.0, gt=0.0)
    # Beam half-angle used by the model; None = each sensor's own (from the ring / Range messages).
    beam_half_angle_rad: Optional[float] = Field(None, gt=0.0, lt=1.5)
    # A no-echo reading (NaN) marks its cone free up to this range; None = no-echo readings are not used
    # (a sonar's missing echo is often a specular reflection, not free space).
    no_echo_free_range_m: Optional[float] = Field(None, gt=0.0)
    # R of eqs. 10 and 13 (the range over which the evidence fades to its cone-edge value); None = each
    # sensor's own max range (the thesis: "the sonar's maximum sensing distance").
    evidence_max_range_m: Optional[float] = Field(None, gt=0.0)
    # Cell probabilities from the model are kept in [floor, 1 - floor], so that the cell at the sensor
    # (P(free) = 1 in eq. 13) gets a finite log-odds increment.
    probability_floor: float = Field(0.01, gt=0.0, lt=0.5)
