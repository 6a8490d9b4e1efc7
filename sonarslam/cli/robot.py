"""``sonarslam robot``: drive and watch a robot-server over the network (the client library is
``sonarslam.pipeline.robot_client``)."""
from __future__ import annotations

import json
import socket
from pathlib import Path
from typing import Any, Callable, Optional

import typer

from sonarslam.errors import user_path
from sonarslam.pipeline.robot_client import (RobotClient, load_trajectory, parse_host, read_access_file,
                                             record_live)

from .common import CliError, errors

robot_app = typer.Typer(no_args_is_help=True, help="Drive and watch a robot-server over the network.")

_HOST = typer.Argument(..., help="Server address HOST[:PORT] (default port 7654).")
_TOKEN = typer.Option(None, "--token", envvar="SONARSLAM_ROBOT_TOKEN", help="The role's token.")
_ACCESS = typer.Option(None, "--access", help="Read the token from the server's access file.")


def _connect(host: str, role: str, token: Optional[str], access: Optional[Path]) -> RobotClient:
    if token is None and access is not None:
        token = read_access_file(access).get(f"{role}_token")
    if not token:
        raise typer.BadParameter(f"no {role} token: give --token, SONARSLAM_ROBOT_TOKEN or --access FILE")
    h, p = parse_host(host)
    try:
        return RobotClient(h, p, role, token)
    except (ConnectionError, socket.gaierror, TimeoutError) as e:
        raise CliError(f"robot server {h}:{p}: {e.strerror or e or type(e).__name__}") from None


def _echo_json(d: Any) -> None:
    typer.echo(json.dumps(d, indent=2, sort_keys=True))


def _parse_fault(text: str) -> tuple[str, str, float]:
    """``--fault KIND:WHEEL:AT_FRACTION`` -> (kind, wheel, fraction of the run in [0, 1])."""
    parts = text.split(":")
    try:
        frac = float(parts[2]) if len(parts) == 3 else None
    except ValueError:
        frac = None
    if frac is None or not 0.0 <= frac <= 1.0:
        raise CliError(f"--fault {text!r}: expected KIND:WHEEL:AT_FRACTION with a fraction in [0, 1], "
                       f"e.g. radius_loss:left:0.5")
    return parts[0], parts[1], frac


def _guard(fn: Callable[[], None]) -> None:
    """The CLI's error rule, plus: a server that stops answering or drops the connection is not a bug."""
    with errors():
        try:
            fn()
        except (TimeoutError, ConnectionError) as e:
            raise CliError(f"robot server: {e}") from None


@robot_app.command("status")
def status_cmd(host: str = _HOST, token: Optional[str] = _TOKEN, access: Optional[Path] = _ACCESS):
    """Print the robot's state as JSON (monitor role)."""
    def go():
        with _connect(host, "monitor", token, access) as c:
            _echo_json(c.status())
    _guard(go)


@robot_app.command("run")
def run_cmd(trajectory: Path = typer.Argument(..., help="Trajectory YAML (waypoints, speed_mps, ...)."),
            host: str = typer.Option("127.0.0.1", "--host", help="Server HOST[:PORT]."),
            token: Optional[str] = _TOKEN, access: Optional[Path] = _ACCESS,
            fault: Optional[str] = typer.Option(None, "--fault",
                                                help="KIND:WHEEL:AT_FRACTION, e.g. radius_loss:left:0.5"),
            fetch: Optional[Path] = typer.Option(None, "--fetch", help="Download the run's recording here.")):
    """Drive a trajectory to its end (control role), optionally injecting a fault part way."""
    def go():
        traj = load_trajectory(trajectory)
        injected = _parse_fault(fault) if fault else None
        with _connect(host, "control", token, access) as c:
            rep = c.run(traj["waypoints"], traj.get("speed_mps", 0.08), traj.get("corner_radius_m", 0.5),
                        traj.get("accel_mps2", 0.05))
            typer.echo(f"run {rep['run_id']}: {rep['length_m']:.2f} m, {rep['duration_s']:.1f} s planned")
            t_end = c.wait_run(rep["run_id"], False, 10.0)["run"]["start_s"] + rep["duration_s"]
            if injected:
                kind, wheel, frac = injected
                st = c.wait_until(lambda s: s["t_s"] >= s["run"]["start_s"] + float(frac) * rep["duration_s"],
                                  timeout_s=1e6)
                c.inject_fault(kind, wheel)
                typer.echo(f"injected {kind} {wheel} at t = {st['t_s']:.1f} s")
            st = c.wait_run(rep["run_id"], True, timeout_s=1e6)
            typer.echo(f"finished: mode {st['mode']}, t {st['t_s']:.1f} s (planned end {t_end:.1f} s); "
                       f"faults {st['faults']}")
            if fetch and rep.get("recording"):
                c.wait_until(lambda s: True, timeout_s=1)
                with user_path(fetch, "--fetch file"):
                    c.fetch(rep["recording"], fetch)
                typer.echo(f"wrote {fetch}")
    _guard(go)


