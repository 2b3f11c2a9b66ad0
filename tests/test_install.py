"""`pip install .` and `pip install -e .` both work from a fresh virtual environment."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from .conftest import ROOT

IGNORE = shutil.ignore_patterns(
    ".venv", ".git", "__pycache__", "*.egg-info", "build", ".pytest_cache", ".mypy_cache", ".ruff_cache", "runs"
)


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.parametrize("editable", [False, True], ids=["regular", "editable"])
def test_fresh_venv_install(tmp_path: Path, editable: bool):
    source = tmp_path / "src"
    shutil.copytree(ROOT, source, ignore=IGNORE)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    pip = [str(venv / "bin" / "python"), "-m", "pip", "install", "-q"]
    target = ["-e", str(source)] if editable else [str(source)]
    done = subprocess.run(pip + target, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    mrta = venv / "bin" / "mrta"
    check = subprocess.run(
        [str(mrta), "world", "check", str(source / "examples" / "chemlab")],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert check.returncode == 0, check.stderr
    assert "Instrument Room" in check.stdout
    # The three folders land as one namespace, and the editable install points at the source.
    where = subprocess.run(
        [
            str(venv / "bin" / "python"),
            "-c",
            # `import mrta` is the public API (runtime/api), its version from the package metadata.
            "import mrta, mrta.core, mrta.plugins, mrta.runtime; print(mrta.core.__file__); print(mrta.__version__);"
            "print(mrta.load_world, mrta.Robot, mrta.Sensor)",
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert where.returncode == 0, where.stderr
    assert (str(source) in where.stdout) == editable
    assert where.stdout.splitlines()[1] == "0.1.0"
