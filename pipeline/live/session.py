"""One live mapping session, top to bottom: chunks in, the mapper, a viewer fed as it goes, files at the end.

    summary = run_live(replay_chunks(rec, rate), rec.ring, config, out_dir, viewer=FoxgloveViewer(...))

The files in ``out_dir`` are those of ``sonarslam map`` (``pipeline.run.write_outputs``) with the content of
the offline ``graph.solver.online: true`` run; summary.json's ``timings_s`` and ``backend_details.live``
add the live figures (wall time, real-time factor, lag, submap-close-to-map-sent latency).
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Callable, Iterable, Optional, Protocol

import numpy as np

from ..recording import Recording, Ring
from ..run import write_outputs
from .mapper import LiveMapper, SubmapEvent
from .sources import Chunk


class LiveViewer(Protocol):
    """What the session tells a viewer (``foxglove.FoxgloveViewer``)."""

    map_latencies_s: list[float]     # per submap: from its closing to the first map sent with it [s]

    def update(self, mapper: LiveMapper, chunk: Chunk, events: list[SubmapEvent], status: dict) -> None:
        """After each chunk, with the submaps that closed in it."""

    def final(self, mapper: LiveMapper, rec: Recording, result, status: dict) -> None:
        """Once, after the output files are written."""


def status_of(mapper: LiveMapper, lag_s: float, state: str, queued: int = 0, cache: Optional[dict] = None) -> dict:
    """The status message: graph size, loops, where the mapper is against its input. ``cache``: a dict kept
    by the caller, so that the loops' robust weights are evaluated only when the graph changed."""
    b = mapper.builder
    key = (len(mapper.submaps), len(b.loop_records))
    if cache is not None and cache.get("key") == key:
        acc, n_loops = cache["loops"]
    else:
        est = b.estimate
        accept = mapper.config.graph.loops.accept_weight
        weights = [b.graph.factor_weight(r, est) for r in b.loop_records] if len(est) else []
        acc, n_loops = int(sum(w >= accept for w in weights)), len(weights)
        if cache is not None:
            cache.update(key=key, loops=(acc, n_loops))
    tried = b.loops_tried + b.loop_search.tried
    c = mapper.cutter
    return {"state": state, "submaps": len(mapper.submaps), "nodes": int(b.graph.n_nodes),
            "factors": {k: int(v) for k, v in b.graph.counts().items()},
            "loop_closures_accepted": acc,
            "loop_closures_rejected": int(tried - b.loops_added + (n_loops - acc)),
            "readings": int(c.n_readings), "readings_waiting": int(c.n_readings - c.start),
            "input_time_s": float(mapper.input_time) if math.isfinite(mapper.input_time) else None,
            "mapped_time_s": float(mapper.mapped_time) if math.isfinite(mapper.mapped_time) else None,
            "lag_s": float(lag_s), "chunks_queued": int(queued)}


