"""The one base class of every bad-input error, and the wrapping of OS errors on the user's paths.

This module imports nothing of the package: every layer (gridmap, factors, pipeline, evaluation, the
command line) may import it. A ``SonarslamError`` means "the input is wrong" (a file, a config, an
argument): its message is one line that names the path or the field and the rule. Anything else that
escapes the library is a bug.
"""
from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Iterator


class SonarslamError(ValueError):
    """Bad input: the message names the file, field or option and the rule it breaks."""


class UserPathError(SonarslamError):
    """A path the user gave cannot be used: missing, not readable / writable, a folder or not a folder."""

    def __init__(self, message: str, path: str | os.PathLike[str] | None = None):
        super().__init__(message)
        self.path = None if path is None else Path(path)


class MissingExtraError(SonarslamError):
    """A feature was chosen whose optional dependencies are not installed; the message names the extra."""


def require_extra(module: str, extra: str, feature: str) -> None:
    """Raise :class:`MissingExtraError` unless ``module`` can be imported (checked without importing it)."""
    import importlib.util
    try:
        found = importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        found = False
    if not found:
        raise MissingExtraError(f"{feature} needs the optional package {module!r}, which is not installed: "
                                f"pip install 'sonarslam[{extra}]'")


# The OS errors that mean "this path of yours cannot be used", not "the machine is broken".
PATH_ERRORS = (FileNotFoundError, PermissionError, NotADirectoryError, IsADirectoryError, FileExistsError)


def path_error_text(e: OSError) -> str:
    """``reason`` of an OS error without Python's repr of the path (the caller names the path)."""
    if isinstance(e, FileNotFoundError):
        return "does not exist"
    if isinstance(e, PermissionError):
        return "permission denied"
    if isinstance(e, NotADirectoryError):
        return "a part of the path is a file, not a folder"
    if isinstance(e, IsADirectoryError):
        return "is a folder, not a file"
    if isinstance(e, FileExistsError):
        return "exists and is not a folder"
    return e.strerror or type(e).__name__


@contextlib.contextmanager
def user_path(path: str | os.PathLike[str], what: str) -> Iterator[None]:
    """Turn the OS errors of opening / creating ``path`` into a :class:`UserPathError` naming it.

    ``what`` says what the path is for ("log", "config", "output folder", ...). Other OS errors
    (a full disk, a broken device) pass through unchanged: they are not the user's input.
    """
    try:
        yield
    except PATH_ERRORS as e:
        bad = e.filename if e.filename is not None else path
        where = f" ({bad})" if str(bad) != str(path) else ""
        raise UserPathError(f"{what} {path}{where}: {path_error_text(e)}", path) from e


__all__ = ["PATH_ERRORS", "MissingExtraError", "SonarslamError", "UserPathError", "path_error_text",
           "require_extra", "user_path"]
