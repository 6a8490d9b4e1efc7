"""The search space of ``sonarslam tune``: nested config keys with a range or a list of choices.

A space file is a YAML mapping from a dotted key of ``pipeline.config.Config`` to one distribution::

    graph.loops.min_inlier_fraction: {uniform: [0.4, 0.8]}     # float in [low, high]
    graph.odometry.xy_var_m2_per_m: {loguniform: [1e-4, 2e-3]} # float, uniform in log, 0 < low
    graph.lines.neighbours: {randint: [1, 5]}                  # integer in [low, high], both included
    graph.loops.kernel: {choice: [cauchy, gnc]}                # one of the listed values

``load_space`` / ``parse_space`` check every key against the Config model (an unknown key, a section
instead of a value, a range whose ends the model refuses or that is empty) and raise ``SpaceError`` with
one message naming the file, the key and the rule. ``DEFAULT_SPACE``: the graph back-end's main knobs,
used without ``--space``. ``Dimension.ray()`` gives the ray.tune sampler; ``overrides(params)`` turns
one trial's flat parameters into the nested overrides ``pipeline.config.apply_overrides`` takes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

from pydantic import BaseModel

from sonarslam.errors import SonarslamError
from sonarslam.pipeline.config import Config, ConfigError, apply_overrides

KINDS = ("uniform", "loguniform", "randint", "choice")


class SpaceError(SonarslamError):
    """A search space that cannot be used; the message names the file, the key and the rule."""


@dataclass(frozen=True)
class Dimension:
    key: str                        # dotted config key, e.g. "graph.loops.min_inlier_fraction"
    kind: str                       # one of KINDS
    values: tuple                   # (low, high) or the choices

    def ray(self):
        """The ray.tune sampler of this dimension (``randint``'s high is included, hence + 1)."""
        from ray import tune
        if self.kind == "uniform":
            return tune.uniform(*self.values)
        if self.kind == "loguniform":
            return tune.loguniform(*self.values)
        if self.kind == "randint":
            return tune.randint(self.values[0], self.values[1] + 1)
        return tune.choice(list(self.values))

    def describe(self) -> str:
        return f"{self.key}: {self.kind} {list(self.values)}"


# The graph back-end's main knobs (pipeline/backends/graph/config.py) and ranges around their defaults.
DEFAULT_SPACE: dict[str, dict[str, list]] = {
    "graph.loops.min_inlier_fraction": {"uniform": [0.4, 0.8]},        # default 0.6
    "graph.loops.search_radius_m": {"uniform": [2.0, 6.0]},            # default 4.0
    "graph.loops.kernel_scale": {"loguniform": [0.3, 3.0]},            # default 1.0
    "graph.submaps.max_distance_m": {"uniform": [1.5, 4.0]},           # default 2.5
    "graph.submaps.free_weight": {"uniform": [0.1, 0.5]},              # default 0.25
    "graph.odometry.xy_var_m2_per_m": {"loguniform": [1e-4, 2e-3]},    # default 4e-4
    "graph.matching.field_sigma_m": {"uniform": [0.03, 0.1]},          # default 0.05
    "graph.lines.enabled": {"choice": [True, False]},                  # default True
}


def _field(key: str, source: str):
    """The pydantic field a dotted key names; a section or an unknown name is an error."""
    model: type[BaseModel] = Config
    parts = key.split(".")
    for n, name in enumerate(parts):
        fields = model.model_fields
        if name not in fields:
            where = ".".join(parts[:n]) or "the top level"
            raise SpaceError(f"{source}: key {key}: unknown key {name!r} in {where}; known there: "
                             f"{', '.join(sorted(fields))}")
        ann = fields[name].annotation
        if n < len(parts) - 1:
            if not (isinstance(ann, type) and issubclass(ann, BaseModel)):
                raise SpaceError(f"{source}: key {key}: {'.'.join(parts[:n + 1])} is a value, not a section")
            model = ann
        elif isinstance(ann, type) and issubclass(ann, BaseModel):
            raise SpaceError(f"{source}: key {key}: is a section; name one of its values "
                             f"({', '.join(sorted(ann.model_fields))})")
    return fields[parts[-1]]


def _nested(key: str, value: Any) -> dict[str, Any]:
    out: Any = value
    for name in reversed(key.split(".")):
        out = {name: out}
    return out


def _check_value(key: str, value: Any, source: str, what: str) -> None:
    try:
        apply_overrides(Config(), _nested(key, value), source)
    except ConfigError as e:
        rule = str(e).replace(f"{source}: key {key}: ", "")
        raise SpaceError(f"{source}: key {key}: {what} {value!r} is refused by the config: {rule}") from None


def _dimension(key: str, spec: Any, source: str) -> Dimension:
    if key == "backend":
        raise SpaceError(f"{source}: key backend: the back-end is chosen with --backend, not searched")
    _field(key, source)
    if not isinstance(spec, dict) or len(spec) != 1 or next(iter(spec)) not in KINDS:
        raise SpaceError(f"{source}: key {key}: needs one of {{{': ..., '.join(KINDS)}: ...}}, got {spec!r}")
    kind, vals = next(iter(spec.items()))
    if not isinstance(vals, list) or not vals:
        raise SpaceError(f"{source}: key {key}: {kind} needs a list, got {vals!r}")
    if kind == "choice":
        for v in vals:
            _check_value(key, v, source, "choice")
        if len(set(map(repr, vals))) != len(vals):
            raise SpaceError(f"{source}: key {key}: a choice is listed twice: {vals}")
        return Dimension(key, kind, tuple(vals))
    if len(vals) != 2:
        raise SpaceError(f"{source}: key {key}: {kind} needs [low, high], got {vals!r}")
    lo, hi = vals
    num = (int,) if kind == "randint" else (int, float)
    if any(isinstance(v, bool) or not isinstance(v, num) for v in vals):
        raise SpaceError(f"{source}: key {key}: {kind} needs {'integers' if kind == 'randint' else 'numbers'}, "
                         f"got {vals!r}")
    if not all(math.isfinite(v) for v in vals) or not lo < hi:
        raise SpaceError(f"{source}: key {key}: {kind} needs finite low < high, got [{lo}, {hi}]")
    if kind == "loguniform" and lo <= 0:
        raise SpaceError(f"{source}: key {key}: loguniform needs 0 < low, got [{lo}, {hi}]")
    for v, end in ((lo, "low"), (hi, "high")):
        _check_value(key, v if kind == "randint" else float(v), source, f"the {end} end")
    return Dimension(key, kind, (lo, hi) if kind == "randint" else (float(lo), float(hi)))


def parse_space(d: Any, source: str = "space") -> list[Dimension]:
    """Validate a space mapping (dotted key -> distribution); raises ``SpaceError``."""
    if not isinstance(d, dict) or not d:
        raise SpaceError(f"{source}: a space is a non-empty mapping of config keys to distributions, got {d!r}")
    return [_dimension(str(k), v, source) for k, v in d.items()]


def load_space(path: Optional[str | Path]) -> list[Dimension]:
    """The space of a YAML file, or ``DEFAULT_SPACE`` for ``None``."""
    if path is None:
        return parse_space(DEFAULT_SPACE, "built-in space")
    from sonarslam.pipeline.yaml_file import load_yaml_file
    p = Path(path)
    return parse_space(load_yaml_file(p, "space file", SpaceError), str(p))


def overrides(params: dict[str, Any]) -> dict[str, Any]:
    """Flat ``{dotted key: value}`` -> nested overrides (``pipeline.config.apply_overrides``)."""
    from sonarslam.pipeline.config import deep_merge
    out: dict[str, Any] = {}
    for k, v in params.items():
        out = deep_merge(out, _nested(k, v))
    return out
