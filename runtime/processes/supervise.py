"""The fail-safe supervisor: process health, restarts, and the inference fail-safe.

* Watches every process's liveliness token (``alive/*``, with history) and heartbeat.
* With ``--launch FILE`` it starts the file's mrta processes itself (``ProcessGroup``),
  restarts them by their policy when they exit, and kills and restarts one that does
  not show its token within ``health_timeout`` of starting, stops heartbeating for
  that long (hung), or keeps beating without its token for that long (its session
  half-restored after a freeze). A required process that gives up for good ends the supervisor
  with exit code 1.
* Turns an inference ``FailSafe`` into a ``standby`` command for the fleet and a
  ``HumanInterventionRequest``.
* Publishes a ``Health`` summary every second, with what processes report stuck (their
  heartbeat status ``stuck: …``); a process becoming stuck raises an alarm: an error in
  the log and a ``HumanInterventionRequest``.

Its children keep their journals in one state directory (``--state-dir``, or
``$MRTA_STATE_DIR``, which the launcher sets for every life of its processes), so when
the supervisor itself dies and its children with it, the next supervisor's children
resume where they stopped. A supervisor started alone makes one of its own. Its own
journal keeps the fail-safes it acted on (each is acted on once, by violation id) and the
counts; on start it also asks inference for the engaged fail-safes (``failsafe/*``) and
acts on any it has not seen. A state directory it made is removed when it is shut down
in order.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import msgspec

from mrta.core.world import World
from mrta.runtime import messages as m
from mrta.runtime.bus.base import Bus
from mrta.runtime.launcher import ProcessGroup, process_argv
from mrta.runtime.launchfile import LaunchFile, load_launch_file
from mrta.runtime.process import Process
from mrta.runtime.processes.journal import ENV, Journal, add_state_argument, default_state_dir, state_dir_from

HEALTH_PERIOD = 1.0


class SuperviseJournal(msgspec.Struct, kw_only=True):
    failsafes: int = 0
    human_requests: int = 0
    handled: list[str] = []  # violation ids whose fail-safe was acted on


@dataclass
class Seen:
    alive: bool = False
    alive_since: float = 0.0
    lost_since: float = 0.0  # when its token went away (0: it has it, or never had one)
    last_heartbeat: float = 0.0
    pid: int = 0
    dropped: int = 0
    status: str = ""


class SuperviseProcess(Process):
    kind = "supervise"

    def __init__(
        self,
        world: World,
        bus: Bus,
        process_id: str | None = None,
        *,
        launch: LaunchFile | None = None,
        connect: str = "",
        world_path: str = "",
        state_dir: Path | None = None,
    ) -> None:
        super().__init__(world, bus, process_id)
        self.seen: dict[str, Seen] = {}
        self.group: ProcessGroup | None = None
        self.exit_code = 0
        self.failsafes = 0
        self.human_requests = 0
        self.handled: set[str] = set()
        self.stuck: dict[str, str] = {}  # process -> what it reports stuck
        self._last_health = 0.0
        self._derived_state_dir: Path | None = None
        if launch is not None and state_dir is None:
            # Started alone (no launcher gave one): a directory for this supervisor's children.
            state_dir = self._derived_state_dir = default_state_dir(self.keys.site)
        self.state_dir = state_dir
        self.journal = Journal(state_dir, self.keys.site, self.id)
        if launch is not None:
            self.group = ProcessGroup(out=sys.stdout, grace=launch.launch.grace)
            env = {ENV: str(state_dir)} if state_dir is not None else {}
            for spec in launch.process:
                if spec.kind and spec.kind != "supervise":
                    self.group.add(spec, process_argv(spec, world_path or launch.launch.world, connect), env=env)

    def on_setup(self) -> None:
        k = self.keys
        self.declare(self.bus.subscribe_liveliness(k.alive(), self._on_alive, history=True))
        self.listen(k.heartbeat(), {m.Heartbeat: self.on_heartbeat})
        self.listen(k.failsafe(), {m.FailSafe: self.on_failsafe})
        self._resume()
        if self.group is not None:
            self.group.start()
        # Fail-safes engaged while no supervisor was there (inference answers them).
        for sample in self.bus.query(k.failsafe(), timeout=1.0):
            f = self.decoder.decode(sample.payload, sample.key)
            if isinstance(f, m.FailSafe):
                self.on_failsafe(f, sample.key)

    def _resume(self) -> None:
        saved = self.journal.load(SuperviseJournal)
        if saved is not None:
            self.failsafes, self.human_requests, self.handled = (
                saved.failsafes,
                saved.human_requests,
                set(saved.handled),
            )
            self.log.info("resumed from the journal: %d fail-safe(s) handled", len(self.handled))

    def _journal_state(self) -> SuperviseJournal:
        return SuperviseJournal(
            failsafes=self.failsafes, human_requests=self.human_requests, handled=sorted(self.handled)
        )

    def _on_alive(self, key: str, alive: bool) -> None:
        # Bus thread: hand over to the process thread.
        name = self.keys.last_chunk(key)
        self.post(lambda: self._liveliness(name, alive))

    def _liveliness(self, name: str, alive: bool) -> None:
        seen = self.seen.setdefault(name, Seen())
        if alive and not seen.alive:
            seen.alive_since = time.monotonic()
        if not alive and seen.alive:
            seen.lost_since = time.monotonic()
        seen.alive = alive
        if alive:
            seen.lost_since = 0.0
        if not alive and name != self.id:
            self.log.warning("%s lost its liveliness token", name)

    def on_heartbeat(self, hb: m.Heartbeat, key: str) -> None:
        # Who beats is the key's (``heartbeat/<id>``, only that identity may put it): a
        # heartbeat naming another process can never get that one killed or called stuck.
        if self.gate.heartbeat(hb, key) is None:
            return
        child = self.group.children.get(hb.process) if self.group is not None else None
        if child is not None and hb.process_kind and child.spec.kind and hb.process_kind != child.spec.kind:
            self.gate.refuse(
                "heartbeat", key, hb.process, "kind", f"process_kind={hb.process_kind!r}, not {child.spec.kind!r}"
            )
            return
        seen = self.seen.setdefault(hb.process, Seen())
        seen.last_heartbeat, seen.pid, seen.dropped, seen.status = time.monotonic(), hb.pid, hb.dropped, hb.status
        self._check_stuck(hb.process, hb.status)

    def _check_stuck(self, process: str, status: str) -> None:
        if status.startswith("stuck"):
            what = status.partition(":")[2].strip() or status
            if process not in self.stuck:
                # Raised once per episode: a stuck process is a human's business.
                self.log.error("ALARM: %s is stuck: %s", process, what)
                self.human_requests += 1
                self.journal.touch()
                self.publish(
                    self.keys.human(),
                    m.HumanInterventionRequest(region="", message=f"{process} is stuck: {what}"),
                )
            self.stuck[process] = what
        elif process in self.stuck:
            del self.stuck[process]
            self.log.warning("%s is no longer stuck", process)

    def on_failsafe(self, f: m.FailSafe, _key: str) -> None:
        if f.violation_id and f.violation_id in self.handled:
            return  # acted on already (a repeat, a redelivery, the recovery query)
        if f.violation_id:
            self.handled.add(f.violation_id)
        self.failsafes += 1
        self.human_requests += 1
        self.journal.save(self._journal_state(), force=True)  # before acting: acted on once, restart or not
        region = f.standby or self.world.site.standby
        self.log.warning("fail-safe for %s: %s; fleet to standby %s, asking for a human", f.region, f.message, region)
        self.publish(
            self.keys.command("fleet"),
            m.SupervisorCommand(action="standby", target="fleet", region=region, reason=f.message),
        )
        self.publish(
            self.keys.human(),
            m.HumanInterventionRequest(
                region=f.region, message=f.message, history=list(f.history), violation_id=f.violation_id
            ),
        )

    def on_tick(self, now: float) -> None:
        if self.group is not None:
            self.group.poll()
            self._check_health(now)
            if self.group.gave_up:
                self.log.error("giving up: %s failed for good", ", ".join(self.group.gave_up))
                self.exit_code = self.group.gave_up_code  # 2: a usage error, not worth a restart
                self.stop()
        if now - self._last_health >= HEALTH_PERIOD:
            self._last_health = now
            self._publish_health()
        if self.journal.due(now):
            self.journal.save(self._journal_state(), force=True)

    def _check_health(self, now: float) -> None:
        assert self.group is not None
        for child_id, child in self.group.children.items():
            if not child.running:
                continue
            seen = self.seen.get(child_id, Seen())
            timeout = child.spec.health_timeout
            if now - child.started_at < timeout:
                continue
            fresh_token = seen.alive and seen.alive_since >= child.started_at
            beating = seen.pid == child.pid and now - seen.last_heartbeat < timeout
            if not fresh_token and not beating:
                self.group.kill(child_id, f"no liveliness token {timeout:g} s after start")
            elif not beating:
                self.group.kill(child_id, f"no heartbeat for {timeout:g} s")
            elif seen.lost_since and not seen.alive and now - seen.lost_since > timeout:
                # Heartbeats come, but the router lost its token and it never came back
                # (a session half-restored after a freeze): a new life, from its journal.
                self.group.kill(child_id, f"liveliness token gone for {timeout:g} s")

    def _publish_health(self) -> None:
        now = time.monotonic()
        restarts = {cid: c.restarts for cid, c in self.group.children.items()} if self.group else {}
        names = set(self.seen) | set(restarts)
        processes = {
            name: m.ProcessHealth(
                alive=self.seen.get(name, Seen()).alive,
                last_heartbeat=round(now - self.seen[name].last_heartbeat, 3) if name in self.seen else -1.0,
                restarts=restarts.get(name, 0),
                dropped=self.seen.get(name, Seen()).dropped,
                status=self.seen.get(name, Seen()).status,
            )
            for name in sorted(names)
        }
        self.publish(
            self.keys.health(),
            m.Health(
                processes=processes,
                failsafes=self.failsafes,
                human_requests=self.human_requests,
                stuck=[f"{p}: {what}" for p, what in sorted(self.stuck.items())],
            ),
        )

    def status(self) -> str:
        return f"watching {len(self.seen)}"

    def on_shutdown(self) -> None:
        if self.group is not None:
            self.group.stop()
        self.journal.save(self._journal_state(), force=True)
        if self._derived_state_dir is not None and self.exit_code == 0 and self.stopping:
            # The site was shut down in order: nothing is left to resume.
            shutil.rmtree(self._derived_state_dir, ignore_errors=True)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--launch", metavar="FILE", help="start and supervise the mrta processes of this launch file")
    parser.add_argument("--launch-world", metavar="WORLD", help=argparse.SUPPRESS)
    add_state_argument(parser)


def build(world: World, bus: Bus, args: argparse.Namespace) -> Process:
    launch = load_launch_file(args.launch, world=args.launch_world or args.world) if args.launch else None
    connect = args.connect[0] if args.connect else ""
    return SuperviseProcess(
        world,
        bus,
        args.id,
        launch=launch,
        connect=connect,
        world_path=args.world,
        state_dir=state_dir_from(getattr(args, "state_dir", None)),
    )
