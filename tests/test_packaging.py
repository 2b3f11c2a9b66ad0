"""Every Python package folder is listed in pyproject, so `pip install .` ships all of it."""

from __future__ import annotations

import tomllib

from .conftest import ROOT

TOPS = {"core": "mrta.core", "plugins": "mrta.plugins", "runtime": "mrta.runtime"}


def test_every_package_folder_is_listed_in_pyproject():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    listed = set(config["tool"]["setuptools"]["packages"])
    found = set()
    for folder, package in TOPS.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            parts = init.parent.relative_to(ROOT / folder).parts
            found.add(".".join((package, *parts)))
    assert found - listed == set(), "add these to [tool.setuptools] packages"
    assert listed - found == set(), "these are listed but have no __init__.py"


def test_pyproject_is_what_current_setuptools_accepts_without_warnings():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert isinstance(config["project"]["license"], str)  # SPDX expression; the table form is deprecated
    packages = set(config["tool"]["setuptools"]["packages"])
    data = config["tool"]["setuptools"]["package-data"]
    # A folder that ships data files is a listed package holding them, not a data dir of its parent.
    for package, patterns in data.items():
        assert package in packages, package
        assert all("/" not in p for p in patterns), (package, patterns)
    assert "mrta.runtime.launch" in packages
