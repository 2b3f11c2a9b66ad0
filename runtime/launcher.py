"""Starting, watching, restarting and stopping a set of OS processes.

``ProcessGroup`` is the process manager both ``mrta launch`` and ``mrta supervise`` use:
it starts each child with ``subprocess`` (never fork: Zenoh sessions do not survive
it), prefixes every line a child prints with ``[id]``, applies the restart policy
(never / on-failure / always, ``max_restarts``, exponential ``backoff``) and shuts down
in order SIGINT → SIGTERM → SIGKILL, ``grace`` seconds apart, to each child's process
group (what a child started itself goes with it).

Usage errors fail fast: a child that exits with code 2 (mrta's exit code for bad input)
is not restarted — a typo in a process's ``args`` would fail the same way every time —
and the launch ends with one line naming the process and what it printed. A user's own
``command`` counts as having a usage error only if it exits 2 within ``USAGE_WINDOW``
seconds of starting.

Children die with the launcher even when it is SIGKILLed (``mrta.runtime.lifeline``).

``Launcher`` runs a launch file: the site router first (a loopback router on a free
port unless the file names an existing one), then either the supervisor, which manages
the listed processes and watches their liveliness (``supervised = true``), or the
processes directly.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from mrta.core.errors import BusError, InputError
from mrta.runtime import lifeline, scratch
from mrta.runtime.bus.base import BusUnavailable
from mrta.runtime.bus.config import free_port
from mrta.runtime.launchfile import LaunchFile, ProcessSpec
from mrta.runtime.processes.journal import check_state_dir
from mrta.runtime.security.credentials import (
    ENV_CREDENTIALS,
    ENV_CREDENTIALS_DIR,
    Credentials,
    credentials_for_child,
)

MAX_BACKOFF = 10.0
MRTA = [sys.executable, "-m", "mrta.runtime"]
# Exit code of a usage or input error (argparse's, and mrta's InputError).
USAGE_EXIT = 2
# A plain command exiting 2 this soon after its start is taken for a usage error.
USAGE_WINDOW = 10.0
USAGE_HEAD, USAGE_SAYS = "[launch] ", f"exited with {USAGE_EXIT} (a usage error), not restarting it: "


@dataclass
class Child:
    spec: ProcessSpec
    argv: list[str]
    env: dict[str, str]
    prefix: bool = True
    popen: subprocess.Popen[bytes] | None = None
    restarts: int = 0
    state: str = "pending"  # pending | running | backoff | done | failed | stopped
    next_start: float = 0.0
    started_at: float = 0.0
    exit_codes: list[int] = field(default_factory=list)
    # The last lines the child printed (this life), to explain why it stopped.
    tail: deque[str] = field(default_factory=lambda: deque(maxlen=20))
    usage_error: str = ""
    pump: threading.Thread | None = None

    @property
    def is_mrta(self) -> bool:
        """One of mrta's own processes (its exit codes follow mrta's conventions)."""
        return self.argv[: len(MRTA)] == MRTA

    @property
    def pid(self) -> int | None:
        return self.popen.pid if self.popen is not None else None

    @property
    def running(self) -> bool:
        return self.popen is not None and self.popen.poll() is None


class ProcessGroup:
    def __init__(self, out: IO[str] | None = None, grace: float = 3.0) -> None:
        self.children: dict[str, Child] = {}
        self.out = out if out is not None else sys.stdout
        self.grace = grace
        self._write_lock = threading.Lock()
        self._stopping = False
        self.out_closed = False  # our stdout is a pipe nobody reads any more (``| head``)
        self.on_event: Callable[[str, str], None] = lambda child_id, event: None
        self.credentials_dir: str | None = None  # else $MRTA_CREDENTIALS_DIR, if set

    def add(self, spec: ProcessSpec, argv: list[str], env: dict[str, str] | None = None, prefix: bool = True) -> Child:
        # MRTA_PARENT_PID: a child that outlives us (we were SIGKILLed) stops by itself.
        base = {**os.environ, "MRTA_PARENT_PID": str(os.getpid()), "PYTHONUNBUFFERED": "1"}
        base.pop("MRTA_LOG_PREFIX", None)  # ours, not the child's
        # Each child gets the path of its own credentials file (by its id), never a password.
        if self.credentials_dir:
            base[ENV_CREDENTIALS_DIR] = self.credentials_dir
        base.pop(ENV_CREDENTIALS, None)
        base.update(credentials_for_child(spec.id, base))
        child = Child(spec, argv, {**base, **(env or {}), **spec.env}, prefix)
        self.children[spec.id] = child
        return child

    # --- output -------------------------------------------------------------------
    def say(self, line: str) -> None:
        with self._write_lock:
            if self.out_closed:
                return
            try:
                self.out.write(line if line.endswith("\n") else line + "\n")
                self.out.flush()
            except BrokenPipeError:
                # Whoever read our output is gone; the launch goes on (or ends) quietly.
                self.out_closed = True

    def _pump(self, child: Child, stream: IO[bytes]) -> None:
        for raw in iter(stream.readline, b""):
            text = raw.decode("utf-8", "replace").rstrip("\n")
            child.tail.append(text)
            self.say(f"[{child.spec.id}] {text}" if child.prefix else text)
        stream.close()

    # --- starting and restarting ----------------------------------------------------
    def _start(self, child: Child, now: float) -> None:
        try:
            child.popen = subprocess.Popen(
                child.argv,
                env=child.env,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                # Own session: a terminal's Ctrl-C reaches the launcher only, which then
                # stops the children in order instead of all of them at once.
                start_new_session=True,
                # Dies with us, even when we are SIGKILLed; mrta's own start with SIGINT ignored.
                preexec_fn=lifeline.preexec(ignore_sigint=child.is_mrta),
            )
        except OSError as exc:
            raise InputError(f"cannot start {child.spec.id}: {' '.join(child.argv)}: {exc.strerror}") from None
        child.state, child.started_at = "running", now
        child.tail.clear()
        child.pump = threading.Thread(target=self._pump, args=(child, child.popen.stdout), daemon=True)
        child.pump.start()
        self.on_event(child.spec.id, "started")

    def start(self) -> None:
        now = time.monotonic()
        for child in self.children.values():
            if child.state == "pending":
                self._start(child, now)

    def poll(self) -> None:
        """Reap children that exited and (re)start the ones whose backoff is over."""
        now = time.monotonic()
        for child in self.children.values():
            if child.state == "running" and child.popen is not None and child.popen.poll() is not None:
                self._exited(child, child.popen.returncode, now)
            elif child.state == "backoff" and now >= child.next_start and not self._stopping:
                child.restarts += 1
                self.say(f"[launch] restarting {child.spec.id} ({child.restarts}/{child.spec.max_restarts})")
                self._start(child, now)

    def _exited(self, child: Child, code: int, now: float) -> None:
        child.exit_codes.append(code)
        failed = code != 0
        self.on_event(child.spec.id, f"exited {code}")
        policy = child.spec.restart
        if code == USAGE_EXIT and not self._stopping and (child.is_mrta or now - child.started_at < USAGE_WINDOW):
            self._pump_done(child)
            child.state, child.usage_error = "failed", _explain_exit(child)
            if child.usage_error.startswith(USAGE_HEAD):  # a supervisor passing on its child's
                self.say(f"[launch] {child.spec.id} exited with {USAGE_EXIT}: {child.usage_error[len(USAGE_HEAD) :]}")
            else:
                self.say(f"{USAGE_HEAD}{child.spec.id} {USAGE_SAYS}{child.usage_error}")
            return
        wants = policy == "always" or (policy == "on-failure" and failed)
        if self._stopping or not wants:
            child.state = "failed" if failed and not self._stopping else "done"
            if failed and not self._stopping:
                self.say(f"[launch] {child.spec.id} exited with {code} (restart = {policy})")
            return
        if child.restarts >= child.spec.max_restarts:
            child.state = "failed" if failed else "done"
            self.say(f"[launch] {child.spec.id} exited with {code}; gave up after {child.restarts} restarts")
            return
        delay = min(MAX_BACKOFF, child.spec.backoff * (2**child.restarts))
        child.state, child.next_start = "backoff", now + delay
        self.say(f"[launch] {child.spec.id} exited with {code}; restart in {delay:.2f} s")

    def kill(self, child_id: str, reason: str) -> None:
        """End a running child now (it is hung or lost its token); the restart policy decides what next."""
        child = self.children[child_id]
        if child.running and child.popen is not None:
            self.say(f"[launch] killing {child_id}: {reason}")
            _signal_group(child.popen, signal.SIGKILL)
            child.popen.wait()
            # A child we had to kill counts as failed whatever its exit code says.
            self._exited(child, child.popen.returncode or -signal.SIGKILL, time.monotonic())

    # --- summary ------------------------------------------------------------------------
    @property
    def gave_up(self) -> list[str]:
        """Required children that failed for good."""
        return [c.spec.id for c in self.children.values() if c.state == "failed" and c.spec.required]

    @property
    def gave_up_code(self) -> int:
        """The exit code for giving up: 2 when only usage errors are to blame, else 1."""
        failed = [self.children[i] for i in self.gave_up]
        return USAGE_EXIT if failed and all(c.usage_error for c in failed) else 1

    def _pump_done(self, child: Child, timeout: float = 1.0) -> None:
        # The child has exited; give its pump a moment to read the last lines it wrote.
        deadline = time.monotonic() + timeout
        while child.popen is not None and child.popen.stdout is not None and not child.popen.stdout.closed:
            if time.monotonic() > deadline:
                break
            time.sleep(0.01)

    @property
    def finished(self) -> bool:
        return all(c.state in {"done", "failed", "stopped"} for c in self.children.values())

    # --- shutdown -------------------------------------------------------------------------
    def stop(self, order: Sequence[str] | None = None) -> None:
        """SIGINT everyone, then SIGTERM the ones still running, then SIGKILL."""
        self._stopping = True
        children = [self.children[i] for i in order] if order else list(self.children.values())[::-1]
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            alive = [c for c in children if c.running]
            if not alive:
                break
            for c in alive:
                assert c.popen is not None
                _signal_group(c.popen, sig)
            deadline = time.monotonic() + (self.grace if sig != signal.SIGKILL else 5.0)
            while time.monotonic() < deadline and any(c.running for c in alive):
                time.sleep(0.02)
        for c in children:
            if c.popen is not None:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    c.popen.wait(timeout=1.0)
            if c.pump is not None:
                # Its last lines are out before we return: a pump still writing while the
                # interpreter shuts down could end in "Fatal Python error" on our stdout.
                c.pump.join(timeout=1.0)
            if c.state in {"running", "backoff", "pending"}:
                c.state = "stopped"


def _signal_group(popen: subprocess.Popen[bytes], sig: int) -> None:
    """Signal a child and whatever it started itself (``sh -c "a & b"``): its process group.

    Each child leads its own session and group (``start_new_session``); mrta's supervisor
    starts its workers in groups of their own, so it still stops them in order itself.
    """
    try:
        os.killpg(popen.pid, sig)
    except (ProcessLookupError, PermissionError):
        with contextlib.suppress(ProcessLookupError):
            popen.send_signal(sig)


def _explain_exit(child: Child) -> str:
    """The line that says why a child stopped: a usage error's own words, else its last line."""
    lines = [line.strip() for line in child.tail if line.strip()]
    for needle in (USAGE_SAYS, "error:"):
        hits = [line for line in lines if needle in line]
        if hits:
            return hits[-1]
    return lines[-1] if lines else "(it printed nothing)"


