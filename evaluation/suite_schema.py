"""Evaluation suites: which logs, which back-ends, which configuration. The file format, its validation
and the resolution of its paths; ``evaluation.suite`` runs a loaded suite.

A suite is a YAML file (or a built-in name: ``sim``, ``real``, the files in ``evaluation/suites/``)::

    name: my-suite                  # optional, default: the file's stem
    description: free text          # optional, shown in the report
    datasets_root: ../data          # optional, relative to this file (see "Paths" below)
    backends: [odometry, thesis, graph]    # registered back-end names (pipeline.backends.BACKENDS)
    config:                         # optional: overrides of pipeline.config.Config for every run
      grid: {cell_size_m: 0.05}
    backend_config:                 # optional: overrides per back-end, applied after ``config``
      graph: {graph: {...}}
    logs:
      - name: loop-a                # optional; default: "<scenario>-s<seed>" or the file name up to its first dot
        sim:                        # a simulated log (evaluation.sim.simulate) ...
          scenario: loop            #   one of evaluation.sim.SCENARIOS
          seed: 0                   #   or ``seeds: [0, 1, 2]``: one log per seed, named "<name>-s<seed>"
          duration_scale: 1.0       #   (0, 1]: drive that fraction of the path
          ring: pioneer-front8      #   optional ring preset or ring YAML (default: the scenario's)
          overrides: {speed_mps: 0.3}   # optional SimParams overrides
      - name: intel
        path: freiburg/intel/intel.orig.bag   # ... or a log file (any format pipeline.readers reads)
        ring: pioneer-front8        # optional: ring preset or ring YAML (a laser log -> virtual ring)
        format: null                # optional: reader name, if the file name does not tell it
        options: {}                 # optional: reader options (pipeline/formats/*), e.g. {flaser_angles: span}
        relations: freiburg/intel/intel.relations   # optional: Kuemmerle relation file
        backends: [odometry, graph] # optional: a subset of the suite's back-ends for this log
      (no per-log `config`: a setting fitted to one log would be judged on that log; settings go in the
      suite-wide `config` or `backend_config`)

The key ``backend`` is not allowed inside any ``config``: the suite sets it for each run.

Paths: a log ``path`` or ``relations`` that is absolute is used as is; one starting with ``./`` or ``../``
is relative to the suite file's folder; any other relative path is relative to the datasets root, which is
(first match) the ``datasets_root`` argument of ``load_suite`` (``--datasets``), the environment variable
``SONARSLAM_DATASETS``, the suite's ``datasets_root`` key, or the default of
``evaluation.datasets.default_datasets_root``. A ring YAML path is relative to the suite file's folder.
A log file that does not exist is skipped by the runner with a message, not an error; a malformed suite
raises ``SuiteError`` naming the file and the key before anything runs.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from pydantic import Field, ValidationError, model_validator

from sonarslam.errors import SonarslamError
from sonarslam.gridmap.config import StrictModel
from sonarslam.pipeline.backends import BACKENDS
from sonarslam.pipeline.config import Config, ConfigError, apply_overrides, deep_merge

from .datasets import default_datasets_root, env_datasets_root

SUITES_DIR = Path(__file__).resolve().parent / "suites"
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


class SuiteError(SonarslamError):
    """A suite file that cannot be used; the message names the file and the key."""


# --- schema --------------------------------------------------------------------------------------------
class _Strict(StrictModel):
    """Suite sections follow the config rules (gridmap.config.StrictModel): strict types, finite floats,
    no unknown keys."""


class _SimModel(_Strict):
    scenario: str
    seed: Optional[int] = Field(default=None, ge=0)
    seeds: Optional[list[int]] = Field(default=None, min_length=1)
    duration_scale: float = Field(1.0, gt=0.0)
    ring: Optional[str] = None
    overrides: dict[str, Any] = Field(default_factory=dict)


class _LogModel(_Strict):
    name: Optional[str] = None
    description: str = ""
    sim: Optional[_SimModel] = None
    path: Optional[str] = None
    ring: Optional[str] = None
    format: Optional[str] = None
    options: dict[str, Any] = Field(default_factory=dict)
    relations: Optional[str] = None
    backends: Optional[list[str]] = Field(default=None, min_length=1)

    @model_validator(mode="before")
    @classmethod
    def _no_per_log_settings(cls, data: Any) -> Any:
        # A setting fitted to one log is judged on that log only: the defaults (or the suite's `config`,
        # the same for every log) are what is measured.
        if isinstance(data, dict) and "config" in data:
            raise ValueError("per-log `config` is not allowed: a log names its file, ring, reader options and "
                             "ground truth; settings go in the suite's `config` (the same for every log)")
        return data


class _SuiteModel(_Strict):
    name: Optional[str] = None
    description: str = ""
    datasets_root: Optional[str] = None
    backends: list[str] = Field(min_length=1)
    config: dict[str, Any] = Field(default_factory=dict)
    backend_config: dict[str, dict[str, Any]] = Field(default_factory=dict)
    logs: list[_LogModel] = Field(min_length=1)


def _loc(loc: tuple) -> str:
    out = ""
    for x in loc:
        out += f"[{x}]" if isinstance(x, int) else (f".{x}" if out else str(x))
    return out


# --- resolved suite ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SimSource:
    scenario: str
    seed: int
    duration_scale: float
    ring: Optional[str]
    overrides: dict[str, Any]


@dataclass(frozen=True)
class FileSource:
    path: Path              # resolved
    path_text: str          # as written in the suite
    ring: Optional[str]
    format: Optional[str]
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class LogSpec:
    name: str
    key: str                        # where it is in the suite file, e.g. "logs[3]"
    description: str
    source: SimSource | FileSource
    relations: Optional[Path]
    relations_text: Optional[str]
    backends: tuple[str, ...]

    @property
    def kind(self) -> str:
        return "sim" if isinstance(self.source, SimSource) else "file"

    def describe(self) -> str:
        s = self.source
        if isinstance(s, SimSource):
            extra = f", duration_scale {s.duration_scale:g}" if s.duration_scale != 1.0 else ""
            extra += f", ring {s.ring}" if s.ring else ""
            extra += f", overrides {s.overrides}" if s.overrides else ""
            return f"simulated {s.scenario}, seed {s.seed}{extra}"
        return s.path_text + (f" (ring {s.ring})" if s.ring else "")


@dataclass(frozen=True)
class Suite:
    name: str
    source: str                     # the file (or "built-in sim (path)")
    description: str
    base_dir: Path
    datasets_root: Path
    backends: tuple[str, ...]
    config: dict[str, Any]
    backend_config: dict[str, dict[str, Any]]
    logs: tuple[LogSpec, ...]

    def overrides_for(self, log: LogSpec, backend: str) -> dict[str, Any]:
        """The merged overrides of a run: suite config, then per back-end; backend last (the same for
        every log: a log has no settings of its own)."""
        return deep_merge(deep_merge(self.config, self.backend_config.get(backend, {})), {"backend": backend})

    def config_for(self, log: LogSpec, backend: str) -> Config:
        return apply_overrides(Config(), self.overrides_for(log, backend),
                               f"{self.source}: {log.key} with backend {backend}")


# --- loading -------------------------------------------------------------------------------------------
def builtin_suites() -> list[str]:
    """Names of the suites shipped in ``evaluation/suites/``."""
    return sorted(p.stem for p in SUITES_DIR.glob("*.yaml"))


def resolve_suite_path(name_or_path: str | Path) -> Path:
    """A built-in suite name or the path of a suite YAML file."""
    p = Path(name_or_path)
    if p.suffix.lower() in (".yaml", ".yml") or p.exists():
        if not p.exists():
            raise SuiteError(f"suite file {p} does not exist")
        return p
    builtin = SUITES_DIR / f"{name_or_path}.yaml"
    if builtin.exists():
        return builtin
    raise SuiteError(f"unknown suite {str(name_or_path)!r}: not a file, and the built-in suites are "
                     f"{', '.join(builtin_suites())}")


def load_suite(name_or_path: str | Path, datasets_root: Optional[str | Path] = None) -> Suite:
    """Read and validate a suite (file path or built-in name)."""
    p = resolve_suite_path(name_or_path)
    from sonarslam.pipeline.yaml_file import load_yaml_file
    d = load_yaml_file(p, "suite file", SuiteError)
    if not isinstance(d, dict):
        raise SuiteError(f"suite file {p}: the top level must be a mapping, got {type(d).__name__}")
    return suite_from_dict(d, str(p), p.resolve().parent, datasets_root, default_name=p.stem)


class _Checker:
    """What validating one suite needs at every step: where it came from (for messages), the folder that
    anchors ``./`` paths and the datasets root that anchors the other relative ones."""

    def __init__(self, source: str, base_dir: Path, root: Path) -> None:
        self.source, self.base_dir, self.root = source, base_dir, root

    def err(self, key: str, msg: str) -> SuiteError:
        return SuiteError(f"{self.source}: key {key}: {msg}")

    def resolve(self, text: str) -> Path:
        q = Path(text).expanduser()
        if q.is_absolute():
            return q
        if text.startswith("./") or text.startswith("../"):
            return (self.base_dir / q).resolve()
        return self.root / q

    def check_config(self, key: str, over: dict[str, Any]) -> None:
        if "backend" in over:
            raise self.err(f"{key}.backend", "the suite sets the back-end of each run; list it under backends")
        try:
            apply_overrides(Config(), over, f"{self.source}: {key}")
        except ConfigError as e:
            raise SuiteError(str(e)) from None

    def check_ring(self, key: str, ring: Optional[str]) -> Optional[str]:
        """The ring as the loader will be given it (a relative YAML path anchored at the suite's folder)."""
        if ring is None:
            return None
        from sonarslam.pipeline.rings import load_ring
        q = Path(ring)
        text = (str((self.base_dir / q).resolve()) if q.suffix.lower() in (".yaml", ".yml") and not q.is_absolute()
                else ring)
        try:
            load_ring(text)
        except ValueError as e:
            raise self.err(key, str(e)) from None
        return text


def _datasets_root(m: _SuiteModel, base_dir: Path, datasets_root: Optional[str | Path]) -> Path:
    """The argument, else $SONARSLAM_DATASETS, else the suite's own key, else the default."""
    if datasets_root is not None:
        return default_datasets_root(datasets_root)
    env = env_datasets_root()
    if env is not None:
        return env
    if m.datasets_root is not None:
        return (base_dir / m.datasets_root).resolve()
    return default_datasets_root()


def _check_backends(c: _Checker, m: _SuiteModel) -> None:
    known = sorted(BACKENDS)
    for k, b in enumerate(m.backends):
        if b not in BACKENDS:
            raise c.err(f"backends[{k}]", f"unknown back-end {b!r}: registered back-ends are {', '.join(known)}")
    if len(set(m.backends)) != len(m.backends):
        raise c.err("backends", f"a back-end is listed twice: {m.backends}")
    for b in m.backend_config:
        if b not in m.backends:
            raise c.err(f"backend_config.{b}", f"{b!r} is not one of the suite's back-ends {m.backends}")
    c.check_config("config", m.config)
    for b, over in m.backend_config.items():
        c.check_config(f"backend_config.{b}", over)


def _sim_sources(c: _Checker, key: str, lg: _LogModel) -> list[tuple[str, SimSource]]:
    """One (name, source) per seed of a simulated log."""
    from sonarslam.evaluation.sim import SCENARIOS, ScenarioError, sim_params
    s = lg.sim
    if lg.ring is not None or lg.format is not None or lg.options:
        raise c.err(key, "`ring`, `format` and `options` belong to file logs; a simulated log takes "
                         "sim.ring and sim.overrides")
    if s.scenario not in SCENARIOS:
        raise c.err(f"{key}.sim.scenario", f"unknown scenario {s.scenario!r}: known are {', '.join(SCENARIOS)}")
    if s.seed is not None and s.seeds is not None:
        raise c.err(f"{key}.sim", "give `seed` or `seeds`, not both")
    if not (math.isfinite(s.duration_scale) and 0.0 < s.duration_scale <= 1.0):
        raise c.err(f"{key}.sim.duration_scale", f"must be in (0, 1], got {s.duration_scale}")
    if s.seeds is not None and any(x < 0 for x in s.seeds):
        raise c.err(f"{key}.sim.seeds", f"seeds must be non-negative, got {s.seeds}")
    try:
        sim_params(s.scenario, **s.overrides)
    except (ScenarioError, TypeError) as e:
        raise c.err(f"{key}.sim.overrides", str(e)) from None
    ring = c.check_ring(f"{key}.sim.ring", s.ring)
    seeds = s.seeds if s.seeds is not None else [s.seed if s.seed is not None else 0]
    base = lg.name or s.scenario
    return [(f"{base}-s{seed}" if (s.seeds is not None or lg.name is None) else base,
             SimSource(s.scenario, int(seed), float(s.duration_scale), ring, dict(s.overrides)))
            for seed in seeds]


def _file_source(c: _Checker, key: str, lg: _LogModel) -> tuple[str, FileSource]:
    from sonarslam.pipeline.readers import READERS
    if lg.format is not None and lg.format not in READERS:
        raise c.err(f"{key}.format", f"unknown format {lg.format!r}: known formats are {', '.join(sorted(READERS))}")
    ring = c.check_ring(f"{key}.ring", lg.ring)
    name = lg.name or Path(lg.path).name.split(".")[0]
    return name, FileSource(c.resolve(lg.path), lg.path, ring, lg.format, dict(lg.options))


def _log_specs(c: _Checker, m: _SuiteModel, k: int, lg: _LogModel) -> list[LogSpec]:
    """The log(s) of ``logs[k]``: one, or one per seed of a simulated log."""
    key = f"logs[{k}]"
    backends = tuple(lg.backends) if lg.backends else tuple(m.backends)
    for n, b in enumerate(backends):
        if b not in m.backends:
            raise c.err(f"{key}.backends[{n}]", f"{b!r} is not one of the suite's back-ends {m.backends}")
    if (lg.sim is None) == (lg.path is None):
        raise c.err(key, "a log needs exactly one of `sim` (a simulated scenario) or `path` (a log file)")
    rel_path = c.resolve(lg.relations) if lg.relations else None
    specs = _sim_sources(c, key, lg) if lg.sim is not None else [_file_source(c, key, lg)]
    out = []
    for name, src in specs:
        if not _NAME_RE.match(name):
            raise c.err(f"{key}.name", f"log name {name!r} may only hold letters, digits, '.', '_', '-' "
                                       f"(it names files of the report)")
        out.append(LogSpec(name, key, lg.description, src, rel_path, lg.relations, backends))
    return out


def suite_from_dict(d: dict[str, Any], source: str, base_dir: Path,
                    datasets_root: Optional[str | Path] = None, default_name: str = "suite") -> Suite:
    """Validate a suite mapping; ``source`` names it in errors, ``base_dir`` anchors ``./`` paths."""
    try:
        m = _SuiteModel.model_validate(d)
    except ValidationError as e:
        raise SuiteError("; ".join(f"{source}: key {_loc(x['loc'])}: {x['msg']}" for x in e.errors())) from None
    c = _Checker(source, base_dir, _datasets_root(m, base_dir, datasets_root))
    _check_backends(c, m)
    logs = [spec for k, lg in enumerate(m.logs) for spec in _log_specs(c, m, k, lg)]
    seen: dict[str, str] = {}
    for lg in logs:
        if lg.name in seen:
            raise c.err(f"{lg.key}.name", f"log name {lg.name!r} is used twice (also by {seen[lg.name]})")
        seen[lg.name] = lg.key
    suite = Suite(m.name or default_name, source, m.description, base_dir, c.root, tuple(m.backends),
                  dict(m.config), {k: dict(v) for k, v in m.backend_config.items()}, tuple(logs))
    for lg in logs:          # every level was valid alone; the merged configs must be valid too
        for b in lg.backends:
            try:
                suite.config_for(lg, b)
            except ConfigError as e:
                raise SuiteError(str(e)) from None
    return suite
