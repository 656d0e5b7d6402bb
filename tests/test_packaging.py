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
