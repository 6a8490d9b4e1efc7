"""Reading a YAML file with errors that name the file and the rule (config, ring, world and suite files)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from sonarslam.errors import PATH_ERRORS, path_error_text


def yaml_error_text(e: Exception) -> str:
    """PyYAML's multi-line excerpt folded into one line: ``line L, column C: problem (context)``."""
    import yaml
    if isinstance(e, yaml.MarkedYAMLError):
        mark = e.problem_mark or e.context_mark
        parts = [p for p in (e.problem, e.context) if p]
        what = "; ".join(" ".join(str(p).split()) for p in parts) or type(e).__name__
        if mark is not None:
            return f"line {mark.line + 1}, column {mark.column + 1}: {what}"
        return what
    return " ".join(str(e).split())


def load_yaml_text(text: str, source: str, what: str, error: type[Exception]) -> Any:
    """The parsed YAML of ``text``; ``error`` with one line naming ``source``, line and column if not YAML."""
    import yaml
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise error(f"{what} {source} is not valid YAML: {yaml_error_text(e)}") from None
    except (RecursionError, MemoryError, OverflowError) as e:
        raise error(f"{what} {source} is not valid YAML: {type(e).__name__} (nested or sized beyond reason)") from None


def load_yaml_file(path: str | Path, what: str, error: type[Exception]) -> Any:
    """The parsed YAML of ``path``; ``error(f"{what} {path} ...")`` if it is missing, not UTF-8 or not YAML."""
    p = Path(path)
    if not p.exists():
        raise error(f"{what} {p} does not exist")
    if p.is_dir():
        raise error(f"{what} {p} is a folder, not a file")
    try:
        text = p.read_bytes().decode("utf-8")
    except PATH_ERRORS as e:
        raise error(f"{what} {p}: {path_error_text(e)}") from None
    except UnicodeDecodeError as e:
        raise error(f"{what} {p} is not UTF-8 text: byte {e.start}: {e.reason}") from None
    return load_yaml_text(text, str(p), what, error)