def run_live(chunks: Iterable[Chunk], ring: Ring, config, out_dir: str | Path, viewer: Optional[LiveViewer] = None,
             recording: Optional[Recording] = None, metadata: Optional[dict] = None,
             log: Optional[Callable[[str], None]] = None, log_every_s: float = 5.0,
             record_input: Optional[str | Path] = None) -> dict:
    """Map ``chunks`` live and write the outputs. ``recording``: the replayed Recording (its metadata and
    truth go into the outputs); else the input as received (with ``metadata``). ``log``: a console line
    every ``log_every_s`` of wall time and whenever the lag passes 1 s. ``record_input``: also write the
    input as received (``mcap_io.write_recording``, the native MCAP), which ``sonarslam map`` with
    ``graph.solver.online: true`` maps to the live result. Returns summary.json's content."""
    mapper = LiveMapper(ring, config)
    wall0 = time.perf_counter()
    lags: list[float] = []
    close_to_graph: list[float] = []
    last_log = wall0
    lag_warned = False
    t_first = t_last = None
    status_cache: dict = {}
    interrupted = False
    truth_t: list[np.ndarray] = []
    truth_pose: list[np.ndarray] = []
    try:
        for chunk in chunks:
            if chunk.truth is not None:
                truth_t.append(chunk.truth[0])
                truth_pose.append(chunk.truth[1])
            if t_first is None and (len(chunk.odom_t) or len(chunk.range_t)):
                t_first = float(min(np.r_[chunk.odom_t[:1], chunk.range_t[:1]]))
            mapper.add_readings(chunk.range_t, chunk.range_sensor, chunk.range_m)
            mapper.add_odometry(chunk.odom_t, chunk.odom_pose)
            events = mapper.poll()
            now = time.perf_counter()
            lag = max(0.0, now - chunk.due_wall)
            lags.append(lag)
            close_to_graph += [e.t_wall_added - e.t_wall_closed for e in events]
            t_last = chunk.t_end
            status = status_of(mapper, lag, "running", chunk.queued, status_cache)
            if viewer is not None:
                viewer.update(mapper, chunk, events, status)
            if log is not None and (now - last_log >= log_every_s or (lag > 1.0 and not lag_warned)):
                log(f"live: {status['submaps']} submaps, {status['nodes']} nodes, loops "
                    f"{status['loop_closures_accepted']} accepted / {status['loop_closures_rejected']} rejected, "
                    f"input t = {chunk.t_end - t_first:.1f} s, lag {lag:.2f} s"
                    + (f", {chunk.queued} chunks queued" if chunk.queued else ""))
                last_log, lag_warned = now, lag > 1.0
    except KeyboardInterrupt:      # Ctrl-C ends the input, not the session: what was received is mapped
        interrupted = True
        if log is not None:
            log("live: interrupted; mapping what was received and writing the outputs")
    finally:
        if hasattr(chunks, "close"):
            chunks.close()         # a generator source: its connection and thread end here
    truth = (np.concatenate(truth_t), np.concatenate(truth_pose)) if truth_t else None
    if interrupted and recording is not None:
        metadata = {**recording.metadata, "interrupted": True}
        recording = None           # the outputs describe what was mapped, not the whole log
    rec_live, result, events = mapper.finish(metadata, truth)
    close_to_sent = list(viewer.map_latencies_s) if viewer is not None else []
    close_to_graph += [e.t_wall_added - e.t_wall_closed for e in events]
    wall = time.perf_counter() - wall0
    rec = recording if recording is not None else rec_live
    if recording is not None and (len(recording.odom_t) != len(rec_live.odom_t)
                                  or recording.n_readings != rec_live.n_readings):
        raise RuntimeError("the replay did not deliver the whole recording")
    span = (t_last - t_first) if t_first is not None and t_last is not None else 0.0
    live = {"wall_s": wall, "input_span_s": float(span),
            "real_time_factor": float(span / wall) if wall > 0 else None,
            "lag_max_s": float(max(lags)) if lags else 0.0,
            "lag_median_s": float(np.median(lags)) if lags else 0.0,
            "submap_close_to_graph_median_s": float(np.median(close_to_graph)) if close_to_graph else None,
            "submap_close_to_map_sent_median_s": float(np.median(close_to_sent)) if close_to_sent else None,
            "submap_close_to_map_sent_max_s": float(np.max(close_to_sent)) if close_to_sent else None,
            "maps_sent_for": len(close_to_sent)}
    result.timings_s["total"] = wall
    result.timings_s["live_wall"] = wall
    result.extra["live"] = live
    if record_input is not None:           # first: the input is kept even if an output cannot be written
        from ..mcap_io import write_recording
        write_recording(rec_live, record_input)
    summary = write_outputs(out_dir, rec, result, mapper.config)
    if viewer is not None:
        viewer.final(mapper, rec, result, status_of(mapper, 0.0, "done"))
    return summary
