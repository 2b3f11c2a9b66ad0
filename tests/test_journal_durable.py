"""Durable journals and an honest state folder (issue 20, item 2)."""

from __future__ import annotations

import errno
import logging
import os
import subprocess
import sys

import pytest

from mrta.runtime import messages as m
from mrta.runtime.bus import MemoryHub
from mrta.runtime.bus.base import Sample
from mrta.runtime.processes import journal as journal_module
from mrta.runtime.processes.journal import Journal, check_state_dir
from mrta.runtime.processes.monitor import MonitorJournal
from mrta.runtime.run import RunWatcher
from tests.conftest import CHEMLAB
from tests.test_processes import _until, build


def test_a_save_fsyncs_the_file_and_its_folder(tmp_path, monkeypatch):
    synced: list[str] = []
    real = os.fsync

    def fsync(fd: int) -> None:
        synced.append(os.readlink(f"/proc/self/fd/{fd}"))
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    j = Journal(tmp_path, "site", "monitor")
    j.touch()
    assert j.save(MonitorJournal(), force=True)
    folder = str(tmp_path / "site")
    assert synced[0].startswith(f"{folder}/monitor.journal.") and synced[1] == folder  # the data, then the rename


def _full(monkeypatch) -> None:
    def write(fd: int, data: bytes) -> int:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(journal_module.os, "write", write)


def test_a_failing_journal_logs_once_keeps_going_and_says_it_is_degraded(tmp_path, monkeypatch, caplog):
    j = Journal(tmp_path, "site", "monitor", min_interval=0.0)
    assert j.save(MonitorJournal(), force=True) and not j.degraded
    with monkeypatch.context() as patch:
        _full(patch)
        with caplog.at_level(logging.WARNING, logger="mrta.journal"):
            for _ in range(200):  # the handlers of a busy process, each one saving
                assert j.save(MonitorJournal(), force=True) is False  # never raised
        lines = [r for r in caplog.records if "not written" in r.getMessage()]
        assert len(lines) == 1 and "No space left on device" in lines[0].getMessage()
        assert j.failures == 200 and "No space left on device" in j.degraded
        assert not list((tmp_path / "site").glob("*.tmp"))  # no half-written file left behind
    assert j.save(MonitorJournal(), force=True) and not j.degraded and j.failures == 0  # the disk has room again


def test_a_degraded_process_says_so_in_its_heartbeat_and_in_the_run_progress_line(chemlab, tmp_path, monkeypatch):
    hub = MemoryHub()
    monitor = build("monitor", chemlab, hub, state_dir=tmp_path)
    _full(monkeypatch)
    monitor.journal.touch()
    monitor.on_tick(1e9)  # the tick's save fails; the tick goes on to its end
    assert monitor.degraded().startswith("journal not written (No space left on device")
    heard: list[Sample] = []
    monitor.bus.subscribe(monitor.keys.heartbeat(), heard.append)
    monitor._heartbeat(0.0)
    assert _until(lambda: heard)  # delivered on the bus's thread
    beat = m.Decoder().decode(heard[-1].payload)
    assert isinstance(beat, m.Heartbeat) and beat.degraded == monitor.degraded()
    watcher = RunWatcher(chemlab, monitor.bus)
    watcher._handle(heard[-1])
    assert "DEGRADED: monitor: journal not written" in watcher.progress()
    monitor.bus.close()


@pytest.mark.parametrize("how", ["a file", "no permission", "full"])
def test_an_unusable_state_folder_is_found_at_start(tmp_path, monkeypatch, how):
    folder = tmp_path / "state"
    if how == "a file":
        folder.write_text("")
    elif how == "no permission":
        if os.geteuid() == 0:
            pytest.skip("root may write anywhere")
        folder.mkdir(mode=0o500)
    else:
        _full(monkeypatch)
    with pytest.raises(OSError) as caught:
        check_state_dir(folder)
    assert caught.value.filename == str(folder) and "the state folder (MRTA_STATE_DIR) cannot be used" in str(
        caught.value
    )


def test_mrta_run_with_an_unusable_state_folder_says_so_in_one_line_and_exits_1(tmp_path):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    env = {**os.environ, "MRTA_STATE_DIR": str(blocker / "state")}
    done = subprocess.run(
        [sys.executable, "-m", "mrta.runtime", "run", str(CHEMLAB.parent), "--timeout", "20"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 1
    lines = (done.stdout + done.stderr).strip().splitlines()
    assert lines == [
        f"mrta: error: {blocker / 'state'}: the state folder (MRTA_STATE_DIR) cannot be used: Not a directory"
    ]
