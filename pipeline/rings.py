"""Sensor ring presets and ring files (YAML).

A ring file is YAML in SI units and REP-103 frames (x forward, y left, yaw CCW)::

    name: my-robot
    sensors:
      - {x_m: 0.10, y_m: 0.05, yaw_rad: 0.35, beam_half_angle_rad: 0.26,
         min_range_m: 0.15, max_range_m: 5.0, radiation_type: 0}   # 0 ultrasound, 1 infrared
      - ...

Presets (``ring_from_name``):

- ``pioneer-front8``: the Pioneer P3-DX front ring from ARIA ``params/p3dx.p`` (mm, deg about the centre
  of rotation): (69,136,90) (114,119,50) (148,78,30) (166,27,10) (166,-27,-10) (148,-78,-30)
  (114,-119,-50) (69,-136,-90). Beam: Stage's p3dx sonar model, 30 deg field of view (15 deg half),
  0.1 to 5.0 m (ARIA's SonarMaxRange is 4.335 m; 5.0 m is the cap of the virtual ring used on laser logs).
- ``thesis-ez0-5``: the thesis' five MaxBotix LV-MaxSonar-EZ0 across the front. The thesis gives no
  mounting drawing, so we choose: on an arc of radius 0.17 m about the centre of rotation (just inside the
  outline of a robot with 160 mm wheels), facing -60, -30, 0, +30, +60 deg, so the 120 deg front sector is
  covered with 30 deg between axes. Beam half-angle 15 deg: the EZ0 is the widest of the MaxSonar line and
  its datasheet gives only detection plots (about +-20 deg for a 1 inch dowel within 2 m, narrower for
  far targets); the thesis' own model used beta = 7 deg. Range 6 in (0.1524 m, readings below read 6 in)
  to 254 in (6.4516 m).
- ``udacity8``: the Udacity RoboND lab ring: bearings -90, -37.5, -22.5, -7.5, +7.5, +22.5, +37.5, +90 deg
  (index 0 = -90 deg = right), at the robot centre (no offsets given), 0.17 to 5.0 m, ~20 deg beam.
- ``crazyflie4``: the Crazyflie's four VL53L1x ToF rangers: right, front, left, back (-90, 0, 90, 180 deg),
  infrared, 27 deg field of view (VL53L1x default ROI), 0.02 to 2.0 m usable (sparse-gslam's config).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

from pydantic import Field, ValidationError, model_validator

from sonarslam.gridmap.config import StrictModel

from .yaml_file import load_yaml_file
from .recording import RADIATION_INFRARED, RADIATION_ULTRASOUND, RecordingError, Ring, Sensor


class RingError(RecordingError):
    """An unknown ring name or a bad ring file."""


def _pioneer_front8() -> Ring:
    mm_deg = [(69, 136, 90), (114, 119, 50), (148, 78, 30), (166, 27, 10),
              (166, -27, -10), (148, -78, -30), (114, -119, -50), (69, -136, -90)]
    return Ring("pioneer-front8", tuple(
        Sensor(x / 1000.0, y / 1000.0, math.radians(a), math.radians(15.0), 0.1, 5.0, RADIATION_ULTRASOUND)
        for x, y, a in mm_deg))


def _thesis_ez0_5() -> Ring:
    r = 0.17
    sensors = []
    for deg in (-60.0, -30.0, 0.0, 30.0, 60.0):
        a = math.radians(deg)
        sensors.append(Sensor(r * math.cos(a), r * math.sin(a), a, math.radians(15.0),
                              6 * 0.0254, 254 * 0.0254, RADIATION_ULTRASOUND))
    return Ring("thesis-ez0-5", tuple(sensors))


def _udacity8() -> Ring:
    return Ring("udacity8", tuple(
        Sensor(0.0, 0.0, math.radians(d), math.radians(10.0), 0.17, 5.0, RADIATION_ULTRASOUND)
        for d in (-90.0, -37.5, -22.5, -7.5, 7.5, 22.5, 37.5, 90.0)))


def _crazyflie4() -> Ring:
    return Ring("crazyflie4", tuple(
        Sensor(0.0, 0.0, math.radians(d), math.radians(13.5), 0.02, 2.0, RADIATION_INFRARED)
        for d in (-90.0, 0.0, 90.0, 180.0)))


PRESETS = {
    "pioneer-front8": _pioneer_front8,
    "thesis-ez0-5": _thesis_ez0_5,
    "udacity8": _udacity8,
    "crazyflie4": _crazyflie4,
}


def ring_from_name(name: str) -> Ring:
    try:
        return PRESETS[name]()
    except KeyError:
        raise RingError(f"unknown ring {name!r}: presets are {', '.join(sorted(PRESETS))}, "
                        f"or give a ring YAML file") from None


class SensorSpec(StrictModel):
    """One sensor of a ring file (SI, REP-103; the rules of ``gridmap.config.StrictModel``)."""

    x_m: float = Field(ge=-100.0, le=100.0)
    y_m: float = Field(ge=-100.0, le=100.0)
    yaw_rad: float = Field(ge=-2 * math.pi, le=2 * math.pi)
    beam_half_angle_rad: float = Field(gt=0.0, lt=math.pi / 2)
    min_range_m: float = Field(ge=0.0)
    max_range_m: float = Field(gt=0.0, le=1000.0)
    radiation_type: int = Field(RADIATION_ULTRASOUND, ge=RADIATION_ULTRASOUND, le=RADIATION_INFRARED)

    @model_validator(mode="after")
    def _pairs(self) -> "SensorSpec":
        self.check_ordered("min_range_m", "max_range_m")
        return self


class RingSpec(StrictModel):
    """A ring file: an optional name and a non-empty list of sensors."""

    name: Optional[str] = None
    sensors: list[SensorSpec] = Field(min_length=1)


_SENSOR_KEYS = set(SensorSpec.model_fields)


def ring_from_dict(d: dict, source: str = "ring") -> Ring:
    """A Ring from a ring-file mapping; ``RingError`` naming ``source``, the sensor, the key and the rule."""
    if not isinstance(d, dict) or "sensors" not in d:
        raise RingError(f"{source}: a ring needs a 'sensors' list")
    try:
        spec = RingSpec.model_validate(d)
    except ValidationError as e:
        from .config import validation_message
        raise RingError(validation_message(e, source, key_word="")) from None
    try:
        sensors = tuple(Sensor(**s.model_dump()) for s in spec.sensors)
    except RecordingError as e:
        raise RingError(f"{source}: {e}") from None
    return Ring(spec.name if spec.name is not None else Path(source).stem, sensors)


def ring_to_dict(ring: Ring) -> dict:
    return {"name": ring.name, "sensors": [
        {"x_m": s.x_m, "y_m": s.y_m, "yaw_rad": s.yaw_rad, "beam_half_angle_rad": s.beam_half_angle_rad,
         "min_range_m": s.min_range_m, "max_range_m": s.max_range_m, "radiation_type": s.radiation_type}
        for s in ring.sensors]}


def load_ring(name_or_path: str) -> Ring:
    """A preset name or the path of a ring YAML file."""
    if name_or_path in PRESETS:
        return ring_from_name(name_or_path)
    p = Path(name_or_path)
    if p.suffix.lower() in (".yaml", ".yml") or p.exists():
        return ring_from_dict(load_yaml_file(p, "ring file", RingError), str(p))
    return ring_from_name(name_or_path)