@robot_app.command("gains")
def gains_cmd(host: str = _HOST, token: Optional[str] = _TOKEN, access: Optional[Path] = _ACCESS,
              kp: Optional[float] = typer.Option(None, help="PI proportional gain [duty per rad/s]."),
              ki: Optional[float] = typer.Option(None, help="PI integral gain [duty per rad]."),
              k1: Optional[float] = typer.Option(None, help="Sliding-mode k1 [1/s]."),
              k2: Optional[float] = typer.Option(None, help="Sliding-mode k2 [1/s].")):
    """Set controller gains (control role); without options, print the current ones."""
    def go():
        pi = {k: v for k, v in (("kp", kp), ("ki", ki)) if v is not None}
        smc = {k: v for k, v in (("k1", k1), ("k2", k2)) if v is not None}
        with _connect(host, "control" if (pi or smc) else "monitor", token, access) as c:
            if pi or smc:
                c.gains(pi or None, smc or None)
            _echo_json(c.status()["gains"])
    _guard(go)


@robot_app.command("fault")
def fault_cmd(host: str = _HOST, kind: str = typer.Option("radius_loss", help="radius_loss|motor_failure|encoder_stuck|bumper"),
              wheel: str = typer.Option("left", help="left|right"),
              magnitude: Optional[float] = typer.Option(None, help="Fault size in [0, 1]."),
              clear: bool = typer.Option(False, "--clear", help="Remove every injected fault."),
              token: Optional[str] = _TOKEN, access: Optional[Path] = _ACCESS):
    """Inject or clear a simulated fault (control role)."""
    def go():
        with _connect(host, "control", token, access) as c:
            _echo_json(c.clear_faults() if clear else c.inject_fault(kind, wheel, magnitude))
    _guard(go)


@robot_app.command("stop")
def stop_cmd(host: str = _HOST, token: Optional[str] = _TOKEN, access: Optional[Path] = _ACCESS,
             emergency: bool = typer.Option(False, "--emergency", help="Motors off at once (latched).")):
    """Stop the robot (control role)."""
    def go():
        with _connect(host, "control", token, access) as c:
            _echo_json(c.estop() if emergency else c.stop())
    _guard(go)


@robot_app.command("watch")
def watch_cmd(host: str = _HOST, token: Optional[str] = _TOKEN, access: Optional[Path] = _ACCESS,
              rate_hz: float = typer.Option(2.0, help="Telemetry frames per second."),
              count: int = typer.Option(0, help="Stop after this many frames (0 = until interrupted).")):
    """Print telemetry lines (monitor role)."""
    def go():
        with _connect(host, "monitor", token, access) as c:
            c.subscribe(rate_hz)
            n = 0
            while count == 0 or n < count:
                m = c.telemetry(timeout_s=10.0)
                p = m["probabilities"]
                best = max(p, key=p.get) if p else "-"
                typer.echo(f"t {m['t_s']:8.2f} s  {m['mode']:<14} odom {m['odom'][0]:7.3f} {m['odom'][1]:7.3f} "
                           f"{m['odom'][2]:6.3f}  most likely {best} {p.get(best, 0):.3f}")
                n += 1
                if n % max(1, int(rate_hz * 10)) == 0:
                    c.ping()
    _guard(go)


@robot_app.command("record")
def record_cmd(host: str = _HOST, output: Path = typer.Option(..., "-o", "--output", help="Recording .mcap to write."),
               token: Optional[str] = _TOKEN, access: Optional[Path] = _ACCESS,
               duration_s: float = typer.Option(0.0, help="Stop after this many wall seconds (0 = at the run's end)."),
               rate_hz: float = typer.Option(10.0, help="Telemetry frames per second.")):
    """Write the live stream to a local Recording (monitor role)."""
    def go():
        from sonarslam.pipeline.mcap_io import write_recording
        with _connect(host, "monitor", token, access) as c:
            live = record_live(c, duration_s=duration_s, rate_hz=rate_hz)
            rec = live.to_recording(c.welcome, {"server": host})
        write_recording(rec, output)
        typer.echo(f"wrote {output}: {len(rec.odom_t)} odometry poses, {rec.n_readings} readings")
    _guard(go)


