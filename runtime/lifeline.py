"""Children end with their parent: ``mrta run`` or ``mrta launch`` killed, even by SIGKILL.

A SIGKILLed launcher cannot stop anything, so each child watches its parent itself,
twice over:

* ``preexec`` (run in the child between fork and exec) asks Linux to send SIGTERM to
  the child when its parent dies (``prctl(PR_SET_PDEATHSIG)``); this works for any
  program, mrta's or a launch file's own ``command``. Linux ties it to the parent
  *thread* that started the child: the launcher and the supervisor start and restart
  children from their main thread only.
* ``watch_parent`` (called by the ``mrta`` entry point) is the portable backup: a
  daemon thread compares ``os.getppid()`` with ``MRTA_PARENT_PID`` (set by the
  launcher) twice a second, and when the parent is gone sends SIGTERM to its own
  process, so the ordinary shutdown runs (a supervisor stops its children in order);
  if that has not ended the process within ``HARD_EXIT_AFTER`` seconds, it exits hard.

The hard exit is the kernel's: an interval timer whose SIGALRM, with no handler, ends the
process. A Python timer thread is not enough, since once the interpreter finalises no
daemon thread runs again, and a shutdown can hang there (a bus closing towards a router
that died in the same instant). Every stop signal that finds the parent gone arms it too
(``hard_exit_if_orphaned``, from the processes' signal handlers): the kernel's SIGTERM
may start a shutdown that ends the interpreter before the watchdog thread wakes.

What a hard exit ends is a hang, so it first says where: ``faulthandler`` (C level, it
works while the interpreter is stuck or finalising) dumps every thread's stack to stderr
(the launcher's log, prefixed with the process) when SIGALRM comes, then hands the signal
back to the kernel's default action, which ends the process. The launcher that read that
stderr is usually the one that died, so half a second before, the same dump also goes to
``<temp dir>/mrta-hang-<pid>.txt`` (removed again when the process ends in order).

``preexec`` also starts mrta's own children with SIGINT ignored: Python then installs no
``KeyboardInterrupt`` handler at start-up, so a SIGINT that lands while a child is still
importing or already finalising cannot end in "Fatal Python error … KeyboardInterrupt".
Each mrta process installs its own SIGINT handler once it can stop cleanly (``serve``,
``mrta router``); until then the launcher's SIGTERM, ``grace`` seconds later, ends it.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import ctypes.util
import faulthandler
import logging
import os
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

PARENT_ENV = "MRTA_PARENT_PID"
PR_SET_PDEATHSIG = 1
POLL_PERIOD = 0.5
# Enough for a supervisor's orderly shutdown at the default grace (SIGINT, SIGTERM, SIGKILL
# 3 s apart). A longer grace may cut it short, but then its children are orphans that end
# by themselves. Short, since what it ends is a hang: CI saw a router and a monitor stuck
# closing the bus for over 15 s after their launcher was SIGKILLed.
HARD_EXIT_AFTER = 10.0

log = logging.getLogger("mrta.lifeline")


def _load_prctl() -> Callable[..., int] | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        prctl: Callable[..., int] = libc.prctl
    except (OSError, AttributeError):
        return None
    return prctl


# Looked up once, in the parent: the child between fork and exec must do as little as possible.
_PRCTL = _load_prctl()


def die_with_parent(sig: int = signal.SIGTERM) -> bool:
    """Ask the kernel for ``sig`` when our parent dies; False where that is not available."""
    if _PRCTL is None:
        return False
    return _PRCTL(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0


def preexec(ignore_sigint: bool) -> Callable[[], None]:
    """The ``preexec_fn`` for a child: die with the launcher; mrta's own start with SIGINT ignored."""

    def setup() -> None:
        die_with_parent(signal.SIGTERM)
        if ignore_sigint:
            signal.signal(signal.SIGINT, signal.SIG_IGN)

    return setup


def watch_parent() -> threading.Thread | None:
    """Stop this process when the launcher that started it is gone (see the module docstring)."""
    text = os.environ.get(PARENT_ENV, "")
    if not text.isdigit():
        return None
    parent = int(text)
    if os.getppid() != parent:
        if pid_alive(parent):
            return None  # started by a launcher's child (a command of its own), not by the launcher
        _terminate_self()  # the launcher died before we got here
        return None
    die_with_parent(signal.SIGTERM)
    thread = threading.Thread(target=_watch, args=(parent,), name="mrta-lifeline", daemon=True)
    thread.start()
    return thread


def _watch(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(POLL_PERIOD)
    log.warning("the process that started me (pid %d) is gone; stopping", parent)
    _terminate_self()


def _terminate_self() -> None:
    _hard_exit_later()  # first: the SIGTERM may start a shutdown that ends this thread
    os.kill(os.getpid(), signal.SIGTERM)  # a handler runs the orderly shutdown; without one we are gone


def _hard_exit_later() -> None:
    """SIGALRM in ``HARD_EXIT_AFTER`` s: the stuck threads dumped, then the kernel's default ends us."""
    with contextlib.suppress(Exception):  # stderr gone: the exit still comes
        # chain=True: after the dump the default action (terminate) runs, as with no handler.
        faulthandler.register(signal.SIGALRM, file=sys.stderr, all_threads=True, chain=True)
    _dump_to_file_later(HARD_EXIT_AFTER - 0.5)
    signal.setitimer(signal.ITIMER_REAL, HARD_EXIT_AFTER)


def hang_file(pid: int | None = None) -> Path:
    """Where a process's stacks go when its hard exit comes (the launcher that read its stderr is gone)."""
    return Path(tempfile.gettempdir()) / f"mrta-hang-{pid or os.getpid()}.txt"


def _dump_to_file_later(seconds: float) -> None:
    path = hang_file()
    try:
        stream = path.open("w")
    except OSError:
        return
    faulthandler.dump_traceback_later(max(0.1, seconds), repeat=False, file=stream, exit=False)

    def tidy() -> None:  # an orderly end: no hang to tell of
        faulthandler.cancel_dump_traceback_later()
        stream.close()
        with contextlib.suppress(OSError):
            if path.stat().st_size == 0:
                path.unlink()

    atexit.register(tidy)


def orphaned() -> bool:
    """Has the launcher that started us (``MRTA_PARENT_PID``) gone?"""
    text = os.environ.get(PARENT_ENV, "")
    return text.isdigit() and os.getppid() != int(text)


def hard_exit_if_orphaned() -> None:
    """For a stop signal's handler: when the launcher is gone, end hard if the shutdown hangs."""
    if orphaned():
        _hard_exit_later()


def pid_alive(pid: int) -> bool:
    """Is there a process ``pid`` (someone else's counts as alive)?"""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
