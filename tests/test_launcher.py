"""The process manager and launch files: prefixes, restart policies, shutdown escalation."""

from __future__ import annotations

import io
import os
import sys
import textwrap
import threading
import time

import pytest

from mrta.core.errors import InputError
from mrta.runtime.bench.faults import still_running
from mrta.runtime.launcher import Launcher, ProcessGroup, process_argv
from mrta.runtime.launchfile import ProcessSpec, load_launch_file


def py(code: str) -> list[str]:
    return [sys.executable, "-c", textwrap.dedent(code)]


def run_until(group: ProcessGroup, done, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while not done() and time.monotonic() < deadline:
        group.poll()
        time.sleep(0.02)


@pytest.fixture
def group():
    g = ProcessGroup(out=io.StringIO(), grace=0.5)
    try:
        yield g
    finally:
        g.stop()


def test_output_is_prefixed_with_the_process_id(group):
    group.add(ProcessSpec(id="hello", command=["x"], restart="never"), py("print('one'); print('two')"))
    group.start()
    run_until(group, lambda: group.finished)
    time.sleep(0.1)  # the pump thread flushes the last line
    lines = group.out.getvalue().splitlines()
    assert "[hello] one" in lines and "[hello] two" in lines
    assert group.children["hello"].state == "done"


def test_on_failure_restarts_up_to_max_then_gives_up(group):
    group.add(
        ProcessSpec(id="bad", command=["x"], restart="on-failure", max_restarts=2, backoff=0.01),
        py("import sys; sys.exit(3)"),
    )
    group.start()
    run_until(group, lambda: group.finished)
    child = group.children["bad"]
    assert child.exit_codes == [3, 3, 3] and child.restarts == 2
    assert child.state == "failed" and group.gave_up == ["bad"]


def test_on_failure_does_not_restart_a_clean_exit_but_always_does(group):
    group.add(ProcessSpec(id="clean", command=["x"], restart="on-failure", backoff=0.01), py("pass"))
    group.add(ProcessSpec(id="loop", command=["x"], restart="always", max_restarts=2, backoff=0.01), py("pass"))
    group.start()
    run_until(group, lambda: group.finished)
    assert group.children["clean"].exit_codes == [0]
    assert group.children["loop"].exit_codes == [0, 0, 0]
    assert group.gave_up == []


def test_never_means_never_and_optional_failures_do_not_fail_the_group(group):
    group.add(ProcessSpec(id="once", command=["x"], restart="never", required=False), py("raise SystemExit(1)"))
    group.start()
    run_until(group, lambda: group.finished)
    assert group.children["once"].exit_codes == [1]
    assert group.gave_up == []


def test_shutdown_escalates_sigint_sigterm_sigkill(group):
    stubborn = py("""
        import signal, time
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        print('ready', flush=True)
        time.sleep(60)
    """)
    polite = py("""
        import time
        print('ready', flush=True)
        try:
            time.sleep(60)
        except KeyboardInterrupt:
            raise SystemExit(0)
    """)
    group.add(ProcessSpec(id="stubborn", command=["x"]), stubborn)
    group.add(ProcessSpec(id="polite", command=["x"]), polite)
    group.start()
    deadline = time.monotonic() + 10
    while group.out.getvalue().count("ready") < 2 and time.monotonic() < deadline:
        time.sleep(0.02)
    group.stop()
    assert group.children["polite"].popen.returncode == 0  # stopped by SIGINT
    assert group.children["stubborn"].popen.returncode == -9  # only SIGKILL worked


def test_kill_counts_as_a_failure_and_restarts(group):
    group.add(
        ProcessSpec(id="hung", command=["x"], restart="on-failure", max_restarts=1, backoff=0.01),
        py("import time; time.sleep(60)"),
    )
    group.start()
    first = group.children["hung"].pid
    group.kill("hung", "test")
    run_until(group, lambda: group.children["hung"].restarts == 1 and group.children["hung"].running)
    assert group.children["hung"].pid != first


def test_launch_file_errors_name_the_problem(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(
        '[[process]]\nid = "a"\nkind = "monitor"\n[[process]]\nid = "a"\nkind = "infer"\n[launch]\nworld = "w.toml"\n'
    )
    with pytest.raises(InputError, match="used twice"):
        load_launch_file(bad)
    bad.write_text('[[process]]\nid = "a"\nkind = "nope"\n[launch]\nworld = "w"\n')
    with pytest.raises(InputError, match="unknown kind"):
        load_launch_file(bad)
    bad.write_text('[[process]]\nid = "a"\nkind = "sim"\ncommand = ["x"]\n[launch]\nworld = "w"\n')
    with pytest.raises(InputError, match="exactly one"):
        load_launch_file(bad)
    bad.write_text('[[process]]\nid = "a"\nkind = "sim"\nrestart = "sometimes"\n[launch]\nworld = "w"\n')
    with pytest.raises(InputError, match=r"process\[0\]\.restart: invalid enum value 'sometimes'"):
        load_launch_file(bad)
    bad.write_text('[[process]]\nid = "a"\nkind = "sim"\n')
    with pytest.raises(InputError, match="world"):
        load_launch_file(bad)


def test_process_argv_fills_placeholders_and_builds_mrta_commands():
    spec = ProcessSpec(id="sensor", command=["my-sensor", "--to", "{connect}"], args=["--world", "{world}"])
    assert process_argv(spec, "w.toml", "tcp/127.0.0.1:1") == [
        "my-sensor",
        "--to",
        "tcp/127.0.0.1:1",
        "--world",
        "w.toml",
    ]
    spec = ProcessSpec(id="m2", kind="monitor", args=["--period", "2"])
    argv = process_argv(spec, "w.toml", "tcp/127.0.0.1:1")
    assert (
        argv[-9:]
        == ["process", "monitor", "--world", "w.toml", "--connect", "tcp/127.0.0.1:1", "--id", "m2", "--period", "2"][
            -9:
        ]
    )


def test_packaged_default_launch_file_is_valid(chemlab):
    from mrta.runtime.launchfile import default_launch_path

    launch = load_launch_file(default_launch_path(), world=chemlab.source)
    assert {p.kind for p in launch.process} == {"monitor", "infer", "allocate", "sim"}
    assert launch.launch.supervised and launch.launch.router.startswith("tcp/127.0.0.1:")


@pytest.mark.integration
def test_launcher_starts_a_router_and_a_command_and_stops_them(tmp_path):
    # The command connects to the launcher's router and exits 0 once linked: proof the router is up.
    client = tmp_path / "client.py"
    client.write_text(
        textwrap.dedent("""
        import sys
        from mrta.runtime.bus.zenoh_bus import ZenohBus
        bus = ZenohBus.open([sys.argv[1]], timeout=10)
        print("linked", flush=True)
        bus.close()
    """)
    )
    launch_file = tmp_path / "site.toml"
    launch_file.write_text(
        textwrap.dedent(f"""
        [launch]
        router = "tcp/127.0.0.1:0"
        grace = 1.0
        [[process]]
        id = "client"
        command = ["{sys.executable}", "{client}", "{{connect}}"]
        restart = "never"
    """)
    )
    out = io.StringIO()
    launcher = Launcher(load_launch_file(launch_file), launch_file, out=out)
    code = launcher.run(threading.Event())
    assert code == 0
    assert "[client] linked" in out.getvalue()
    assert launcher.router is not None and not launcher.router.running


def test_a_usage_error_is_not_restarted_and_its_line_is_kept(group):
    group.add(
        ProcessSpec(id="typo", command=["x"], restart="on-failure", max_restarts=5, backoff=0.01),
        py("import sys; print('noise'); print('my-tool: error: unrecognized arguments: --bakend'); sys.exit(2)"),
    )
    group.start()
    run_until(group, lambda: group.finished)
    child = group.children["typo"]
    assert child.exit_codes == [2] and child.restarts == 0 and child.state == "failed"
    assert child.usage_error == "my-tool: error: unrecognized arguments: --bakend"
    assert group.gave_up == ["typo"] and group.gave_up_code == 2
    assert "typo exited with 2 (a usage error), not restarting it: my-tool: error:" in group.out.getvalue()


def test_a_late_exit_2_of_a_plain_command_is_restarted_as_any_failure(group, monkeypatch):
    import mrta.runtime.launcher as launcher

    monkeypatch.setattr(launcher, "USAGE_WINDOW", 0.0)  # as if it had run for a long time
    group.add(
        ProcessSpec(id="late", command=["x"], restart="on-failure", max_restarts=1, backoff=0.01),
        py("import sys; sys.exit(2)"),
    )
    group.start()
    run_until(group, lambda: group.finished)
    assert group.children["late"].exit_codes == [2, 2] and group.gave_up_code == 1


def test_shutdown_reaches_what_a_child_started_itself(group):
    import psutil

    group.add(
        ProcessSpec(id="shell", command=["x"]),
        py("""
            import subprocess, sys, time
            g = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
            print('grandchild', g.pid, flush=True)
            time.sleep(60)
        """),
    )
    group.start()
    deadline = time.monotonic() + 20
    while "grandchild" not in group.out.getvalue() and time.monotonic() < deadline:
        time.sleep(0.02)
    grandchild = psutil.Process(int(group.out.getvalue().split("grandchild")[1].split()[0]))
    group.stop()
    if still_running([grandchild], timeout=10):
        grandchild.kill()
        raise AssertionError("the grandchild outlived the shutdown")


def test_directories_of_killed_runs_are_swept_and_live_ones_kept(tmp_path):
    import subprocess

    from mrta.runtime import scratch

    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead = int(gone.stdout)
    left = [tmp_path / f"mrta-credentials-pid{dead}-abc", tmp_path / f"mrta-state-my-lab-pid{dead}-xyz"]
    kept = [tmp_path / f"mrta-state-pid{os.getpid()}-live", tmp_path / "mrta-state-unrelated", tmp_path / "other"]
    for d in left + kept:
        d.mkdir()
        (d / "run.json5").write_text("{}")
    assert sorted(scratch.sweep(tmp_path)) == sorted(left)
    assert [d.exists() for d in left] == [False, False] and all(d.exists() for d in kept)
    made = scratch.make("mrta-state")
    try:
        assert f"-pid{os.getpid()}-" in made.name and oct(made.stat().st_mode & 0o777) == "0o700"
    finally:
        made.rmdir()
