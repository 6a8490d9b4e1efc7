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


def test_open3d_and_kiss_icp_are_the_icp_extra_only():
    """The ~1 GB of Open3D (and KISS-ICP) come only with ``sonarslam[icp]``, and only the ICP front-end
    module imports them (inside its functions, so that importing it costs nothing)."""
    import ast

    from test_layers import package_modules
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    core = " ".join(project["dependencies"]).lower()
    assert "open3d" not in core and "kiss-icp" not in core
    assert {d.split(">")[0] for d in project["optional-dependencies"]["icp"]} == {"open3d", "kiss-icp"}
    users = {}
    for name, f in package_modules().items():
        tree = ast.parse(f.read_text())
        for node in ast.walk(tree):
            mods = ([a.name for a in node.names] if isinstance(node, ast.Import)
                    else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            if any(m.split(".")[0] in ("open3d", "kiss_icp") for m in mods):
                users.setdefault(name, []).append(node)
    assert set(users) == {"sonarslam.factors.registration_icp"}
    top_level = {n.lineno for n in ast.parse((REPO / "factors" / "registration_icp.py").read_text()).body
                 if isinstance(n, (ast.Import, ast.ImportFrom))}
    assert top_level and not top_level & {n.lineno for n in users["sonarslam.factors.registration_icp"]}
