"""``mrta run --record --foxglove`` as a user runs it: a viewer gets the scene live, the file has schemas."""

from __future__ import annotations

import asyncio
import json
import re
import subprocess
import sys
import threading

import pytest

from tests.conftest import ROOT
from tests.foxglove_client import entities, read_mcap, subscribe

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_a_live_run_is_served_to_foxglove_and_recorded_with_schemas(tmp_path):
    path = tmp_path / "run.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mrta.runtime", "run", str(ROOT / "examples" / "chemlab"), "--until-verified"]
        + ["--timeout", "60", "--record", str(path), "--foxglove", "127.0.0.1:0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=tmp_path,
    )
    lines: list[str] = []
    url: list[str] = []
    announced = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if (found := re.search(r"Foxglove live view on (ws://\S+)", line)) and not url:
                url.append(found[1])
                announced.set()
        announced.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert announced.wait(60) and url, "".join(lines)[-3000:]

        def seen(got):
            shown = entities(got["/scene"])
            return {"floor", "region/p1", "robot/r1"} <= set(shown) and bool(got["/log"])

        channels, got = asyncio.run(subscribe(url[0], ["/scene", "/log"], seen, timeout=45))
        assert channels["/scene"]["schemaName"] == "foxglove.SceneUpdate"
        assert channels["/levels/p1"]["schemaEncoding"] == "jsonschema"
        assert any(log.name for log in got["/log"])
        assert proc.wait(timeout=90) == 0, "".join(lines)[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    reader.join(timeout=5)
    out = "".join(lines)
    assert "environment LTL verified" in out

    recorded = read_mcap(path)
    assert all(ch["schema_id"] != 0 for ch in recorded.values())
    assert recorded["/scene"]["schema"] == "foxglove.SceneUpdate" and recorded["/scene"]["messages"]
    assert recorded["/log"]["schema"] == "foxglove.Log" and len(recorded["/log"]["messages"]) > 10
    verification = recorded["/mrta/chemlab/verification/monitor"]
    assert verification["schema"] == "mrta.VerificationState"
    assert json.loads(verification["messages"][-1])["verified"] is True
    assert str(ROOT) not in path.read_bytes().decode("latin-1")  # no absolute path of the world
