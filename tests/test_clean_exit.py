"""Clean exits: every child, the router included, ends with ``mrta run`` or the launcher, even
when that is SIGKILLed; usage errors fail fast; failed launches end without interpreter noise."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import psutil
import pytest

from mrta.runtime.bench.faults import still_running

from .conftest import CHEMLAB, ROOT

MRTA = [sys.executable, "-m", "mrta.runtime"]
WORKERS = ("monitor", "infer", "allocate", "sim")


def start_parent(code: str) -> tuple[subprocess.Popen[str], int]:
    """A parent process running ``code``, which prints its child's pid; returns (parent, child pid)."""
    parent = subprocess.Popen([sys.executable, "-c", textwrap.dedent(code)], stdout=subprocess.PIPE, text=True)
    assert parent.stdout is not None
    line = parent.stdout.readline()
    assert line.strip().isdigit(), line
    return parent, int(line)


def gone_after_parent_killed(parent: subprocess.Popen[str], child_pid: int, timeout: float = 20.0) -> bool:
    child = psutil.Process(child_pid)
    assert child.is_running()
    parent.kill()
    parent.wait()
    if still_running([child], timeout):
        child.kill()
        return False
    return True


def test_a_launched_command_dies_with_its_sigkilled_launcher():
    # A plain command, not mrta: only the kernel's parent-death signal can stop it.
    parent, child = start_parent("""
        import io, sys, time
        from mrta.runtime.launcher import ProcessGroup
        from mrta.runtime.launchfile import ProcessSpec
        group = ProcessGroup(out=io.StringIO())
        c = group.add(ProcessSpec(id="sleeper", command=["x"]), [sys.executable, "-c", "import time; time.sleep(120)"])
        group.start()
        print(c.pid, flush=True)
        time.sleep(120)
    """)
    assert gone_after_parent_killed(parent, child)


def test_the_parent_watchdog_stops_a_child_without_the_kernel_signal():
    # The portable backup: parent-death signal disabled, the watchdog thread must notice alone.
    parent, child = start_parent(f"""
        import os, subprocess, sys, time
        code = (
            "from mrta.runtime import lifeline\\n"
            "lifeline.die_with_parent = lambda *a: True\\n"
            "lifeline.watch_parent()\\n"
            "import time; time.sleep(120)\\n"
        )
        env = {{**os.environ, "MRTA_PARENT_PID": str(os.getpid())}}
        c = subprocess.Popen([sys.executable, "-c", code], env=env, cwd={str(ROOT)!r})
        print(c.pid, flush=True)
        time.sleep(120)
    """)
    assert gone_after_parent_killed(parent, child)


def test_an_orphan_stuck_in_its_shutdown_is_ended_hard():
    # SIGTERM only sets a flag here, and a non-daemon thread never returns (a model call that
    # hangs): the orderly path cannot finish, so the watchdog's hard exit must.
    parent, child = start_parent(f"""
        import os, subprocess, sys, time
        code = (
            "import signal, threading, time\\n"
            "from mrta.runtime import lifeline\\n"
            "lifeline.die_with_parent = lambda *a: True\\n"
            "lifeline.HARD_EXIT_AFTER = 1.0\\n"
            "signal.signal(signal.SIGTERM, lambda *a: None)\\n"
            "threading.Thread(target=time.sleep, args=(120,)).start()\\n"
            "lifeline.watch_parent()\\n"
        )
        env = {{**os.environ, "MRTA_PARENT_PID": str(os.getpid())}}
        c = subprocess.Popen([sys.executable, "-c", code], env=env, cwd={str(ROOT)!r})
        print(c.pid, flush=True)
        time.sleep(120)
    """)
    assert gone_after_parent_killed(parent, child)


