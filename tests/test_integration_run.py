"""``mrta run`` as a user runs it: one command, its own router, a summary at the end."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.conftest import ROOT

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_run_until_verified_prints_a_summary():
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
        ],
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    out = proc.stdout
    assert "environment LTL verified for 2 suffix cycles" in out
    assert "final readings:" in out and "[monitor]" in out and "[router]" in out
    for region in ("p1", "p2", "p3", "p4", "p5"):
        assert f" {region} " in out.split("[run] summary", 1)[1]


def test_run_timeout_exits_1_and_says_what_is_broken():
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "mrta.runtime",
            "run",
            str(ROOT / "examples" / "chemlab"),
            "--until-verified",
            "--timeout",
            "0.1",
            "--speedup",
            "0.01",
        ],
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert proc.returncode == 1, proc.stdout[-3000:]
    assert "timed out" in proc.stdout and "still broken" in proc.stdout


def test_run_rejects_a_missing_world_with_exit_2():
    proc = subprocess.run(
        [sys.executable, "-m", "mrta.runtime", "run", "no/such/site"], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2 and "no such site file" in proc.stderr
