"""Configuration of the thesis back-end (continuous localisation, THESIS.md 4.1.2)."""
from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class ThesisConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    # A short-term map matures after this many valid readings (a count, not a time).
    maturity_readings: int = Field(45, ge=1)
    # Pose generator: +-search_xy_cells at 1 cell steps in x and y, +-search_yaw_deg at step_yaw_deg
    # in heading: 3 x 3 x 7 = 63 candidates with the defaults.
    search_xy_cells: int = Field(1, ge=0)
    search_yaw_rad: float = Field(0.05235987755982988, ge=0.0)   # 3 deg
    step_yaw_rad: float = Field(0.017453292519943295, gt=0.0)    # 1 deg
