"""The layers point one way: core <- pipeline <- evaluation <- command line.

Every .py file of the package (as pyproject.toml maps folders to packages) is parsed; each import of a
``sonarslam`` module (absolute or relative, at the top or inside a function) is resolved, and a module
may import only modules of its own layer or a lower one:

0. ``sonarslam.errors``: the error base class, imports nothing of the package;
1. core: ``sonarslam.gridmap``, ``sonarslam.factors`` (maths on arrays, the SE(2) helpers);
2. ``sonarslam.pipeline``: I/O, configuration, back-ends;
3. ``sonarslam.evaluation``: simulator, metrics, suites, reports;
4. ``sonarslam`` (the public API) and ``sonarslam.cli``: the only modules that know all of them.
"""
from __future__ import annotations

import ast
import tomllib
from pathlib import Path

from conftest import REPO

# Modules that still import upward, each with the change that removes it. An entry that no longer
# applies (the module is gone or imports downward only) fails the test: delete it then.
PENDING: dict[str, str] = {}

LAYERS = {"sonarslam.errors": 0, "sonarslam.gridmap": 1, "sonarslam.factors": 1, "sonarslam.pipeline": 2,
          "sonarslam.evaluation": 3, "sonarslam.cli": 4, "sonarslam": 4}


def layer(module: str) -> int:
    """The layer of a module: that of the longest package prefix in LAYERS."""
    best = max((p for p in LAYERS if module == p or module.startswith(p + ".")), key=len)
    return LAYERS[best]


def package_modules() -> dict[str, Path]:
    """module name -> file, for every .py file of every folder pyproject.toml maps to a package."""
    dirs = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    out: dict[str, Path] = {}
    for pkg, folder in dirs.items():
        for f in (REPO / folder).rglob("*.py"):
            rel = f.relative_to(REPO / folder).with_suffix("").parts
            name = ".".join([pkg, *rel])
            name = name.removesuffix(".__init__")
            if name.startswith(tuple(p + "." for p in dirs if p != pkg and p.startswith(pkg + "."))):
                continue          # a folder mapped to its own package is walked under that name
            out[name] = f
    return out


def imported_modules(module: str, source: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, absolute module name) of every sonarslam import in ``source`` (relative ones resolved)."""
    package = module if is_package else module.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            out.append((node.lineno, target))
            # ``from sonarslam import pipeline`` imports a submodule: judge it by the submodule's layer
            out += [(node.lineno, f"{target}.{a.name}") for a in node.names if f"{target}.{a.name}" in LAYERS]
    return [(n, m) for n, m in out if m == "sonarslam" or m.startswith("sonarslam.")]


def violations(module: str, source: str, is_package: bool = False) -> list[str]:
    mine = layer(module)
    return [f"{module}:{n} imports {m} (layer {layer(m)} > {mine})"
            for n, m in imported_modules(module, source, is_package) if layer(m) > mine]


def test_no_lower_layer_imports_a_higher_one():
    mods = package_modules()
    assert {"sonarslam", "sonarslam.cli.commands", "sonarslam.pipeline.run", "sonarslam.factors.se2",
            "sonarslam.evaluation.sim.world", "sonarslam.gridmap.fusion"} <= set(mods)
    bad, n_imports, pending_seen = [], 0, set()
    for name, f in sorted(mods.items()):
        src = f.read_text()
        n_imports += len(imported_modules(name, src, f.name == "__init__.py"))
        found = violations(name, src, f.name == "__init__.py")
        if found and name in PENDING:
            pending_seen.add(name)
            continue
        bad += found
    assert n_imports > 200          # the walk saw the package's own imports
    assert not bad, "\n".join(bad)
    stale = set(PENDING) - pending_seen
    assert not stale, f"no longer importing upward (or gone): delete {sorted(stale)} from PENDING"


def test_the_checker_finds_upward_imports():
    assert violations("sonarslam.pipeline.demo", "from sonarslam.evaluation.sim import simulate\n")
    assert violations("sonarslam.pipeline.backends.graph.x", "def f():\n    from ....evaluation import metrics\n")
    assert violations("sonarslam.evaluation.compare_cli", "from sonarslam.cli.commands import errors\n")
    assert violations("sonarslam.factors.se2", "from sonarslam import Recording\n")
    assert violations("sonarslam.gridmap", "from ..pipeline import recording\n", is_package=True)
    assert violations("sonarslam.errors", "import sonarslam.factors.se2\n")
    assert not violations("sonarslam.evaluation.metrics", "from sonarslam.factors.se2 import compose\n"
                                                           "from ..pipeline.recording import Recording\n")
    assert not violations("sonarslam.cli.commands", "from sonarslam.evaluation import sim\nfrom . import common\n")
