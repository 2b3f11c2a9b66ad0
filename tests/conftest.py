"""Shared fixtures: example worlds and a runner for the ``mrta`` CLI in-process."""

from __future__ import annotations

import io
import sys
from collections.abc import Callable
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
CHEMLAB = EXAMPLES / "chemlab" / "world.toml"
WAREHOUSE = EXAMPLES / "warehouse" / "world.toml"


@dataclass
class CliResult:
    code: int
    out: str
    err: str


@pytest.fixture
def cli() -> Callable[..., CliResult]:
    """Run ``mrta ARGS...`` in this process and capture exit code, stdout and stderr."""
    from mrta.runtime.cli import main

    def run(*args: str) -> CliResult:
        out, err = io.StringIO(), io.StringIO()
        with redirect_stdout(out), redirect_stderr(err):
            try:
                code = main(list(args))
            except SystemExit as exc:  # argparse usage errors
                code = int(exc.code or 0)
        return CliResult(code, out.getvalue(), err.getvalue())

    return run


@pytest.fixture
def chemlab():
    from mrta.core.loader import load_world

    return load_world(CHEMLAB)


@pytest.fixture
def python() -> str:
    return sys.executable
