"""``sonarslam compare SUITE -o REPORT/``: run a suite of logs through back-ends and write the report.

``compare`` does the work (load the suite, run it, write the report: the evaluation layer's parts put
together); ``compare_command`` is the typer command. Only typer is imported at import time: the heavy
imports wait until the command runs (keeps `sonarslam --help` fast).
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Callable, List, Optional

import typer

from .common import console, errors, progress_bar

if TYPE_CHECKING:
    from sonarslam.evaluation.suite import SuiteResult
    from sonarslam.pipeline.backends.base import ProgressFn


def compare(suite: str, output: Path, backends: Optional[list[str]] = None, logs: Optional[list[str]] = None,
            datasets: Optional[Path] = None, progress: "Optional[ProgressFn]" = None,
            log: Optional[Callable[[str], None]] = None, isolate: Optional[bool] = None,
            ray: Optional[str] = None) -> "SuiteResult":
    """Load ``suite`` (a built-in name or a YAML path), run it, write OUTPUT/index.html, results.json/.csv.

    ``backends`` / ``logs`` select subsets by name; ``datasets`` overrides the datasets root; ``log``
    receives skip / failure messages as they happen; ``ray``: run on Ray (``"local"``: a runtime on this
    machine's cores; ``auto`` / ``ray://host:10001``: that cluster; evaluation.ray_runner). Raises
    ``SuiteError`` on a bad suite before running.
    """
    from sonarslam.evaluation.report import write_report
    from sonarslam.evaluation.suite import run_suite
    from sonarslam.evaluation.suite_schema import load_suite
    from sonarslam.evaluation.threads import pin_threads
    pin_threads()            # the same BLAS / OpenMP thread counts in both runners (evaluation.threads)
    s = load_suite(suite, datasets_root=datasets)
    if ray is not None:
        from sonarslam.evaluation.ray_runner import run_suite_ray
        result = run_suite_ray(s, backends=backends or None, logs=logs or None, progress=progress, log=log,
                               address=None if ray == "local" else ray)
    else:
        result = run_suite(s, backends=backends or None, logs=logs or None, progress=progress, log=log,
                           isolate=isolate)
    write_report(result, output)
    return result


def compare_command(
        suite: str = typer.Argument(..., help="Suite: a built-in name (sim, real) or a suite YAML file."),
        output: Path = typer.Option(..., "-o", "--output", help="Report folder (index.html, results.json/.csv)."),
        backend: Optional[List[str]] = typer.Option(None, "--backend", "-b",
                                                    help="Only this back-end (repeatable)."),
        log: Optional[List[str]] = typer.Option(None, "--log", help="Only this log of the suite (repeatable)."),
        datasets: Optional[Path] = typer.Option(None, "--datasets",
                                                help="Datasets root (default $SONARSLAM_DATASETS or ../shared/datasets)."),
        ray: bool = typer.Option(False, "--ray", help="Run each (log, back-end) as a Ray task, on a local Ray "
                                                      "runtime on this machine's cores (or --ray-address)."),
        ray_address: Optional[str] = typer.Option(
            None, "--ray-address", metavar="ADDRESS",
            help="With --ray (implied): an existing cluster, auto or ray://host:10001; every node must see the "
                 "logs at the same path.")):
    """Run back-ends over a suite of logs and write a report comparing them (REPORT/index.html)."""
    from rich.console import Console
    from rich.table import Table

    with errors():
        messages: list[str] = []

        def say(msg: str) -> None:
            messages.append(msg)
            console.print(msg, style="yellow", markup=False, highlight=False, soft_wrap=True)
        with progress_bar("compare") as progress:
            result = compare(suite, output, backend, log, datasets, progress, say,
                             ray=ray_address or ("local" if ray else None))
    table = Table(title=f"sonarslam compare: {result.suite.name}")
    table.add_column("log")
    table.add_column("backend")
    for col in ("ATE RMSE (m)", "relation error (m)", "map F1", "time (s)"):
        table.add_column(col, justify="right")

    def f(v, fmt):
        return "-" if v is None or v != v else fmt.format(v)
    for lg in result.logs:
        if lg.status != "ok":
            table.add_row(lg.spec.name, lg.status, "", "", "", "")
            continue
        for r in lg.runs:
            m = r.metrics
            if r.status != "ok":
                table.add_row(lg.spec.name, r.backend, "failed", "", "", "")
                continue
            table.add_row(lg.spec.name, r.backend, f(m.get("ate_rmse_m"), "{:.3f}"),
                          f(m.get("rel_trans_mean_m"), "{:.3f}"), f(m.get("map_f1"), "{:.3f}"),
                          f(m.get("time_total_s"), "{:.1f}"))
    Console().print(table)
    console.print(f"report: {output / 'index.html'} ({result.elapsed_s:.0f} s)")
    if result.n_failed:
        console.print(f"{result.n_failed} log(s)/run(s) failed; see the report", style="bold red")
        raise typer.Exit(code=1)
