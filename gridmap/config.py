"""Configuration sections of the occupancy grid and the inverse sonar model (units in the key names).

``StrictModel`` is the base of every configuration section of the project (these, the back-ends', the
ring file's sensors): a float field takes a finite number (an int is fine; a bool, a string, inf or NaN
is refused unless the field says ``Field(allow_inf_nan=True)``), an int field takes an int (not a bool,
not 2.0 or 2.5), unknown keys are refused, and a YAML list is accepted where a tuple is declared.
"""
from __future__ import annotations

import typing
from typing import Any, Optional

from pydantic import BaseModel, ConfigDict, Field, model_validator


def _is_tuple_annotation(ann: Any) -> bool:
    if typing.get_origin(ann) is tuple:
        return True
    return any(typing.get_origin(a) is tuple for a in typing.get_args(ann))


class StrictModel(BaseModel):
    """Base of every configuration section: strict types, finite floats, no unknown keys (see the module
    docstring). Range rules go on the fields (``Field(gt=0)``); pairs (min < max) in a
    ``model_validator(mode="after")`` of the section, or with ``check_ordered``."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _lists_to_tuples(cls, data: Any) -> Any:
        # YAML and JSON have no tuples: a list is accepted where a tuple is declared (its items are still
        # validated strictly).
        if isinstance(data, dict):
            for name, f in cls.model_fields.items():
                key = f.alias or name
                if isinstance(data.get(key), list) and _is_tuple_annotation(f.annotation):
                    data = {**data, key: tuple(data[key])}
        return data

    def check_ordered(self, low: str, high: str, strict: bool = True) -> None:
        """Raise ValueError (reported by pydantic with the section) unless ``low < high`` (``<=`` if not
        strict); a None on either side passes."""
        a, b = getattr(self, low), getattr(self, high)
        if a is None or b is None:
            return
        if (a >= b) if strict else (a > b):
            raise ValueError(f"{low} = {a} must be {'<' if strict else '<='} {high} = {b}")


class GridConfig(StrictModel):
    # 35 mm cells: the thesis' experiments (section 4.1.2).
    cell_size_m: float = Field(0.035, gt=0.0, le=1.0)
    # Clamp of the log-odds per cell, so that a wall seen 1000 times can still be revised.
    logodds_min: float = Field(-6.0, lt=0.0)
    logodds_max: float = Field(6.0, gt=0.0)
    # Final map: a cell is occupied above occupied_prob (the thesis listing thresholds at 0.7),
    # free below free_prob, unknown between.
    occupied_prob: float = Field(0.7, gt=0.5, lt=1.0)
    free_prob: float = Field(0.3, gt=0.0, lt=0.5)
    # Largest map a run may grow, in cells (the dense log-odds array is 8 bytes a cell: 100 M cells =
    # 800 MB, e.g. 350 x 350 m at 35 mm). A log whose poses and ranges would span more is refused before
    # any back-end runs (pipeline.run.check_map_extent), instead of allocating the grid.
    max_cells: int = Field(100_000_000, ge=1)

    @model_validator(mode="after")
    def _pairs(self) -> "GridConfig":
        self.check_ordered("free_prob", "occupied_prob")
        return self


class SonarModelConfig(StrictModel):
    # Eq. 10: scale of the occupancy evidence in region 1 (thesis: 0.98).
    max_occupied: float = Field(0.98, gt=0.0, le=1.0)
    # Half thickness of region 1 around the measured range, in cells (thesis listing: +-1 cell).
    region1_half_width_cells: float = Field(1.0, ge=0.5, le=1000.0)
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