def process_argv(spec: ProcessSpec, world: str, connect: str) -> list[str]:
    """The command line of one launch-file entry, placeholders filled in."""
    site = ""
    if world and "{site}" in " ".join(spec.args + spec.command):
        from mrta.core.loader import load_world

        site = load_world(world).site.name
    values = {"world": world, "connect": connect, "site": site, "id": spec.id}
    args = [a.format(**values) for a in spec.args]
    if spec.command:
        return [c.format(**values) for c in spec.command] + args
    return [*MRTA, "process", spec.kind, "--world", world, "--connect", connect, "--id", spec.id, *args]


def wait_for_port(endpoint: str, timeout: float = 10.0, tries: int = 0) -> bool:
    """Wait until something accepts TCP connections at ``endpoint``; False when it never did.

    Only ``tcp/`` and ``tls/`` endpoints can be probed this way; others count as reachable.
    ``tries`` > 0 gives up after that many attempts, whatever the timeout.
    """
    proto, _, address = endpoint.partition("/")
    if proto not in {"tcp", "tls"}:
        return True
    host, _, port = address.split("?", 1)[0].split("#", 1)[0].rpartition(":")
    host = host.strip("[]")
    deadline = time.monotonic() + timeout
    attempt = 0
    while True:
        attempt += 1
        try:
            with socket.create_connection((host, int(port)), timeout=0.2):
                return True
        except OSError:
            pass
        if (tries and attempt >= tries) or time.monotonic() >= deadline:
            return False
        time.sleep(0.05)


