"""`import mrta`, the public API: docs/api.md's examples run as written, against a real router."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

from mrta.runtime.bus.config import free_port
from tests.conftest import CHEMLAB, ROOT

DOC = ROOT / "docs" / "api.md"


def _python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)


def test_docs_api_has_examples_and_names_every_public_name():
    import mrta

    assert len(_python_blocks()) >= 3
    text = DOC.read_text()
    for name in mrta.__all__:
        assert f"mrta.{name}" in text, f"docs/api.md does not mention mrta.{name}"


@pytest.mark.integration
def test_the_examples_of_docs_api_run(monkeypatch, capsys):
    from mrta.runtime import messages as m
    from mrta.runtime.bus.zenoh_bus import Router, ZenohBus

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    monkeypatch.chdir(ROOT)
    monkeypatch.setenv("MRTA_CONNECT", endpoint)
    monkeypatch.delenv("MRTA_CREDENTIALS", raising=False)
    heard: list[tuple[str, object]] = []
    # A sensor waits for its consumers' receipts (the monitor's for readings, the executor's
    # for disturbances): the examples run against a real monitor and simulator.
    with Router([endpoint]), ZenohBus.open([endpoint], timeout=10) as tap:
        decoder = m.Decoder()
        tap.subscribe("mrta/chemlab/**", lambda s: heard.append((s.key, decoder.decode(s.payload, s.key))))
        consumers = [
            subprocess.Popen(
                [sys.executable, "-m", "mrta.runtime", "process", kind, "--world", str(CHEMLAB)]
                + ["--connect", endpoint, "--id", kind],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            for kind in ("monitor", "sim")
        ]
        try:
            namespace: dict[str, object] = {}
            exec(compile("\n".join(_python_blocks()), str(DOC), "exec"), namespace)
            tap.flush()
        finally:
            for proc in consumers:
                proc.terminate()
            for proc in consumers:
                proc.wait(timeout=30)
    out = capsys.readouterr().out
    assert "F(p6 & F p1)" in out  # recycling alone covers p1 (the planner picks the supplier)
    assert os.environ["MRTA_CONNECT"] == endpoint
    # What the sensor and the robot said reached the site's bus.
    kinds = {(key, type(msg).__name__) for key, msg in heard}
    assert ("mrta/chemlab/resource/p1/sensor", "ResourceReading") in kinds  # the key names the sender
    assert ("mrta/chemlab/disturbance/p3/sensor", "Disturbance") in kinds
    reports = [msg for key, msg in heard if key == "mrta/chemlab/robot/r1/report"]
    assert any(r.heading == 0.0 and r.position == (1.0, 2.0) for r in reports)
    assert [r.status for r in reports if r.status in {"failed", "idle"}][-2:] == ["failed", "idle"]
