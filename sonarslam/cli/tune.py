"""``sonarslam tune SUITE --space SPACE.yaml --trials N -o TUNED/``: the typer command.

The library call is ``evaluation.tune.run_tune``; ``sonarslam.cli.commands`` attaches the command.

Only typer is imported at import time (Ray and Optuna when the command runs: ``pip install 'sonarslam[cluster]'``).
"""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer


def tune_command(
        suite: str = typer.Argument(..., help="Suite: a built-in name (sim, real) or a suite YAML file."),
        output: Path = typer.Option(..., "-o", "--output", help="Folder for config.yaml, trials.csv/.json, report.html."),
        space: Optional[Path] = typer.Option(None, "--space", help="Search space YAML (dotted config keys -> "
                                             "{uniform|loguniform|randint: [low, high]} or {choice: [...]}); "
                                             "default: the graph back-end's main knobs."),
        trials: int = typer.Option(20, "--trials", min=1, help="Trials (each maps every scored log)."),
        backend: str = typer.Option("graph", "--backend", "-b", help="The back-end whose configuration is tuned."),
        seed: int = typer.Option(0, "--seed", help="Seed of the TPE sampler."),
        cv: Optional[str] = typer.Option(None, "--cv", help="leave-one-out: tune without each scenario / log "
                                                           "file and score it, next to the in-sample score."),
        ray_address: Optional[str] = typer.Option(None, "--ray", metavar="ADDRESS",
                                                  help="An existing Ray cluster (auto, ray://host:10001); "
                                                       "default: a local runtime on this machine's cores."),
        concurrent: Optional[int] = typer.Option(None, "--concurrent", min=1,
                                                 help="Trials at once (default: one per CPU; 1: a seed "
                                                      "repeats the same trials)."),
        log: Optional[List[str]] = typer.Option(None, "--log", help="Only this log of the suite (repeatable)."),
        objective: str = typer.Option("truth", "--objective",
                                      help="truth: error / odometry error (logs with ground truth or relations); "
                                           "self: the held-out readings' likelihood, no ground truth needed, "
                                           "every log that loads (Spearman rho with the true objective: 0.83 "
                                           "over 20 simulated trials, 0.45 over 20 on the Freiburg logs)."),
        datasets: Optional[Path] = typer.Option(None, "--datasets", help="Datasets root.")):
    """Tune configuration keys on a suite's logs (ray.tune + Optuna TPE) and write the best config."""
    from .common import console, errors as _errors, progress_bar as _progress

    with _errors():
        from sonarslam.evaluation.tune import run_tune

        def say(msg: str) -> None:
            console.print(msg, style="yellow", markup=False, highlight=False, soft_wrap=True)
        with _progress("tune") as progress:
            full, folds = run_tune(suite, output, space, trials, backend, seed, cv, ray_address, None, datasets,
                                   concurrent, progress, say, log or None, objective)
    b = full.best
    console.print(f"best of {len(full.trials)} trials: objective {b.objective:.4f}, held-out score "
                  f"{b.heldout_objective:.4f} (trial {b.number}; ranked by {objective})")
    for k, v in b.params.items():
        console.print(f"  {k}: {v}", markup=False)
    for f in folds or []:
        console.print(f"held out {f.group}: in-sample {f.in_sample_ratio:.4f}, held-out {f.held_out_ratio:.4f}")
    console.print(f"config: {output / 'config.yaml'}; report: {output / 'report.html'}")
