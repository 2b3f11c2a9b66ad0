"""Starting, watching, restarting and stopping a set of OS processes.

``ProcessGroup`` is the process manager both ``mrta launch`` and ``mrta supervise`` use:
it starts each child with ``subprocess`` (never fork: Zenoh sessions do not survive
it), prefixes every line a child prints with ``[id]``, applies the restart policy
(never / on-failure / always, ``max_restarts``, exponential ``backoff``) and shuts down
in order SIGINT → SIGTERM → SIGKILL, ``grace`` seconds apart.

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
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from mrta.core.errors import InputError
from mrta.runtime.bus.config import free_port
from mrta.runtime.launchfile import LaunchFile, ProcessSpec
from mrta.runtime.security.credentials import (
    ENV_CREDENTIALS,
    ENV_CREDENTIALS_DIR,
    Credentials,
    credentials_for_child,
)

MAX_BACKOFF = 10.0
MRTA = [sys.executable, "-m", "mrta.runtime"]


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
            self.out.write(line if line.endswith("\n") else line + "\n")
            self.out.flush()

    def _pump(self, child: Child, stream: IO[bytes]) -> None:
        for raw in iter(stream.readline, b""):
            text = raw.decode("utf-8", "replace").rstrip("\n")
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
            )
        except OSError as exc:
            raise InputError(f"cannot start {child.spec.id}: {' '.join(child.argv)}: {exc.strerror}") from None
        child.state, child.started_at = "running", now
        threading.Thread(target=self._pump, args=(child, child.popen.stdout), daemon=True).start()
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
            child.popen.kill()
            child.popen.wait()
            # A child we had to kill counts as failed whatever its exit code says.
            self._exited(child, child.popen.returncode or -signal.SIGKILL, time.monotonic())

    # --- summary ------------------------------------------------------------------------
    @property
    def gave_up(self) -> list[str]:
        """Required children that failed for good."""
        return [c.spec.id for c in self.children.values() if c.state == "failed" and c.spec.required]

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
                with contextlib.suppress(ProcessLookupError):
                    c.popen.send_signal(sig)
            deadline = time.monotonic() + (self.grace if sig != signal.SIGKILL else 5.0)
            while time.monotonic() < deadline and any(c.running for c in alive):
                time.sleep(0.02)
        for c in children:
            if c.popen is not None:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    c.popen.wait(timeout=1.0)
            if c.state in {"running", "backoff", "pending"}:
                c.state = "stopped"


def process_argv(spec: ProcessSpec, world: str, connect: str) -> list[str]:
    """The command line of one launch-file entry, placeholders filled in."""
    site = ""
    if world and "{site}" in " ".join(spec.args + spec.command):
        from mrta.core.loader import load_world

        site = load_world(world).site.name
    values = {"world": world, "connect": connect, "site": site}
    args = [a.format(**values) for a in spec.args]
    if spec.command:
        return [c.format(**values) for c in spec.command] + args
    return [*MRTA, "process", spec.kind, "--world", world, "--connect", connect, "--id", spec.id, *args]


def wait_for_port(endpoint: str, timeout: float = 10.0) -> None:
    host, _, port = endpoint.partition("/")[2].rpartition(":")
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, int(port)), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise InputError(f"the router on {endpoint} did not come up within {timeout:g} s")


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
            host_port = settings.router.rpartition(":")
            port = int(host_port[2]) or free_port()
            self.connect = f"{host_port[0]}:{port}"
        else:
            raise InputError(f"{launch.source}: [launch] needs router or connect")

    def start(self) -> None:
        settings = self.launch.launch
        if not self.state_dir:
            self.state_dir, self._own_state_dir = tempfile.mkdtemp(prefix="mrta-state-"), True
        state = {"MRTA_STATE_DIR": self.state_dir}
        if settings.router and not settings.connect:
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
            wait_for_port(self.connect)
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
        return Credentials.create(tempfile.mkdtemp(prefix="mrta-credentials-"), site, identities)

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
            return 1
        workers = [c for c in self.group.children.values() if c is not self.router]
        if workers and all(c.state in {"done", "failed"} for c in workers):
            return 0
        return None

    def stop(self) -> None:
        order = [i for i in self.group.children if i != "router"][::-1]
        if self.router is not None:
            order.append("router")
        self.group.stop(order)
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
                stop.wait(0.1)
            return 0
        finally:
            self.stop()
