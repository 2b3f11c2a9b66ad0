"""The close hang (issue 20, item 7): when the kernel's hard exit fires, the stuck threads are dumped first."""

from __future__ import annotations

import signal
import subprocess
import sys

from mrta.runtime import lifeline

HANGS = """
import threading
from mrta.runtime import lifeline
lifeline.HARD_EXIT_AFTER = 0.5

def closing_the_bus_forever():
    threading.Event().wait()

stuck = threading.Thread(target=closing_the_bus_forever, name="bus-close")
stuck.start()
lifeline._hard_exit_later()
stuck.join()
"""


def test_the_hard_exit_dumps_the_stuck_threads_then_ends_the_process():
    child = subprocess.Popen([sys.executable, "-c", HANGS], stderr=subprocess.PIPE, text=True)
    _, err = child.communicate(timeout=60)
    assert child.returncode == -signal.SIGALRM  # the kernel's default action, as before
    assert "closing_the_bus_forever" in err and "most recent call first" in err
    # Also in a file: the launcher that read that stderr is usually the one that died.
    dumped = lifeline.hang_file(child.pid)
    try:
        assert "closing_the_bus_forever" in dumped.read_text()
    finally:
        dumped.unlink(missing_ok=True)


def test_an_orderly_end_leaves_no_hang_file():
    done = subprocess.run(
        [
            sys.executable,
            "-c",
            "import os; from mrta.runtime import lifeline; lifeline._hard_exit_later(); print(os.getpid())",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0 and not lifeline.hang_file(int(done.stdout)).exists()


REENTERED = """
import signal, sys
from mrta.core.loader import load_world
from mrta.runtime.bus import MemoryHub
from mrta.runtime.bus.memory import MemoryBus
from mrta.runtime.process import Process, install_signal_handlers

process = Process(load_world(sys.argv[1]), MemoryBus(MemoryHub()))
install_signal_handlers(process)
process._stopping._cond.acquire()  # the first stop signal's handler, interrupted inside Event.set
signal.getsignal(signal.SIGTERM)(signal.SIGTERM, None)  # the second stop signal
print("stopping" if process.stopping else "running", flush=True)
"""


def test_a_second_stop_signal_inside_the_first_handler_does_not_deadlock():
    """The close hang's cause, found by the dump above: a handler that takes a lock."""
    from tests.conftest import CHEMLAB

    try:
        done = subprocess.run(
            [sys.executable, "-c", REENTERED, str(CHEMLAB)], capture_output=True, text=True, timeout=30
        )
    except subprocess.TimeoutExpired:
        raise AssertionError("the signal handler deadlocked on the Event's lock") from None
    assert done.stdout.strip() == "stopping", done.stderr
