"""Shared fixtures: example worlds and a runner for the ``mrta`` CLI in-process."""

from __future__ import annotations

import io
import sys
import time
from collections.abc import Callable
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import dataclass
from pathlib import Path

import psutil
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


def still_running(procs: list[psutil.Process], timeout: float) -> list[psutil.Process]:
    """The processes of ``procs`` still running after up to ``timeout`` s of waiting.

    A zombie has ended: it only waits for its parent to reap it. An orphan's parent is PID 1,
    and not every init reaps at once (psutil's wait counts a zombie as alive)."""

    def running(p: psutil.Process) -> bool:
        try:
            return p.is_running() and p.status() != psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return False

    deadline = time.monotonic() + timeout
    alive = [p for p in procs if running(p)]
    while alive and time.monotonic() < deadline:
        time.sleep(0.1)
        alive = [p for p in alive if running(p)]
    return alive