def test_an_orphan_whose_shutdown_hangs_in_finalisation_is_ended_by_the_kernel():
    # Only the kernel's SIGTERM, no watchdog thread: the process's own handler must arm the
    # hard exit, since the hang (an exit handler here, a bus closing in real life) comes
    # after the interpreter has stopped running daemon threads. The child prints its pid
    # itself, once its handlers are in place.
    parent, child = start_parent(f"""
        import os, subprocess, sys, time
        code = (
            "import atexit, os, sys, time, types\\n"
            "from mrta.runtime import lifeline\\n"
            "from mrta.runtime.process import install_signal_handlers\\n"
            "lifeline.HARD_EXIT_AFTER = 1.0\\n"
            "install_signal_handlers(types.SimpleNamespace(stop=lambda wake: sys.exit(0)))\\n"
            "atexit.register(time.sleep, 120)\\n"
            "lifeline.die_with_parent()\\n"
            "print(os.getpid(), flush=True)\\n"
            "time.sleep(120)\\n"
        )
        env = {{**os.environ, "MRTA_PARENT_PID": str(os.getpid())}}
        subprocess.Popen([sys.executable, "-c", code], env=env, cwd={str(ROOT)!r})
        time.sleep(120)
    """)
    assert gone_after_parent_killed(parent, child)


def _sigkill_mid_run(argv: list[str]) -> None:
    """Start ``argv``, wait until every worker is up, SIGKILL it, and check its whole tree ends."""
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    assert proc.stdout is not None
    up: set[str] = set()
    lines: list[str] = []

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            for kind in WORKERS:
                if f"mrta.{kind}: {kind} up (pid" in line:
                    up.add(kind)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    deadline = time.monotonic() + 90
    while up != set(WORKERS) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.1)
    assert up == set(WORKERS), "".join(lines[-30:])
    tree = psutil.Process(proc.pid).children(recursive=True)
    commands = [" ".join(p.cmdline()) for p in tree]
    assert any(" router " in f" {c} " for c in commands), commands
    assert len(tree) >= 2 + len(WORKERS), commands  # router, supervisor, workers
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    alive = still_running(tree, timeout=30)
    commands = [" ".join(p.cmdline()) for p in alive]
    for p in alive:
        p.kill()
    assert not alive, commands


@pytest.mark.integration
def test_sigkill_of_mrta_run_and_of_mrta_launch_leaves_no_process_behind(tmp_path):
    _sigkill_mid_run([*MRTA, "run", str(CHEMLAB), "--timeout", "300"])
    from mrta.runtime.launchfile import default_launch_path

    _sigkill_mid_run([*MRTA, "launch", str(default_launch_path()), "--world", str(CHEMLAB)])


@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.parametrize("attempt", range(3))
def test_sigkill_of_mrta_run_again_and_again(attempt):
    _sigkill_mid_run([*MRTA, "run", str(CHEMLAB), "--timeout", "300"])


def _launch(tmp_path: Path, text: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    path = tmp_path / "site.toml"
    path.write_text(textwrap.dedent(text))
    return subprocess.run(
        [*MRTA, "launch", str(path), "--world", str(CHEMLAB)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.mark.integration
def test_a_typo_in_a_process_args_fails_fast_with_one_clear_line(tmp_path):
    result = _launch(
        tmp_path,
        """
        [launch]
        router = "tcp/127.0.0.1:0"
        grace = 1.0
        [[process]]
        id = "monitor"
        kind = "monitor"
        [[process]]
        id = "infer"
        kind = "infer"
        args = ["--bakend", "symbolic"]
        max_restarts = 20
        backoff = 0.1
        """,
    )
    out = result.stdout + result.stderr
    assert result.returncode == 2, out
    assert "[launch] restarting" not in out, out  # no restart of a usage error, neither infer's nor the supervisor's
    clear = [line for line in out.splitlines() if "infer exited with 2 (a usage error)" in line]
    assert clear and "--bakend" in clear[-1], out
    assert "Traceback" not in out and "Fatal Python error" not in out, out


@pytest.mark.integration
def test_a_launch_failing_at_start_up_stops_its_starting_children_without_interpreter_noise(tmp_path):
    # One process fails at once while the others are still importing; the launcher stops them
    # then. A SIGINT landing in a child's start-up used to end in "Fatal Python error".
    text = f"""
        [launch]
        router = "tcp/127.0.0.1:0"
        supervised = false
        grace = 1.0
        [[process]]
        id = "bad"
        command = ["{sys.executable}", "-c", "raise SystemExit(1)"]
        restart = "never"
    """ + "".join(f'[[process]]\nid = "{kind}"\nkind = "{kind}"\n' for kind in ("monitor", "infer", "allocate"))
    for _ in range(3):
        result = _launch(tmp_path, text)
        out = result.stdout + result.stderr
        assert result.returncode == 1 and "giving up: bad failed" in out, out
        assert "Fatal Python error" not in out and "Traceback" not in out and "KeyboardInterrupt" not in out, out
