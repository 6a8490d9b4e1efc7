"""Live mapping: the graph back-end online (ISAM2), fed from a replayed log or a robot, seen in Foxglove.

- ``cutter.SubmapCutter``: submaps closed as readings arrive, the batch ``build_submaps``'s bit for bit;
- ``mapper.LiveMapper``: drives ``GraphBuilder``'s incremental interface; ``finish`` gives the result of the
  offline ``graph.solver.online: true`` run;
- ``compose.SubmapComposer``: the live map as the submaps' grids at their current anchors;
- ``sources``: replay chunks at a rate; ``robot``: the robot-server's telemetry, drained in a thread;
- ``foxglove_viewer.FoxgloveViewer``: the Foxglove WebSocket server (foxglove-sdk); ``layout``: its Foxglove
  layout (docs/foxglove/live-layout.json); ``snapshot``: the messages it sent, drawn headless;
- ``session.run_live``: the whole session, writing the files of ``sonarslam map``; ``cli``: the command.
"""
from __future__ import annotations

from .compose import ComposedMap, SubmapComposer
from .cutter import LiveInputError, OdometryTrack, SubmapCutter
from .mapper import LiveConfigError, LiveMapper, SubmapEvent, live_config
from .session import run_live
from .sources import Chunk, LiveSourceError, parse_rate, replay_chunks

__all__ = ["Chunk", "ComposedMap", "LiveConfigError", "LiveInputError", "LiveMapper", "LiveSourceError",
           "OdometryTrack", "SubmapComposer", "SubmapCutter", "SubmapEvent", "live_config", "parse_rate",
           "replay_chunks", "run_live"]
