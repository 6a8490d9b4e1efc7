"""Reading a YAML file with errors that name the file and the rule (config, ring and world files)."""
from __future__ import annotations

from pathlib import Path
from typing import Any


def load_yaml_file(path: str | Path, what: str, error: type[Exception]) -> Any:
    """The parsed YAML of ``path``; ``error(f"{what} {path} ...")`` if it is missing, not UTF-8 or not YAML."""
    import yaml
    p = Path(path)
    if not p.exists():
        raise error(f"{what} {p} does not exist")
    try:
        return yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        raise error(f"{what} {p} is not valid YAML: {e}") from None
    except UnicodeDecodeError as e:
        raise error(f"{what} {p} is not UTF-8 text: {e}") from None
