"""What every ``sonarslam`` command shares: the error rule, the progress bar, the stderr console.

The error rule: a :class:`~sonarslam.errors.SonarslamError` is the user's input (a file, an option) and
becomes one red line and exit code 2; any other exception is a bug in sonarslam and becomes its
traceback on stderr, a line saying so, and exit code 1.
"""
from __future__ import annotations

import contextlib
import traceback
from typing import Iterator

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from sonarslam.errors import SonarslamError

console = Console(stderr=True)

# typer's own exits, aborts and usage errors keep their meaning (ClickException is click's, or the copy
# of click that newer typer vendors: found through BadParameter's bases so either works).
_TYPER_FLOW = (typer.Exit, typer.Abort, KeyboardInterrupt,
               *(c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException"))

EXIT_BAD_INPUT = 2
EXIT_BUG = 1
BUG_LINE = "this is a bug in sonarslam, please report it (with the traceback above and the command line)"


class CliError(SonarslamError):
    """A bad combination of command-line options."""


def fail(e: Exception) -> None:
    """The one red line for bad input, then exit 2."""
    console.print(f"error: {e}", style="bold red", markup=False, highlight=False, soft_wrap=True)
    raise typer.Exit(code=EXIT_BAD_INPUT)


def bug(e: BaseException) -> None:
    """An internal error: the traceback on stderr, the line that says it is a bug, then exit 1."""
    text = "".join(traceback.format_exception(type(e), e, e.__traceback__))
    console.print(text, markup=False, highlight=False, soft_wrap=True, end="")
    console.print(f"error: {type(e).__name__}: {e}", style="bold red", markup=False, highlight=False,
                  soft_wrap=True)
    console.print(BUG_LINE, style="bold red", markup=False, highlight=False, soft_wrap=True)
    raise typer.Exit(code=EXIT_BUG)


@contextlib.contextmanager
def errors() -> Iterator[None]:
    """Apply the error rule to the block (a command's body)."""
    try:
        yield
    except SonarslamError as e:
        fail(e)
    except _TYPER_FLOW:
        raise
    except Exception as e:  # noqa: BLE001 - the rule: anything that is not bad input is a bug
        bug(e)


@contextlib.contextmanager
def progress_bar(description: str) -> Iterator:
    """A rich progress bar on stderr (off when stderr is not a terminal); yields a ProgressFn(done, total, stage)."""
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=console, transient=True,
                  disable=not console.is_terminal) as bar:
        task = bar.add_task(description, total=None)

        def update(done: int, total: int, stage: str) -> None:
            bar.update(task, completed=done, total=total, description=f"{description}: {stage}")
        yield update
