"""The typed configuration of a run: one pydantic model, YAML in and out.

Each section is defined by the part that uses it; this module only assembles them, loads and dumps.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import Field, ValidationError, model_validator

from sonarslam.gridmap.config import GridConfig, SonarModelConfig, StrictModel

from .backends import BACKENDS
from .backends.graph.config import GraphConfig
from .yaml_file import load_yaml_file
from .backends.thesis_config import ThesisConfig
from sonarslam.errors import SonarslamError


class ConfigError(SonarslamError):
    """An unreadable or invalid configuration; the message names the file and the key."""


class Config(StrictModel):
    backend: Literal[tuple(BACKENDS)] = "graph"      # the registered names (pipeline.backends.BACKENDS)
    grid: GridConfig = Field(default_factory=GridConfig)
    sonar_model: SonarModelConfig = Field(default_factory=SonarModelConfig)
    thesis: ThesisConfig = Field(default_factory=ThesisConfig)
    graph: GraphConfig = Field(default_factory=GraphConfig)

    @model_validator(mode="after")
    def _online_solver_and_kernel(self) -> "Config":
        # refused here, with the keys named, rather than by the ISAM2 session once the run has started
        if self.graph.solver.online and self.graph.loops.kernel == "gnc":
            raise ValueError("graph.loops.kernel gnc is a batch method: with graph.solver.online use cauchy")
        return self


def validation_message(e: ValidationError, source: str, key_word: str = "key ", limit: int = 3) -> str:
    """pydantic's errors as one line: ``SOURCE: key a.b: rule (got VALUE)``, the first ``limit`` of them."""
    parts = []
    for err in e.errors():
        loc = "".join(f"[{x}]" if isinstance(x, int) else f".{x}" for x in err["loc"]).lstrip(".")
        msg = {"extra_forbidden": "unknown key", "missing": "is required (missing)"}.get(err["type"], err["msg"])
        msg = msg.replace("Value error, ", "")
        inp = err.get("input")
        got = (f" (got {inp!r})" if "input" in err and err["type"] != "missing" and not isinstance(inp, (dict, list))
               else "")
        parts.append(f"{source}: {key_word}{loc or '(top level)'}: {msg}{got}")
    more = f"; and {len(parts) - limit} more" if len(parts) > limit else ""
    return "; ".join(parts[:limit]) + more


def _format_validation(e: ValidationError, source: str) -> str:
    return validation_message(e, source)


def config_from_dict(d: dict[str, Any] | None, source: str = "config") -> Config:
    try:
        return Config.model_validate(d or {})
    except ValidationError as e:
        raise ConfigError(_format_validation(e, source)) from None


def deep_merge(a: dict, b: dict) -> dict:
    """``a`` updated by ``b``, recursively where both hold a mapping under the same key; neither is changed."""
    out = dict(a)
    for k, v in b.items():
        out[k] = deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def apply_overrides(cfg: Config, overrides: dict[str, Any], source: str = "overrides") -> Config:
    """Deep-merge a nested dict of overrides (e.g. from a suite file) into a config, validated."""
    return config_from_dict(deep_merge(cfg.model_dump(), overrides), source)


def load_config(path: str | Path) -> Config:
    p = Path(path)
    d = load_yaml_file(p, "config file", ConfigError)
    if d is not None and not isinstance(d, dict):
        raise ConfigError(f"config file {p}: the top level must be a mapping, got {type(d).__name__}")
    return config_from_dict(d, str(p))


def dump_config(cfg: Config) -> str:
    return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)