class Launcher:
    """Run one launch file: router, then supervisor (or the processes), until stopped."""

    def __init__(self, launch: LaunchFile, launch_path: str | Path, out: IO[str] | None = None) -> None:
        self.launch = launch
        self.launch_path = str(launch_path)
        settings = launch.launch
        self.group = ProcessGroup(out=out, grace=settings.grace)
        self.router: Child | None = None
        self.credentials: Credentials | None = None
        # Where every life of this launch's processes keeps its journal (docs/recovery.md):
        # $MRTA_STATE_DIR if set (kept), else a directory of this launcher's own (removed at stop).
        self.state_dir = os.environ.get("MRTA_STATE_DIR") or ""
        self._own_state_dir = False
        if settings.connect:
            self.connect = settings.connect
        elif settings.router:
            # load_launch_file has checked the endpoint: <proto>/<host>:<port>.
            host, _, port = settings.router.rpartition(":")
            self.connect = f"{host}:{int(port) or free_port()}"
        else:
            raise InputError(f"{launch.source}: [launch] needs router or connect")

    def start(self) -> None:
        settings = self.launch.launch
        scratch.sweep()  # what runs killed before us left behind
        if not self.state_dir:
            self.state_dir, self._own_state_dir = str(scratch.make("mrta-state")), True
        else:
            check_state_dir(self.state_dir)  # $MRTA_STATE_DIR unusable: one line naming it, exit 1
        state = {"MRTA_STATE_DIR": self.state_dir}
        if settings.router and not settings.connect:
            if self.connect.startswith(("tcp/", "tls/")) and wait_for_port(self.connect, timeout=0.0, tries=1):
                raise BusError(
                    f"{self.connect} is in use by another program (an old router?): stop it, or give the "
                    'launch file another port (router = "tcp/127.0.0.1:0" picks a free one)'
                )
            # Our own router: per-run credentials and an ACL, so no other client can join.
            self.credentials = self._make_credentials()
            self.group.credentials_dir = str(self.credentials.folder)
            # Where a client of this run finds its identity, e.g. for `mrta publish`:
            # MRTA_CREDENTIALS=<folder>/sensor.json5. A path, not a secret.
            self.group.say(f"[launch] credentials in {self.credentials.folder} (one 0600 file per identity)")
            spec = ProcessSpec(id="router", command=["x"], restart="on-failure", max_restarts=3)
            argv = [*MRTA, "router", "--listen", self.connect, "--zenoh-config", str(self.credentials.router_config)]
            if settings.allow_remote:
                argv.append("--allow-remote")
            self.router = self.group.add(spec, argv)
            self.group.start()
            if not wait_for_port(self.connect, settings.connect_timeout):
                raise BusError(
                    f"the site router on {self.connect} did not come up within {settings.connect_timeout:g} s "
                    "(its own lines above say why)"
                )
        elif not wait_for_port(self.connect, settings.connect_timeout):
            # Better one line now than every process failing to connect, restart after restart.
            raise BusUnavailable(
                f"no Zenoh router reachable at {self.connect} within {settings.connect_timeout:g} s; "
                "start the site's router (mrta router) or fix [launch] connect"
            )
        world = settings.world
        if settings.supervised and any(s.kind and s.kind != "supervise" for s in self.launch.process):
            spec = ProcessSpec(id="supervise", kind="supervise", restart="on-failure", max_restarts=3)
            argv = [
                *MRTA,
                "process",
                "supervise",
                "--world",
                world,
                "--connect",
                self.connect,
                "--launch",
                self.launch_path,
            ]
            if world:
                argv += ["--launch-world", world]
            # The supervisor prefixes its children's lines itself; its own lines carry its id.
            self.group.add(spec, argv, env={"MRTA_LOG_PREFIX": "supervise", **state}, prefix=False)
            for spec in self.launch.process:
                if not spec.kind:  # plain commands stay with the launcher
                    self.group.add(spec, process_argv(spec, world, self.connect))
        else:
            for spec in self.launch.process:
                self.group.add(spec, process_argv(spec, world, self.connect), env=state)
        self.group.start()

    def _make_credentials(self) -> Credentials:
        from mrta.runtime.security.policy import role_of

        world = self.launch.launch.world
        site = None
        if world:
            from mrta.core.loader import load_world

            site = load_world(world).site.name
        identities = {spec.id: role_of(spec.kind) for spec in self.launch.process}
        if self.launch.launch.supervised:
            identities.setdefault("supervise", "supervise")
        # ``run``: mrta run's watcher and recorder; ``sensor``: mrta publish during a run.
        identities.setdefault("run", "observer")
        identities.setdefault("sensor", "sensor")
        return Credentials.create(str(scratch.make("mrta-credentials")), site, identities)

    def credentials_file(self, identity: str) -> str | None:
        """The credentials file of ``identity``: ours, or in ``$MRTA_CREDENTIALS_DIR`` (None: neither)."""
        if self.credentials is not None:
            return str(self.credentials.file(identity))
        folder = os.environ.get(ENV_CREDENTIALS_DIR)
        return str(Path(folder) / f"{identity}.json5") if folder else None

    def step(self) -> int | None:
        """Poll once; an exit code when the launch is over (a required process gave up, or all ended)."""
        self.group.poll()
        if self.group.gave_up:
            self.group.say(f"[launch] giving up: {', '.join(self.group.gave_up)} failed")
            return self.group.gave_up_code
        workers = [c for c in self.group.children.values() if c is not self.router]
        if workers and all(c.state in {"done", "failed"} for c in workers):
            return 0
        return None

    def stop(self) -> None:
        order = [i for i in self.group.children if i != "router"][::-1]
        self.group.stop(order)
        if self.router is not None:
            # Only once the others are gone: a router stopping with them made every clean
            # shutdown look like a fault ("lost its liveliness token", "lost the router link").
            self.group.stop(["router"])
        if self.credentials is not None:
            shutil.rmtree(self.credentials.folder, ignore_errors=True)
        if self._own_state_dir:
            shutil.rmtree(self.state_dir, ignore_errors=True)

    def run(self, stop: threading.Event) -> int:
        self.start()
        try:
            while not stop.is_set():
                code = self.step()
                if code is not None:
                    return code
                if self.group.out_closed:
                    return 141  # as a program killed by SIGPIPE
                stop.wait(0.1)
            return 0
        finally:
            self.stop()
