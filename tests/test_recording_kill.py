"""Recordings that survive a kill (issue 20, item 4): a SIGKILLed writer's file reads back."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

from mrta.runtime import messages as m
from mrta.runtime.recording import recorder as recording
from tests.conftest import CHEMLAB

WRITER = """
import sys, time
from mrta.core.loader import load_world
from mrta.runtime import messages as m
from mrta.runtime.recording import recorder as recording
recording.CHUNK_SECONDS = 0.3
writer = recording.RecordingWriter(sys.argv[1], site="chemlab", world=load_world(sys.argv[2]))
i = 0
while True:
    i += 1
    r = m.stamp(m.ResourceReading(region="p1", resource="water", amount=float(i), seq=i), "sim")
    writer.write("mrta/chemlab/resource/p1", m.encode(r))
    writer.log_line(f"[sim] INFO reading {i}")
    print(i, flush=True)
    time.sleep(0.005)
"""


def test_a_recording_whose_writer_is_sigkilled_reads_back_up_to_its_last_chunk(tmp_path, capsys):
    path = tmp_path / "killed.mcap"
    child = subprocess.Popen([sys.executable, "-c", WRITER, str(path), str(CHEMLAB)], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None
        started = None
        for line in child.stdout:  # noqa: B007  (the last one says how many) killed well after a few chunks were closed on time
            started = started or time.monotonic()
            if time.monotonic() - started > 1.5:
                break
        written = int(line)
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.kill()
        child.wait()
    assert recording.cut_short(path)
    assert recording.metadata(path)["site"] == "chemlab" and recording.recorded_world(path) is not None
    records = list(recording.read_recording(path))
    amounts = [m.Decoder().decode(r.payload).amount for r in records]
    assert 0 < len(amounts) <= written and amounts == [float(i) for i in range(1, len(amounts) + 1)]
    assert recording.count_messages(path) == len(records)
    note = recording.damage(path)
    assert "cut short" in note and "could not be read" in note
    # mrta report draws it and says what was lost.
    from mrta.runtime.cli.report import load_run

    log = load_run(path)
    assert log.site == "chemlab"
    assert "cut short" in capsys.readouterr().err
