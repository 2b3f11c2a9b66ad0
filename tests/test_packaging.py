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
            # runtime/api is the top-level package itself (``import mrta``), not mrta.runtime.api.
            found.add("mrta" if (folder, parts) == ("runtime", ("api",)) else ".".join((package, *parts)))
    assert found - listed == set(), "add these to [tool.setuptools] packages"
    assert listed - found == set(), "these are listed but have no __init__.py"


def test_the_public_api_is_the_mrta_package_itself():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert config["tool"]["setuptools"]["package-dir"]["mrta"] == "runtime/api"
    import mrta

    assert mrta.__file__ == str(ROOT / "runtime" / "api" / "__init__.py")
    assert mrta.__version__ == config["project"]["version"]
    for name in mrta.__all__:
        assert getattr(mrta, name) is not None, name
        assert name.startswith("__") or getattr(mrta, name).__doc__, f"mrta.{name} has no docstring"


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
