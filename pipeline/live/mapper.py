"""The graph back-end run online: readings and odometry in time order, ISAM2 updated at every submap.

    mapper = LiveMapper(ring, config)
    mapper.add_odometry(t, pose); mapper.add_readings(t, sensor, range_m)   # in time order, any chunks
    for event in mapper.poll(): ...        # the submaps that closed, with the estimate after each
    result = mapper.finish()               # a BackendResult, as graph.run gives with graph.solver.online

``LiveMapper`` drives ``GraphBuilder``'s incremental interface (``add_submap``, ``estimate``, ``solve``)
with submaps cut by ``SubmapCutter`` (the batch ``build_submaps``'s submaps, bit for bit), so the final
trajectory is that of the offline ``online: true`` run on the same readings.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Optional

import numpy as np

from sonarslam.errors import SonarslamError
from sonarslam.factors.calibration import segments_from_odometry

from ..backends.base import BackendResult
from ..backends.graph import GraphBuilder
from ..backends.graph import calibration_pass, finish, odometry_only  # the batch run's, so that both agree
from ..config import apply_overrides
from ..recording import Recording, Ring
from .cutter import LiveInputError, SubmapCutter
from ..backends.graph.submaps import Submap


class LiveConfigError(SonarslamError):
    """A configuration the live mapper cannot run as the offline run does."""


def live_config(config):
    """``config`` with ``graph.solver.online`` on; refuses the options that need the whole log first."""
    if config.backend != "graph":
        raise LiveConfigError(f"live mapping runs the graph back-end, the config says backend: {config.backend}")
    o = config.graph.odometry
    need_all = [name for name, on in (("graph.odometry.despike", o.despike),
                                      ("graph.odometry.yaw_bias_rad_per_m", o.yaw_bias_rad_per_m != 0.0),
                                      ("graph.odometry.calibration_passes", o.calibration_passes > 0),
                                      ("graph.loops.debug_injected", bool(config.graph.loops.debug_injected)),
                                      ("graph.odometry.time_offset_s",
                                       o.time_offset_s != "auto" and float(o.time_offset_s) != 0.0))
                if on]
    if need_all:
        raise LiveConfigError(f"{', '.join(need_all)}: needs the whole log before the first submap; "
                              "not available in live mapping (set it off / to 0)")
    # graph.heading.enabled: auto (a choice between two finished runs) is run without wall frames here, as
    # the offline online mode runs it (the builder and the cutter take only `true` as on); likewise
    # graph.odometry.time_offset_s: auto (an estimate over the whole log) is no offset, online or live.
    return apply_overrides(config, {"graph": {"solver": {"online": True}}}, "live")


@dataclass
class SubmapEvent:
    """One submap closed and added to the graph."""

    submap: Submap
    t_wall_closed: float          # time.perf_counter() when the cutter returned it [s]
    t_wall_added: float           # ... when the builder had added it (ISAM2 updated) [s]
    estimate: np.ndarray          # (K, 3) every anchor's estimate after it
    new_loops: list               # FactorRecords of the loop factors it brought


class LiveMapper:
    """Readings and odometry in time order in, submaps and an ISAM2 estimate as they come, the
    offline ``online: true`` result at the end."""

    def __init__(self, ring: Ring, config) -> None:
        self.config = live_config(config)
        self.ring = ring
        self.cutter = SubmapCutter(ring, self.config)
        self.builder = GraphBuilder(self.config)
        self.submaps: list[Submap] = []
        self.timings = {"submaps": 0.0, "graph": 0.0}
        self.t_wall_start = time.perf_counter()
        self._calibrated = bool(self.config.graph.odometry.calibration)

    # --- input ------------------------------------------------------------------------------------------
    def add_odometry(self, t, pose) -> None:
        """Odometry samples (stamps [s] increasing strictly, poses (N, 3) [m, m, rad] in the odom frame)."""
        self.cutter.add_odometry(t, pose)

    def add_readings(self, t, sensor, range_m) -> None:
        """Range readings (stamps [s] non-decreasing, sensor index into the ring, range [m], NaN = no echo)."""
        self.cutter.add_readings(t, sensor, range_m)

    # --- output as it goes ------------------------------------------------------------------------------
    @property
    def estimate(self) -> np.ndarray:
        """(K, 3) the current ISAM2 estimate of every anchor (map frame)."""
        return self.builder.estimate

    @property
    def input_time(self) -> float:
        """The latest stamp received [s] (odometry or reading)."""
        c = self.cutter
        t = [c.odometry.t_last]
        if c.range_t.n:
            t.append(float(c.range_t.view[-1]))
        return max(t)

    @property
    def mapped_time(self) -> float:
        """The stamp of the latest reading in a closed submap [s] (-inf before the first)."""
        c = self.cutter
        return float(c.range_t.view[c.start - 1]) if c.start else -np.inf

    def poll(self, final: bool = False) -> list[SubmapEvent]:
        """Close the submaps whose end is known, add each to the graph; returns them in order."""
        t0 = time.perf_counter()
        closed = self.cutter.poll(final)
        self.timings["submaps"] += time.perf_counter() - t0
        events = []
        for sm in closed:
            t_closed = time.perf_counter()
            n_loops = len(self.builder.loop_records)
            self.builder.add_submap(sm, self._segment(sm))
            self.submaps.append(sm)
            t_added = time.perf_counter()
            self.timings["graph"] += t_added - t_closed
            events.append(SubmapEvent(sm, t_closed, t_added, self.builder.estimate,
                                      list(self.builder.loop_records[n_loops:])))
        return events

    def _segment(self, sm: Submap):
        """The odometry samples from the previous anchor to this one, as ``build_graph`` gives them."""
        if not self._calibrated or not self.submaps:
            return None
        odo = self.cutter.odometry
        t_anchor = np.array([self.submaps[-1].t_anchor, sm.t_anchor])
        return segments_from_odometry(odo.t.view, odo.pose.view, t_anchor)[0]

    # --- the end ----------------------------------------------------------------------------------------
    def finish(self, metadata: Optional[dict] = None, truth: Optional[tuple[np.ndarray, np.ndarray]] = None
               ) -> tuple[Recording, BackendResult, list[SubmapEvent]]:
        """Every remaining reading into submaps, the final solve, corrected trajectory and render (as
        ``graph.run`` does after its one pass); returns the whole input as a Recording (with ``truth``,
        (stamps, (K, 3) poses), where known), the result and the events of the last submaps."""
        events = self.poll(final=True)
        kw = {} if truth is None else {"truth_t": truth[0], "truth_pose": truth[1]}
        rec = self.cutter.recording(metadata=dict(metadata or {}), **kw)
        return rec, self._result(rec), events

    def _result(self, rec: Recording) -> BackendResult:
        # The batch run's own last steps (graph.finish) after one pass with prepare_odometry a no-op (what
        # live_config allows); tests/test_live.py checks the two agree.
        config, builder, cfg = self.config, self.builder, self.config.graph
        timings = {"prepare_odometry": 0.0, **self.timings}
        for k, v in builder.timings.items():
            timings[f"graph_{k}"] = v
        extra: dict = {"registration": cfg.matching.front_end, "online": True,
                       "odometry_yaw_bias_rad_per_m": 0.0, "submaps": len(self.submaps)}
        if not self.submaps:
            return odometry_only(rec, rec, config, timings, extra)
        t0 = time.perf_counter()
        solution = builder.solve()
        timings["optimize"] = time.perf_counter() - t0
        if solution.calibration is not None:
            extra["calibration_passes"] = [calibration_pass(builder, solution)]
        return finish(rec, rec, self.submaps, builder, solution, config, timings, extra)


__all__ = ["LiveConfigError", "LiveInputError", "LiveMapper", "SubmapEvent", "live_config"]
