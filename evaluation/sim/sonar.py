"""Sonar (and ToF) range physics that matter for mapping.

For each reading (one sensor, one time), ``simulate_ranges``:

1. casts ``rays_per_cone`` rays spread evenly over the beam, from -beam_half_angle to +beam_half_angle
   about the sensor's axis (both edges included; one ray = the axis only);
2. per ray: a wall hit at incidence (angle to the wall normal) up to ``critical_angle_rad`` returns an
   echo at its range. Beyond the critical angle the wall reflects specularly: the ray is mirrored about
   the wall and, when ``multipath`` is on, cast once more from the hit point; if that second wall is hit
   within the critical angle the sound returns along the same path and the echo comes back with range
   d1 + d2 (the longer multipath range of real sonar); otherwise the ray gives no echo. One bounce only;
3. the reading is the first echo inside the cone: the smallest range over the rays with an echo, or no
   echo (NaN);
4. range noise: Gaussian with std ``range_noise_std_m + range_noise_rel * range``;
5. quantisation to ``quantisation_m`` (round to nearest; 0.0254 m = the EZ0's 1-inch steps);
6. below the sensor's min range: reported as the min range if ``clamp_below_min`` (the EZ0 reads 6 in
   for anything closer), else kept as is (readers count it); above the max range: NaN;
7. random dropouts: with probability ``dropout_prob`` a reading is lost (NaN) whatever it saw.

``reading_schedule`` fires the ring in sequence: cycle k starts at k / reading_rate_hz and sensor i of
S fires at k / rate + i / (S * rate), so every reading has its own timestamp.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sonarslam.pipeline.recording import Ring

from .world import World
from sonarslam.errors import SonarslamError


class SonarError(SonarslamError):
    """Bad sonar-model parameters; the message names the field and the rule."""


@dataclass(frozen=True)
class SonarModel:
    rays_per_cone: int = 7
    critical_angle_rad: float = float(np.radians(25.0))
    multipath: bool = True
    range_noise_std_m: float = 0.01
    range_noise_rel: float = 0.005
    quantisation_m: float = 0.0
    clamp_below_min: bool = False
    dropout_prob: float = 0.01

    def __post_init__(self) -> None:
        if int(self.rays_per_cone) != self.rays_per_cone or self.rays_per_cone < 1:
            raise SonarError(f"rays_per_cone must be an integer >= 1, got {self.rays_per_cone}")
        if not 0.0 < self.critical_angle_rad <= np.pi / 2:
            raise SonarError(f"critical_angle_rad must be in (0, pi/2], got {self.critical_angle_rad}")
        for name in ("range_noise_std_m", "range_noise_rel", "quantisation_m"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise SonarError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.dropout_prob < 1.0:
            raise SonarError(f"dropout_prob must be in [0, 1), got {self.dropout_prob}")


def reading_schedule(t_start: float, t_end: float, n_sensors: int, rate_hz: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Times (M,) and sensor indices (M,) of a ring fired in sequence, ``rate_hz`` cycles per second."""
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise SonarError(f"reading_rate_hz must be positive, got {rate_hz}")
    n_cycles = int(np.floor((t_end - t_start) * rate_hz + 1e-9)) + 1
    k = np.repeat(np.arange(n_cycles), n_sensors)
    i = np.tile(np.arange(n_sensors), n_cycles)
    t = t_start + k / rate_hz + i / (n_sensors * rate_hz)
    keep = t <= t_end + 1e-12
    return t[keep], i[keep]


def _echo_ranges(world: World, origins: np.ndarray, angles: np.ndarray, max_range: np.ndarray,
                 critical: float, multipath: bool) -> tuple[np.ndarray, np.ndarray]:
    """Per ray: echo range (inf = none) and whether it came by multipath."""
    r1, inc1, k1 = world.cast(origins, angles, max_range)
    direct = np.isfinite(r1) & (inc1 <= critical)
    echo = np.where(direct, r1, np.inf)
    via_bounce = np.zeros(len(r1), dtype=bool)
    if multipath:
        spec = np.flatnonzero(np.isfinite(r1) & ~direct)
        if len(spec):
            seg = world.segments[k1[spec]]
            e = seg[:, 2:] - seg[:, :2]
            n = np.stack([-e[:, 1], e[:, 0]], axis=1) / np.hypot(e[:, 0], e[:, 1])[:, None]
            d = np.stack([np.cos(angles[spec]), np.sin(angles[spec])], axis=1)
            hit = origins[spec] + r1[spec, None] * d
            d2 = d - 2.0 * np.sum(d * n, axis=1, keepdims=True) * n
            r2, inc2, _ = world.cast(hit, np.arctan2(d2[:, 1], d2[:, 0]), max_range[spec] - r1[spec])
            ok = np.isfinite(r2) & (inc2 <= critical)
            echo[spec[ok]] = r1[spec[ok]] + r2[ok]
            via_bounce[spec[ok]] = True
    return echo, via_bounce


def simulate_ranges(world: World, ring: Ring, sensor_poses: np.ndarray, sensor_index: np.ndarray,
                    model: SonarModel, rng: np.random.Generator) -> tuple[np.ndarray, dict[str, int]]:
    """Ranges (M,) [m] (NaN = no echo) for sensors at world poses ``sensor_poses`` (M, 3).

    Also returns counts: ``direct``, ``multipath`` (readings whose first echo came by a bounce),
    ``no_echo``, ``above_max``, ``below_min``, ``dropout``.
    """
    sp = np.asarray(sensor_poses, dtype=float).reshape(-1, 3)
    idx = np.asarray(sensor_index, dtype=np.int64)
    m = len(sp)
    n_rays = int(model.rays_per_cone)
    beta = ring.beam_half_angles()[idx]
    max_r = ring.max_ranges()[idx]
    min_r = ring.min_ranges()[idx]
    frac = np.linspace(-1.0, 1.0, n_rays) if n_rays > 1 else np.zeros(1)
    angles = (sp[:, 2:3] + beta[:, None] * frac[None, :]).reshape(-1)
    origins = np.repeat(sp[:, :2], n_rays, axis=0)
    echo, bounce = _echo_ranges(world, origins, angles, np.repeat(max_r, n_rays),
                                model.critical_angle_rad, model.multipath)
    echo = echo.reshape(m, n_rays)
    first = np.argmin(echo, axis=1)
    r = echo[np.arange(m), first]
    got = np.isfinite(r)
    by_bounce = got & bounce.reshape(m, n_rays)[np.arange(m), first]
    counts = {"direct": int(np.sum(got & ~by_bounce)), "multipath": int(np.sum(by_bounce)),
              "no_echo": int(np.sum(~got))}
    noise = rng.standard_normal(m) * (model.range_noise_std_m + model.range_noise_rel * np.where(got, r, 0.0))
    r = np.where(got, r + noise, np.nan)
    if model.quantisation_m > 0:
        r = np.round(r / model.quantisation_m) * model.quantisation_m
    above = got & (r > max_r)
    below = got & (r < min_r)
    counts["above_max"] = int(np.sum(above))
    counts["below_min"] = int(np.sum(below))
    r = np.where(above, np.nan, r)
    if model.clamp_below_min:
        r = np.where(below, min_r, r)
    else:
        r = np.where(below, np.maximum(r, 0.0), r)
    drop = rng.random(m) < model.dropout_prob
    counts["dropout"] = int(np.sum(drop & np.isfinite(r)))
    r = np.where(drop, np.nan, r)
    return r, counts
