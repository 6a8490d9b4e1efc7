"""Built-in scenarios and ``simulate``: world + path + robot + ring -> a Recording with ground truth.

Every scenario starts the robot at the world origin facing +x, so the odometry frame coincides with the
world frame at t = 0 and a map built from the recording can be compared with ``World.raster`` directly.
Every random thing is drawn from ``numpy.random.SeedSequence(seed)`` (separate streams for wheel slip,
range noise and dropouts), so a scenario and a seed give the same Recording bit for bit.

Scenarios (all corridors and rooms are axis-aligned; doors are recessed niches, "rooms" are open doors
into offices, pillars stand out of the walls, so scan matching has structure to lock onto):

- ``thesis-hallway``: the thesis' cap-shaped corridor (the faculty's 5th floor), 2.7 m wide. We read
  "two symmetric lateral branches of 14.8 m, 26.6 m between the two branches" as: branch centrelines
  26.6 m apart, each branch 14.8 m from its dead end to the centreline of the crossing corridor. Branch A
  runs along +x (centreline y = 0, dead end at x = -0.6), the crossing corridor along -y at x = 14.2, and
  branch B back along -x at y = -26.6. As in the thesis the robot drives half of it: from the start of
  branch A to its end (14.2 m), turns right and drives the whole crossing corridor (26.6 m) to the mouth
  of branch B, the right branch, which it never enters (it stays weak in the map). 40.8 m at 80 mm/s, readings
  at 20 Hz: about 520 s, 52 k readings with ``thesis-ez0-5``.
- ``thesis-room``: two composite areas joined by a 2.4 m wide passage: area A 7 m x 6 m with a corner
  bay, area B 6 m x 5 m; cabinets, desks and a column on the contour, the centre open. The robot loops
  around area A, crosses into B, loops around it and comes back to A. 80 mm/s, ``thesis-ez0-5``.
- ``loop``: a rectangular corridor ring (2.4 m wide, 18 m x 12 m outside) driven twice counter-clockwise,
  at 0.2 m/s with ``pioneer-front8``; both laps pass the same doors, so a back-end can close the loop.
- ``open-hall``: a 30 m x 30 m hall with a few free-standing pillars; the robot drives an 8 m square in
  the middle, more than the ring's 5 m from every wall, so most readings find nothing (0.2 m/s,
  ``pioneer-front8``).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from sonarslam.pipeline.recording import Recording, Ring
from sonarslam.factors.se2 import compose
from sonarslam.pipeline.rings import ring_from_name

from .robot import OdometryModel, plan_waypoints, simulate_odometry
from .sonar import SonarModel, reading_schedule, simulate_ranges
from .world import World
from sonarslam.errors import SonarslamError


class ScenarioError(SonarslamError):
    """An unknown scenario or a bad simulation parameter; the message names it and the choices."""


# --- world building ---------------------------------------------------------------------------------
def _wall(a: tuple[float, float], b: tuple[float, float], out: int, features: list[tuple] = ()) -> list[list[float]]:
    """Segments of a straight wall from a to b with features.

    Local frame: s along a -> b (0 at a), n perpendicular, n > 0 away from the free space (``out`` = +1:
    the left normal of a -> b points away from the free space, -1: the right normal does).
    Features, each cut out of the wall line over [s0, s0 + width]:
      ("recess", s0, width, depth)            a door niche or alcove, depth behind the wall line;
      ("pillar", s0, width, depth)            a pillar standing depth out of the wall into the free space;
      ("room", s0, width, depth, room_width)  an open door into a room of room_width (along s, centred
                                              on the door) x depth behind the wall;
      ("gap", s0, width)                      an opening (a side corridor, drawn separately).
    """
    a_ = np.asarray(a, dtype=float)
    b_ = np.asarray(b, dtype=float)
    length = float(np.hypot(*(b_ - a_)))
    u = (b_ - a_) / length
    n = out * np.array([-u[1], u[0]])

    def pt(s: float, q: float) -> list[float]:
        return list(a_ + s * u + q * n)

    segs: list[list[float]] = []
    cuts = sorted(features, key=lambda f: f[1])
    s = 0.0
    for f in cuts:
        kind, s0, width = f[0], float(f[1]), float(f[2])
        if s0 < s - 1e-9 or s0 + width > length + 1e-9:
            raise ValueError(f"wall feature {f} overlaps another or leaves the wall (length {length})")
        if s0 > s:
            segs.append(pt(s, 0) + pt(s0, 0))
        s1 = s0 + width
        if kind in ("recess", "pillar"):
            q = float(f[3]) if kind == "recess" else -float(f[3])
            segs += [pt(s0, 0) + pt(s0, q), pt(s0, q) + pt(s1, q), pt(s1, q) + pt(s1, 0)]
        elif kind == "room":
            depth, rw = float(f[3]), float(f[4])
            c = s0 + width / 2
            r0, r1 = c - rw / 2, c + rw / 2
            segs += [pt(r0, 0) + pt(r0, depth), pt(r0, depth) + pt(r1, depth), pt(r1, depth) + pt(r1, 0)]
            # the room's front wall lies on the wall line and is this wall itself (minus the door)
        elif kind != "gap":
            raise ValueError(f"unknown wall feature {kind!r}")
        s = s1
    if s < length:
        segs.append(pt(s, 0) + pt(length, 0))
    return segs


def _box(cx: float, cy: float, wx: float, wy: float) -> list[list[float]]:
    """Outline of an axis-aligned box centred at (cx, cy)."""
    x0, x1, y0, y1 = cx - wx / 2, cx + wx / 2, cy - wy / 2, cy + wy / 2
    return [[x0, y0, x1, y0], [x1, y0, x1, y1], [x1, y1, x0, y1], [x0, y1, x0, y0]]


def _world(segs, name: str) -> World:
    # rounded to 1 nm so that the world files read 1.3, not 1.2999999999999998 (+ 0.0 turns -0.0 into 0.0)
    return World(np.round(np.asarray(segs, dtype=float), 9) + 0.0, name)


def _hallway_world() -> World:
    h = 1.35                      # half width (2.7 m corridor)
    xc, yb, x_end = 14.2, 26.6, -0.6   # crossing corridor centreline x, branch B centreline y, dead ends
    segs: list[list[float]] = []
    segs += [[x_end, -h, x_end, h]]                                            # branch A dead end
    # branch A, south wall (outer), free space at +y: walking a -> b along +x, away = right normal
    segs += _wall((x_end, -h), (xc + h, -h), -1, [
        ("recess", 1.6, 1.0, 0.25), ("pillar", 4.0, 0.4, 0.25), ("room", 6.2, 0.9, 3.0, 3.5),
        ("recess", 10.3, 1.0, 0.25), ("pillar", 12.6, 0.4, 0.25)])
    # branch A, north wall (inner), away = +y = left normal of +x
    segs += _wall((x_end, h), (xc - h, h), +1, [
        ("pillar", 0.9, 0.4, 0.25), ("recess", 3.1, 1.0, 0.25), ("recess", 7.9, 1.2, 0.35),
        ("room", 10.9, 0.9, 3.0, 2.8)])
    # crossing corridor, east wall (outer), along +y, away = +x = right normal of +y
    segs += _wall((xc + h, -h), (xc + h, yb + h), -1, [
        ("recess", 2.2, 1.0, 0.25), ("pillar", 4.9, 0.4, 0.25), ("room", 7.4, 0.9, 3.0, 3.2),
        ("recess", 11.6, 1.0, 0.25), ("pillar", 14.0, 0.4, 0.3), ("recess", 16.4, 2.0, 0.4),
        ("room", 20.3, 0.9, 3.0, 3.6), ("pillar", 24.5, 0.4, 0.25)])
    # crossing corridor, west wall (inner), along +y, away = -x = left normal of +y
    segs += _wall((xc - h, h), (xc - h, yb - h), +1, [
        ("recess", 1.3, 1.0, 0.25), ("room", 4.1, 0.9, 3.0, 3.0), ("pillar", 8.2, 0.4, 0.25),
        ("recess", 10.5, 1.0, 0.3), ("recess", 14.7, 1.0, 0.25), ("pillar", 17.3, 0.4, 0.25),
        ("room", 19.6, 0.9, 3.0, 2.6)])
    # branch B, north wall (outer), along -x from the corner, away = +y = right normal of -x
    segs += _wall((xc + h, yb + h), (x_end, yb + h), -1, [
        ("recess", 3.4, 1.0, 0.25), ("pillar", 6.5, 0.4, 0.25), ("room", 9.8, 0.9, 3.0, 3.2)])
    # branch B, south wall (inner), along -x, away = -y = left normal of -x
    segs += _wall((xc - h, yb - h), (x_end, yb - h), +1, [
        ("recess", 2.0, 1.0, 0.25), ("recess", 7.3, 1.0, 0.25), ("pillar", 11.0, 0.4, 0.25)])
    segs += [[x_end, yb - h, x_end, yb + h]]                                   # branch B dead end
    # Built with branch B at +y, then mirrored (y -> -y) so that branch B is on the robot's right as in
    # the thesis ("never went into the right branch").
    seg = np.array(segs)
    seg[:, [1, 3]] *= -1.0
    return _world(seg, "thesis-hallway")


def _room_world() -> World:
    segs: list[list[float]] = []
    # Area A: x in [-1.5, 5.5], y in [-1.5, 4.5] with a bay (1.6 m x 1.0 m) in its north-west corner.
    # Area B: x in [5.5, 11.5], y in [-3.0, 2.0]. Passage on x = 5.5 for y in [-1.0, 1.4].
    segs += _wall((-1.5, -1.5), (5.5, -1.5), -1, [("recess", 2.8, 1.4, 0.6)])        # A south, alcove
    segs += _wall((5.5, -1.5), (5.5, -1.0), -1)                                       # A east, below passage
    segs += _wall((5.5, 1.4), (5.5, 4.5), -1)                                         # A east, above passage
    segs += _wall((5.5, 4.5), (0.1, 4.5), -1, [("pillar", 1.2, 1.6, 0.5)])            # A north, cabinet row
    segs += [[0.1, 4.5, 0.1, 5.5], [0.1, 5.5, -1.5, 5.5]]                             # the bay
    segs += _wall((-1.5, 5.5), (-1.5, -1.5), -1, [("pillar", 2.2, 1.2, 0.45)])        # A west, cupboard
    segs += _wall((5.5, -1.0), (5.5, -3.0), -1)                                       # B west, below passage
    segs += _wall((5.5, -3.0), (11.5, -3.0), -1, [("pillar", 1.5, 1.4, 0.7)])         # B south, desk
    segs += _wall((11.5, -3.0), (11.5, 2.0), -1, [("recess", 1.8, 1.0, 0.3)])         # B east, door niche
    segs += _wall((11.5, 2.0), (5.5, 2.0), -1, [("pillar", 2.0, 0.6, 0.6), ("pillar", 4.4, 1.2, 0.5)])
    segs += _wall((5.5, 2.0), (5.5, 1.4), -1)                                         # B west, above passage
    segs += _box(-1.1, -1.1, 0.4, 0.4)                                                # column, A's corner
    segs += _box(2.0, 2.2, 0.5, 0.5)                                                  # a stool off-centre
    return _world(segs, "thesis-room")


def _loop_world() -> World:
    # Outer wall: x in [-1.2, 16.8], y in [-1.2, 10.8]; inner block: x in [1.2, 14.4], y in [1.2, 8.4].
    # Free space between them; the centreline is the rectangle (0, 0) - (15.6, 0) - (15.6, 9.6) - (0, 9.6).
    segs: list[list[float]] = []
    segs += _wall((-1.2, -1.2), (16.8, -1.2), -1, [
        ("recess", 2.5, 1.0, 0.25), ("pillar", 6.0, 0.4, 0.25), ("room", 9.0, 0.9, 3.0, 3.0),
        ("recess", 13.5, 1.6, 0.35)])
    segs += _wall((16.8, -1.2), (16.8, 10.8), -1, [("pillar", 3.0, 0.4, 0.25), ("recess", 6.5, 1.0, 0.3)])
    segs += _wall((16.8, 10.8), (-1.2, 10.8), -1, [
        ("room", 3.0, 0.9, 3.0, 3.4), ("recess", 7.5, 1.0, 0.25), ("pillar", 11.8, 0.4, 0.25),
        ("recess", 14.5, 1.0, 0.25)])
    segs += _wall((-1.2, 10.8), (-1.2, -1.2), -1, [("recess", 4.0, 2.0, 0.4), ("pillar", 8.5, 0.4, 0.25)])
    # inner block, walked counter-clockwise on the outside: free space is outside the block
    segs += _wall((1.2, 1.2), (14.4, 1.2), +1, [("pillar", 3.5, 0.4, 0.25), ("recess", 8.0, 1.0, 0.25)])
    segs += _wall((14.4, 1.2), (14.4, 8.4), +1, [("recess", 2.8, 1.2, 0.3)])
    segs += _wall((14.4, 8.4), (1.2, 8.4), +1, [("recess", 2.0, 1.0, 0.25), ("pillar", 7.2, 0.4, 0.25)])
    segs += _wall((1.2, 8.4), (1.2, 1.2), +1, [("pillar", 3.0, 0.6, 0.25)])
    return _world(segs, "loop")


def _open_hall_world() -> World:
    segs: list[list[float]] = [[-11.0, -11.0, 19.0, -11.0], [19.0, -11.0, 19.0, 19.0],
                               [19.0, 19.0, -11.0, 19.0], [-11.0, 19.0, -11.0, -11.0]]
    for cx, cy, w in ((4.0, -2.0, 0.5), (10.0, 4.0, 0.5), (4.0, 10.0, 0.5), (-2.0, 4.0, 0.5),
                      (4.0, 4.0, 0.8), (10.5, -3.0, 0.4), (-3.0, 11.0, 0.4)):
        segs += _box(cx, cy, w, w)
    return _world(segs, "open-hall")


# --- parameters ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SimParams:
    """Every knob of a simulation; ``simulate(..., **overrides)`` takes these names."""

    speed_mps: float = 0.08              # thesis: 80 mm/s
    turn_rate_radps: float = 0.25
    duration_s: float | None = None      # stop after this long (None = the whole path)
    reading_rate_hz: float = 20.0        # ring cycles per second (thesis: a packet every 50 ms)
    odom_rate_hz: float = 20.0           # thesis: the 50 ms server cycle
    truth_rate_hz: float = 50.0
    # sonar (see sonar.py); None = by ring: the EZ0's 1-inch steps and 6-inch floor for thesis-ez0-5
    rays_per_cone: int = SonarModel.rays_per_cone
    critical_angle_rad: float = SonarModel.critical_angle_rad
    multipath: bool = SonarModel.multipath
    range_noise_std_m: float = SonarModel.range_noise_std_m
    range_noise_rel: float = SonarModel.range_noise_rel
    quantisation_m: float | None = None
    clamp_below_min: bool | None = None
    dropout_prob: float = SonarModel.dropout_prob
    # odometry (see robot.py; the defaults are OdometryModel's)
    wheel_radius_m: float = OdometryModel.wheel_radius_m
    wheelbase_m: float = OdometryModel.wheelbase_m
    ticks_per_rev: int = OdometryModel.ticks_per_rev
    radius_error_left: float = OdometryModel.radius_error_left
    radius_error_right: float = OdometryModel.radius_error_right
    wheelbase_error: float = OdometryModel.wheelbase_error
    slip_std: float = OdometryModel.slip_std


@dataclass(frozen=True)
class Scenario:
    name: str
    build_world: Callable[[], World]
    waypoints: list[tuple[float, float]]
    ring: str
    defaults: dict[str, Any] = field(default_factory=dict)


def _loop_waypoints() -> list[tuple[float, float]]:
    lap = [(15.6, 0.0), (15.6, 9.6), (0.0, 9.6), (0.0, 0.0)]
    return [(0.0, 0.0)] + lap + lap


_SCENARIOS: dict[str, Scenario] = {
    "thesis-hallway": Scenario("thesis-hallway", _hallway_world, [(0.0, 0.0), (14.2, 0.0), (14.2, -26.6)],
                               "thesis-ez0-5"),
    "thesis-room": Scenario("thesis-room", _room_world,
                            [(0.0, 0.0), (3.8, 0.0), (3.8, 3.0), (0.0, 3.0), (0.0, 0.2), (8.5, 0.2),
                             (8.5, -1.8), (10.3, -1.8), (10.3, 0.9), (7.0, 0.9), (7.0, 0.2), (0.0, 0.2)],
                            "thesis-ez0-5"),
    "loop": Scenario("loop", _loop_world, _loop_waypoints(), "pioneer-front8", {"speed_mps": 0.2}),
    "open-hall": Scenario("open-hall", _open_hall_world,
                          [(0.0, 0.0), (8.0, 0.0), (8.0, 8.0), (0.0, 8.0), (0.0, 0.0)],
                          "pioneer-front8", {"speed_mps": 0.2}),
}

SCENARIOS: tuple[str, ...] = tuple(_SCENARIOS)


def get_scenario(name: str) -> Scenario:
    try:
        return _SCENARIOS[name]
    except KeyError:
        raise ScenarioError(f"unknown scenario {name!r}: choose one of {', '.join(SCENARIOS)}") from None


def scenario_world(name: str) -> World:
    """The world of a built-in scenario."""
    return get_scenario(name).build_world()


def sim_params(scenario: str, **overrides: Any) -> SimParams:
    """The scenario's parameters with ``overrides`` applied; unknown names are an error."""
    sc = get_scenario(scenario)
    allowed = {f.name for f in dataclasses.fields(SimParams)}
    unknown = set(overrides) - allowed
    if unknown:
        raise ScenarioError(f"unknown simulation parameter(s) {sorted(unknown)}: allowed are "
                            f"{', '.join(sorted(allowed))}")
    return dataclasses.replace(SimParams(), **{**sc.defaults, **overrides})


