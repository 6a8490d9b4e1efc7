"""``sonarslam live``: map while the input arrives, seen in Foxglove. Parses arguments, calls the library."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def live_cmd(output: Path = typer.Option(..., "-o", "--output", help="Output folder (the files of `sonarslam map`)."),
             replay: Optional[Path] = typer.Option(None, "--replay", help="Replay this log (any log `map` reads)."),
             robot: Optional[str] = typer.Option(None, "--robot", help="Map from a robot-server at HOST[:PORT]."),
             token: Optional[str] = typer.Option(None, "--token", envvar="SONARSLAM_ROBOT_TOKEN",
                                                 help="--robot: the role's token."),
             access: Optional[Path] = typer.Option(None, "--access", help="--robot: read the token from the server's "
                                                   "access file (monitor role)."),
             rate: str = typer.Option("1.0", "--rate", help="--replay: times real time (1.0), or 'max'."),
             duration_s: Optional[float] = typer.Option(None, "--duration-s", help="--robot: stop after this many "
                                                        "seconds (default: until Ctrl-C or the end of the run)."),
             ring: Optional[str] = typer.Option(None, help="Ring preset or YAML file: supplies or overrides the geometry."),
             config: Optional[Path] = typer.Option(None, "--config", "-c", help="Config YAML (see `config dump`)."),
             fmt: Optional[str] = typer.Option(None, "--format", help="--replay: log format, if not clear from the name."),
             foxglove_port: int = typer.Option(8765, "--foxglove-port", help="Foxglove WebSocket port (0: any free)."),
             foxglove_host: str = typer.Option("127.0.0.1", "--foxglove-host", help="Address the Foxglove server binds to."),
             no_foxglove: bool = typer.Option(False, "--no-foxglove", help="No Foxglove server."),
             wait_client_s: float = typer.Option(0.0, "--wait-client", help="Wait up to this many seconds for a "
                                                 "Foxglove client to subscribe before starting."),
             hold_s: float = typer.Option(0.0, "--hold", help="Keep serving this many seconds after the end."),
             map_interval_s: float = typer.Option(0.5, "--map-interval", help="Send the live map at most this "
                                                  "often [s] (and at every loop closure)."),
             record_view: Optional[Path] = typer.Option(None, "--record-view", help="Also write every message "
                                                        "sent to Foxglove into this MCAP (see pipeline/live/snapshot.py)."),
             record_input: Optional[Path] = typer.Option(None, "--record-input", help="Also write the input as "
                                                         "received (an MCAP recording): `sonarslam map` with "
                                                         "graph.solver.online: true maps it to the live result.")):
    """Map live with the graph back-end (ISAM2) from a replayed log or a robot, served to Foxglove."""
    from .common import console, errors as _errors
    with _errors():
        from .commands import _load_config
        from .common import CliError
        from sonarslam.pipeline.rings import load_ring
        from sonarslam.pipeline.live.session import run_live
        from sonarslam.pipeline.live.sources import parse_rate, replay_chunks
        if (replay is None) == (robot is None):
            raise CliError("live needs exactly one source: --replay LOG or --robot HOST[:PORT]")
        cfg = _load_config(config, "graph")
        ring_obj = load_ring(ring) if ring else None
        viewer = None
        if replay is not None:
            from sonarslam.pipeline.readers import load_recording
            r = parse_rate(rate)
            rec = load_recording(replay, ring=ring_obj, fmt=fmt)
            source, ring_used, recording, meta = replay_chunks(rec, r), rec.ring, rec, None
        else:
            from sonarslam.pipeline.live.robot import open_robot
            source, ring_used, meta = open_robot(robot, token, access, ring_obj, duration_s, log=console.print)
            recording = None
        if not no_foxglove:
            from sonarslam.pipeline.live.foxglove_viewer import FoxgloveViewer
            viewer = FoxgloveViewer(ring_used, cfg.grid.cell_size_m, host=foxglove_host, port=foxglove_port,
                                    map_interval_s=map_interval_s, record_path=record_view)
            console.print(f"Foxglove: ws://{foxglove_host}:{viewer.port} (layout docs/foxglove/live-layout.json)",
                          markup=False, highlight=False, soft_wrap=True)
            if wait_client_s > 0:
                viewer.wait_for_client(wait_client_s)
        try:
            summary = run_live(source, ring_used, cfg, output, viewer=viewer, recording=recording, metadata=meta,
                               log=lambda s: console.print(s, markup=False, highlight=False),
                               record_input=record_input)
            if viewer is not None and hold_s > 0:
                viewer.hold(hold_s)
        finally:
            if viewer is not None:
                viewer.close()
    live = summary["backend_details"]["live"]
    rtf = live["real_time_factor"]
    console.print(f"live: {summary['backend_details']['submaps']} submaps in {live['wall_s']:.1f} s"
                  + (f" ({rtf:.1f}x real time)" if rtf else "") + f", lag max {live['lag_max_s']:.2f} s; "
                  f"wrote {output}/")


def register(app: typer.Typer) -> None:
    """Add ``live`` to the ``sonarslam`` command line."""
    app.command("live")(live_cmd)
