"""Every Python folder of the package is listed in pyproject.toml, so a wheel (not only an editable
install) carries it: a folder missing there imports fine in development and is absent for users."""
import tomllib

from conftest import REPO

ROOTS = {"sonarslam": "sonarslam", "pipeline": "sonarslam.pipeline", "gridmap": "sonarslam.gridmap", "factors": "sonarslam.factors",
         "evaluation": "sonarslam.evaluation"}


def test_every_subpackage_is_listed():
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(cfg["packages"])
    found = set()
    for folder, pkg in ROOTS.items():
        assert cfg["package-dir"][pkg] == folder
        for init in (REPO / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(REPO / folder)
            found.add(".".join([pkg, *rel.parts]))
    assert found == listed, f"not listed: {sorted(found - listed)}; listed but absent: {sorted(listed - found)}"
