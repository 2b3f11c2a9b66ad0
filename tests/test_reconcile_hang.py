"""The close hang (issue 20, item 7): when the kernel's hard exit fires, the stuck threads are dumped first."""

from __future__ import annotations

import signal
import subprocess
import sys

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
    done = subprocess.run([sys.executable, "-c", HANGS], capture_output=True, text=True, timeout=60)
    assert done.returncode == -signal.SIGALRM  # the kernel's default action, as before
    assert "closing_the_bus_forever" in done.stderr and "most recent call first" in done.stderr
