"""A third-party plugin package, installed with pip, found through its entry point."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys

import pytest

from tests.conftest import ROOT

pytestmark = [pytest.mark.integration, pytest.mark.slow]

HELLO = ROOT / "examples" / "plugin-hello"


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """pip-install the package into a private target folder (the shared venv is left alone)."""
    target = tmp_path_factory.mktemp("site")
    # Build from a copy: pip leaves build/ and *.egg-info beside the sources it builds.
    source = tmp_path_factory.mktemp("src") / "plugin-hello"
    shutil.copytree(HELLO, source, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--quiet",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            "--target",
            str(target),
            str(source),
        ],
        check=True,
        timeout=120,
        capture_output=True,
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(target), os.environ.get("PYTHONPATH", "")])}
    return env


def test_mrta_plugins_lists_the_entry_point_plugins(installed):
    out = subprocess.run(
        [sys.executable, "-m", "mrta.runtime", "plugins", "--json"],
        env=installed,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    rows = {(r["kind"], r["name"]): r["plugin"] for r in json.loads(out)}
    assert rows[("backend", "hello")] == "hello"
    assert rows[("allocator", "nearest-first")] == "hello"
    assert rows[("prompt_set", "hello")] == "hello"
    assert rows[("robot_type", "hello_bot")] == "hello"
    assert ("allocator", "ortools") in rows  # the built-ins are still there


def test_without_the_package_the_plugins_are_absent():
    out = subprocess.run(
        [sys.executable, "-m", "mrta.runtime", "plugins", "--json"],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    assert "nearest-first" not in {r["name"] for r in json.loads(out)}


def test_a_site_runs_with_the_plugin_backend_and_allocator(installed):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "mrta.runtime",
            "run",
            str(ROOT / "examples" / "chemlab"),
            "--until-verified",
            "--timeout",
            "60",
            "--backend",
            "hello",
            "--allocator",
            "nearest-first",
            "--speedup",
            "40",
        ],
        env=installed,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert "environment LTL verified" in proc.stdout
    # The plugin's own classes did the work, inside the processes that own each step
    # (its backend answers like `symbolic`, so the verdict alone would not show it).
    assert re.search(r"^\[infer\] INFO mrta_hello: hello backend proposes .+ for p\d", proc.stdout, re.M), proc.stdout[
        -3000:
    ]
    assert re.search(r"^\[allocate\] INFO mrta_hello: nearest-first allocates \d+ robot", proc.stdout, re.M), (
        proc.stdout[-3000:]
    )
