"""The installed package is the tree: every package folder is listed in pyproject.toml (a
folder missing there imports from a checkout but not from an installed wheel)."""

from __future__ import annotations

import tomllib

import pytest
from conftest import ROOT


@pytest.mark.skip_in_parallel
def test_every_package_folder_is_installed():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    where = {name: ROOT / folder for name, folder in config["package-dir"].items()}
    found = set()
    for name, folder in where.items():
        for init in folder.rglob("__init__.py"):
            if "__pycache__" in init.parts:
                continue
            rel = init.parent.relative_to(folder).parts
            found.add(".".join((name, *rel)))
    assert found - listed == set(), f"package folders not in pyproject.toml: {found - listed}"


LAYERS = ("core", "laws", "signals", "model", "config", "embedded", "physics", "discretise",
          "solve", "stepping", "run", "apps")
"""The subpackages, each importing only from those before it (README "Architecture")."""


@pytest.mark.skip_in_parallel
def test_subpackages_import_only_from_earlier_ones():
    import ast

    package = ROOT / "muscle_fenics"
    folders = {p.parent.name for p in package.glob("*/__init__.py")}
    assert folders == set(LAYERS), folders ^ set(LAYERS)
    upward = []
    for path in package.glob("*/*.py"):
        here = LAYERS.index(path.parent.name)
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for name in names:
                parts = name.split(".")
                if parts[0] == "muscle_fenics" and len(parts) > 1 and parts[1] in LAYERS \
                        and LAYERS.index(parts[1]) > here:
                    upward.append(f"{path.relative_to(ROOT)} imports {name}")
    assert upward == [], upward
