"""The ``sonarslam`` command line: parses arguments and calls the library, nothing else.

The top layer: the only module that knows the pipeline (I/O, back-ends), the evaluation (simulator,
metrics, suites) and the robot client together.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

from sonarslam.errors import SonarslamError

from .common import CliError, bug, console, errors, fail, progress_bar

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Mapping for robots with a few sonars or ToF rangers and wheel odometry.")
config_app = typer.Typer(no_args_is_help=True, help="Show or check configurations.")
app.add_typer(config_app, name="config")

BACKEND_HELP = "Back-end: odometry, thesis or graph."


def _version(value: bool) -> None:
    if value:
        from sonarslam import __version__
        typer.echo(f"sonarslam {__version__}")
        raise typer.Exit()


@app.callback()
def _main(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="Print the version and exit.")) -> None:
    """Mapping for robots with a few sonars or ToF rangers and wheel odometry."""


def _reader_options(items: Optional[list[str]]) -> dict:
    """``--reader-option key=value`` (repeatable) to a dict; values parsed as YAML scalars."""
    import yaml
    out: dict = {}
    for it in items or []:
        if "=" not in it:
            raise CliError(f"--reader-option {it!r}: expected key=value")
        k, v = it.split("=", 1)
        try:
            out[k.strip()] = yaml.safe_load(v)
        except yaml.YAMLError as e:
            from sonarslam.pipeline.yaml_file import yaml_error_text
            raise CliError(f"--reader-option {it!r}: the value is not a YAML scalar ({yaml_error_text(e)})") from None
    return out


READER_OPTION_HELP = "Reader option key=value (repeatable), e.g. time_source=line_order, laser_offset_m=0.04."


def _load_config(config_path: Optional[Path], backend: Optional[str], online: bool = False):
    from sonarslam.pipeline.config import Config, apply_overrides, load_config
    cfg = load_config(config_path) if config_path else Config()
    over: dict = {}
    if backend:
        over["backend"] = backend
    if online:
        over["graph"] = {"solver": {"online": True}}
    return apply_overrides(cfg, over, "command line") if over else cfg


@app.command()
def simulate(scenario: str = typer.Argument(..., help="Scenario: thesis-hallway, thesis-room, loop, open-hall."),
             output: Path = typer.Option(..., "-o", "--output", help="Recording to write (.mcap)."),
             seed: int = typer.Option(0, help="Random seed: the same seed gives the same recording."),
             ring: Optional[str] = typer.Option(None, help="Ring preset or ring YAML (default: the scenario's)."),
             duration_s: Optional[float] = typer.Option(None, help="Stop after this many seconds of driving.")):
    """Simulate a built-in scenario with ground truth and write it as a Recording (MCAP)."""
    with errors():
        from sonarslam.evaluation.sim import simulate as run_sim
        from sonarslam.pipeline.mcap_io import write_recording
        from sonarslam.pipeline.rings import load_ring
        kwargs = {"duration_s": duration_s} if duration_s else {}
        rec = run_sim(scenario, seed=seed, ring=load_ring(ring) if ring else None, **kwargs)
        write_recording(rec, output)
    console.print(f"wrote {output}: {len(rec.odom_t)} odometry poses, {rec.n_readings} readings, "
                  f"{rec.duration_s:.1f} s, ring {rec.ring.name}")


@app.command("map")
def map_cmd(log: Path = typer.Argument(..., help="Log to map (a Recording .mcap, or another supported format)."),
            output: Path = typer.Option(..., "-o", "--output", help="Output folder."),
            backend: Optional[str] = typer.Option(None, "--backend", "-b", help=BACKEND_HELP),
            ring: Optional[str] = typer.Option(None, help="Ring preset or YAML file: supplies or overrides the geometry."),
            config: Optional[Path] = typer.Option(None, "--config", "-c", help="Config YAML (see `config dump`)."),
            fmt: Optional[str] = typer.Option(None, "--format", help="Log format, if not clear from the name."),
            reader_option: Optional[list[str]] = typer.Option(None, "--reader-option", help=READER_OPTION_HELP),
            online: bool = typer.Option(False, "--online", help="Graph back-end: incremental ISAM2 in time order.")):
    """Map a log: writes map.yaml/.pgm/.png, trajectory.tum, summary.json and config.yaml into OUTPUT."""
    with errors():
        from sonarslam.pipeline.readers import load_recording
        from sonarslam.pipeline.rings import load_ring
        from sonarslam.pipeline.run import map_recording, write_outputs
        import time
        cfg = _load_config(config, backend, online)
        t0 = time.perf_counter()
        rec = load_recording(log, ring=load_ring(ring) if ring else None, fmt=fmt,
                             options=_reader_options(reader_option))
        load_s = time.perf_counter() - t0
        with progress_bar(f"map ({cfg.backend})") as progress:
            result = map_recording(rec, cfg, progress)
        summary = write_outputs(output, rec, result, cfg, load_time_s=load_s)
    rej = {k: v for k, v in summary["readings"].get("rejected", {}).items() if v}
    console.print(f"{cfg.backend}: {summary['readings'].get('used', 0)} readings used"
                  + (f", rejected {rej}" if rej else "") + f"; wrote {output}/")


@app.command()
def inspect(log: Path = typer.Argument(..., help="Any supported log."),
            fmt: Optional[str] = typer.Option(None, "--format", help="Log format, if not clear from the file."),
            ring: Optional[str] = typer.Option(None, help="Ring preset or YAML file: supplies or overrides the geometry."),
            reader_option: Optional[list[str]] = typer.Option(None, "--reader-option", help=READER_OPTION_HELP),
            config: Optional[Path] = typer.Option(None, "--config", "-c", help="Config YAML whose grid.max_cells is checked."),
            profile: bool = typer.Option(True, "--profile/--no-profile",
                                         help="Suggest an environment profile from the log's features (draws "
                                              "the odometry map; a suggestion: `map` runs the defaults)."),
            as_json: bool = typer.Option(False, "--json", help="Print the description as JSON.")):
    """Show what a log holds (topics or records, counts, duration, rate, ring, units) and what `map` would use,
    and suggest an environment profile (`sonarslam map LOG -c PROFILE.yaml`) from features measured without SLAM.

    Exits 2, after showing what it could read, when `map` would refuse the file."""
    with errors():
        from sonarslam.pipeline.inspect_log import format_inspection, inspect_log
        from sonarslam.pipeline.outputs import json_text
        from sonarslam.pipeline.rings import load_ring
        cfg = _load_config(config, None) if config else None
        d = inspect_log(log, fmt=fmt, ring=load_ring(ring) if ring else None,
                        options=_reader_options(reader_option), config=cfg, features=profile)
        if "features" in d:
            from sonarslam.evaluation.profiles import suggest
            d["profile"] = suggest(d["features"])
        elif "features_error" in d:
            d["profile"] = {"error": d["features_error"]}
    typer.echo(json_text(d) if as_json else format_inspection(d), nl=not as_json)
    if d.get("refused"):
        fail(CliError(d["refused"]))


@app.command()
def evaluate(output: Path = typer.Argument(..., help="A folder written by `sonarslam map`."),
             truth: Optional[Path] = typer.Option(None, "--truth",
                                                  help="The recording with ground truth (simulated .mcap)."),
             relations: Optional[Path] = typer.Option(
                 None, "--relations", help="A Kuemmerle relation file (t1 t2 dx dy dz droll dpitch dyaw per line): "
                 "mean translational / rotational relation error. For a graph run (summary.json with anchors) "
                 "also the per-submap yaw error, and loop precision / recall whenever summary.json lists its "
                 "loops, against the reference solved from the same file."),
             log: Optional[Path] = typer.Option(
                 None, "--log", help="With --relations: the log the map was made from; its odometry links the "
                 "reference's components into one frame (else each component is its own frame and loops "
                 "across two are unscored), places the reference between relation stamps (else a straight "
                 "line: degrees off in turns) and gives the raw odometry's per-submap yaw error. Default: the "
                 "recording summary.json names (input.source), where it exists."),
             as_json: bool = typer.Option(False, "--json", help="Print the metrics as JSON instead of a table.")):
    """Score a mapping output against ground truth and / or a relation file: writes OUTPUT/metrics.json."""
    with errors():
        if truth is None and relations is None:
            raise CliError("evaluate needs --truth RECORDING or --relations FILE (or both)")
        if log is not None and relations is None:
            raise CliError("--log is used with --relations only")
        from sonarslam.evaluation.evaluate import evaluate_output
        from sonarslam.pipeline.outputs import json_text
        m = evaluate_output(output, truth, relations, log)
    if as_json:
        typer.echo(json_text(m), nl=False)
        return
    Console().print(_metrics_table(m, output))


def _metrics_table(m: dict, output: Path) -> Table:
    """The headline figures of metrics.json as a two-column table."""
    from rich.markup import escape
    table = Table(title=escape(f"sonarslam evaluate: {output}"))
    table.add_column("metric")
    table.add_column("value", justify="right")

    def row(name: str, v, fmt: str = "{:.4f}") -> None:
        table.add_row(escape(name), "-" if v is None or (isinstance(v, float) and v != v) else fmt.format(v))
    if "ate_rmse_m" in m:
        row("ATE RMSE [m]", m["ate_rmse_m"])
        row("RPE 1 m, translation [m]", m.get("rpe_1m", {}).get("trans_rmse_m"))
        if "f1" in m:
            row("map F1", m["f1"], "{:.3f}")
    if "relations" in m:
        r = m["relations"]
        row("relation error, translation mean [m]", r["trans_mean_m"])
        row("relation error, translation std [m]", r["trans_std_m"])
        row("relation error, rotation mean [deg]", r["rot_mean_deg"], "{:.3f}")
        row("relation error, rotation std [deg]", r["rot_std_deg"], "{:.3f}")
        table.add_row("relations scored / outside the trajectory", f"{r['n']} / {r['n_outside']}")
    if "reference" in m:
        ref = m["reference"]
        table.add_row("reference: components / bridges", f"{ref['components']} / {ref['bridges']}")
        row("reference: own relation error [m]", ref["self_relation_error"]["trans_mean_m"])
        odo = ref.get("odometry")
        table.add_row("reference between relation stamps", escape(
            f"the odometry of {Path(odo['log']).name} ({odo['from']})" if odo and odo.get("log")
            else f"straight lines ({odo['from']} unreadable: {odo['error']})" if odo
            else "straight lines (no log: pass --log)"))
        pl = ref.get("placement")
        if pl:
            table.add_row("reference between stamps, left-out node yaw median / p90 [deg]",
                          f"{pl['yaw_median_deg']:.2f} / {pl['yaw_p90_deg']:.2f}")
    if "submap_yaw" in m:
        y = m["submap_yaw"]
        row("per-submap yaw error, optimised, median [deg]", y["optimised"]["median_deg"], "{:.2f}")
        row("per-submap yaw error, optimised, p90 [deg]", y["optimised"]["p90_deg"], "{:.2f}")
        if "odometry" in y:
            row("per-submap yaw error, odometry, median [deg]", y["odometry"]["median_deg"], "{:.2f}")
            row("per-submap yaw error, odometry, p90 [deg]", y["odometry"]["p90_deg"], "{:.2f}")
    if "loops" in m:
        lp = m["loops"]
        table.add_row("loops: built / accepted / unscored", f"{lp['loops']} / {lp['accepted']} / {lp['unscored']}")
        row("loop precision (true accepted / scored accepted)", lp["precision"], "{:.3f}")
        row("loop recall (overlapping pairs found)", lp["recall"], "{:.3f}")
        table.add_row("overlapping submap pairs", str(lp["overlapping_pairs"]))
        if "overlapping_pairs_in_reach" in lp:
            table.add_row("... searched / in the search window", f"{lp['overlapping_pairs_searched']} / "
                          f"{lp['overlapping_pairs_in_reach']}")
            row("loop recall of the queries with a pair in the window", lp["recall_in_reach"], "{:.3f}")
    return table


@app.command()
def demo(output: Path = typer.Option(Path("demo-out"), "-o", "--output", help="Folder for everything the demo writes."),
         seed: int = typer.Option(0, help="Simulation seed."),
         scenario: str = typer.Option("thesis-hallway", help="Scenario to simulate."),
         duration_s: Optional[float] = typer.Option(None, help="Simulate only this many seconds (quick look).")):
    """Simulate a scenario, map it with every back-end, evaluate, print a table."""
    with errors():
        from .demo import run_demo
        kwargs = {"duration_s": duration_s} if duration_s else {}
        with progress_bar("demo") as progress:
            rows = run_demo(output, scenario=scenario, seed=seed, progress=progress, **kwargs)
    table = Table(title=f"sonarslam demo: {scenario}, seed {seed}")
    from rich.markup import escape
    for col in ("backend", "ATE RMSE [m]", "RPE 1 m [m]", "map F1", "time [s]"):
        table.add_column(escape(col), justify="right" if col != "backend" else "left")
    for r in rows:
        table.add_row(r["backend"], f"{r['ate_rmse_m']:.3f}", f"{r['rpe_1m_trans_m']:.3f}",
                      "-" if r.get("f1") is None else f"{r['f1']:.3f}", f"{r['time_s']:.1f}")
    Console().print(table)
    console.print(f"everything is in {output}/")


@config_app.command("dump")
def config_dump(config: Optional[Path] = typer.Option(None, "--config", "-c", help="Config to check and print; default: the defaults.")):
    """Print a configuration as YAML (the defaults, or a file after validation)."""
    with errors():
        from sonarslam.pipeline.config import dump_config
        typer.echo(dump_config(_load_config(config, None)), nl=False)


from .compare import compare_command  # noqa: E402  (the suite runner's command)

app.command("compare")(compare_command)
from .tune import tune_command  # noqa: E402  (ray.tune + Optuna, sonarslam[cluster])
app.command("tune")(tune_command)

from .robot import robot_app  # noqa: E402  (the robot server's client)

app.add_typer(robot_app, name="robot")
from .live import register as register_live  # noqa: E402  (sonarslam live)
register_live(app)


def main() -> None:
    """The ``sonarslam`` console script: ``app`` with the error rule also around what a command does
    after its library calls (printing its table, say), so that every bug ends with the same line."""
    try:
        app(prog_name="sonarslam")
    except SystemExit:
        raise
    except SonarslamError as e:      # pragma: no cover - the commands turn these into exit 2 themselves
        _exit(fail, e)
    except Exception as e:  # noqa: BLE001 - the rule: anything else is a bug
        _exit(bug, e)


def _exit(report, e: BaseException) -> None:
    try:
        report(e)
    except typer.Exit as x:
        sys.exit(x.exit_code)


if __name__ == "__main__":  # pragma: no cover
    main()