def simulate(scenario: str, seed: int = 0, ring: Ring | None = None, duration_scale: float = 1.0,
             **overrides: Any) -> Recording:
    """Simulate a built-in scenario; the same (scenario, seed, ring, overrides) give the same Recording.

    ``duration_scale`` in (0, 1] drives that fraction of the scenario's path (by time); ``duration_s``
    (an override) caps the duration in seconds; ``speed_mps`` etc. override ``SimParams``.
    The Recording carries truth poses and metadata: source, scenario, seed, world (``World.to_metadata``),
    ring, sim (every parameter), duration_scale and counts (readings by outcome).
    """
    sc = get_scenario(scenario)
    if not (isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) and seed >= 0):
        raise ScenarioError(f"seed must be a non-negative integer, got {seed!r}")
    if not (np.isfinite(duration_scale) and 0.0 < duration_scale <= 1.0):
        raise ScenarioError(f"duration_scale must be in (0, 1], got {duration_scale}")
    p = sim_params(scenario, **overrides)
    if p.duration_s is not None and not (np.isfinite(p.duration_s) and p.duration_s > 0):
        raise ScenarioError(f"duration_s must be positive, got {p.duration_s}")
    for name in ("reading_rate_hz", "odom_rate_hz", "truth_rate_hz"):
        if not (np.isfinite(getattr(p, name)) and getattr(p, name) > 0):
            raise ScenarioError(f"{name} must be positive, got {getattr(p, name)}")
    ring = ring if ring is not None else ring_from_name(sc.ring)
    ez0 = ring.name == "thesis-ez0-5"
    try:
        sonar = SonarModel(p.rays_per_cone, p.critical_angle_rad, p.multipath, p.range_noise_std_m,
                           p.range_noise_rel,
                           (0.0254 if ez0 else 0.0) if p.quantisation_m is None else p.quantisation_m,
                           ez0 if p.clamp_below_min is None else p.clamp_below_min, p.dropout_prob)
        odo = OdometryModel(p.wheel_radius_m, p.wheelbase_m, p.ticks_per_rev, p.radius_error_left,
                            p.radius_error_right, p.wheelbase_error, p.slip_std)
        traj = plan_waypoints(np.array(sc.waypoints), p.speed_mps, p.turn_rate_radps)
    except ValueError as e:
        raise ScenarioError(f"scenario {scenario!r}: {e}") from None
    t_end = traj.duration_s * duration_scale
    if p.duration_s is not None:
        t_end = min(t_end, p.duration_s)
    traj = traj.truncated(t_end)
    world = sc.build_world()

    slip_rng, noise_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(int(seed)).spawn(2))

    def stamps(rate: float) -> np.ndarray:
        return np.arange(int(np.floor(t_end * rate + 1e-9)) + 1) / rate

    truth_t = stamps(p.truth_rate_hz)
    odom_t = stamps(p.odom_rate_hz)
    _, odom_pose = simulate_odometry(traj, odom_t, odo, slip_rng)
    range_t, range_sensor = reading_schedule(0.0, t_end, len(ring), p.reading_rate_hz)
    sensor_world = compose(traj.poses(range_t), ring.poses()[range_sensor])
    range_m, counts = simulate_ranges(world, ring, sensor_world, range_sensor, sonar, noise_rng)
    meta = {
        "source": "simulator",
        "scenario": scenario,
        "seed": int(seed),
        "world": world.to_metadata(),
        "ring": ring.name,
        "sim": dataclasses.asdict(p),
        "duration_scale": float(duration_scale),
        "path_length_m": float(traj.distance_travelled(np.array([t_end]))[0]),
        "counts": counts,
    }
    return Recording(odom_t, odom_pose, range_t, range_sensor, range_m, ring,
                     truth_t, traj.poses(truth_t), meta)


def write_world_files(folder: str | None = None) -> list[str]:
    """Write every scenario's world as ``<folder>/<scenario>.yaml`` (default: the package's ``worlds/``,
    the copies shipped for the C++ robot server's simulated plant). Returns the paths written."""
    from pathlib import Path
    out = Path(folder) if folder else Path(__file__).with_name("worlds")
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in SCENARIOS:
        p = out / f"{name}.yaml"
        tmp = p.with_suffix(".yaml.tmp")
        tmp.write_text(f"# World of the built-in scenario {name!r}; generated by\n"
                       f"# `python -m sonarslam.evaluation.sim` from scenarios.py: edit that, not this.\n"
                       + scenario_world(name).to_yaml())
        tmp.replace(p)
        paths.append(str(p))
    return paths

