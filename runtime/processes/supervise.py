"""The fail-safe supervisor: process health, restarts, and the inference fail-safe.

* Watches every process's liveliness token (``alive/*``, with history) and heartbeat.
* With ``--launch FILE`` it starts the file's mrta processes itself (``ProcessGroup``),
  restarts them by their policy when they exit, and kills and restarts one that does
  not show its token within ``health_timeout`` of starting or stops heartbeating for
  that long (hung). A required process that gives up for good ends the supervisor
  with exit code 1.
* Turns an inference ``FailSafe`` into a ``standby`` command for the fleet and a
  ``HumanInterventionRequest``.
* Publishes a ``Health`` summary every second.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass

from mrta.core.world import World
from mrta.runtime import messages as m
from mrta.runtime.bus.base import Bus
from mrta.runtime.launcher import ProcessGroup, process_argv
from mrta.runtime.launchfile import LaunchFile, load_launch_file
from mrta.runtime.process import Process

HEALTH_PERIOD = 1.0


@dataclass
class Seen:
    alive: bool = False
    alive_since: float = 0.0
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
    ) -> None:
        super().__init__(world, bus, process_id)
        self.seen: dict[str, Seen] = {}
        self.group: ProcessGroup | None = None
        self.exit_code = 0
        self.failsafes = 0
        self.human_requests = 0
        self._last_health = 0.0
        if launch is not None:
            self.group = ProcessGroup(out=sys.stdout, grace=launch.launch.grace)
            for spec in launch.process:
                if spec.kind and spec.kind != "supervise":
                    self.group.add(spec, process_argv(spec, world_path or launch.launch.world, connect))

    def on_setup(self) -> None:
        k = self.keys
        self.declare(self.bus.subscribe_liveliness(k.alive(), self._on_alive, history=True))
        self.listen(k.heartbeat(), {m.Heartbeat: self.on_heartbeat})
        self.listen(k.failsafe(), {m.FailSafe: self.on_failsafe})
        if self.group is not None:
            self.group.start()

    def _on_alive(self, key: str, alive: bool) -> None:
        # Bus thread: hand over to the process thread.
        name = self.keys.last_chunk(key)
        self.post(lambda: self._liveliness(name, alive))

    def _liveliness(self, name: str, alive: bool) -> None:
        seen = self.seen.setdefault(name, Seen())
        if alive and not seen.alive:
            seen.alive_since = time.monotonic()
        seen.alive = alive
        if not alive and name != self.id:
            self.log.warning("%s lost its liveliness token", name)

    def on_heartbeat(self, hb: m.Heartbeat, _key: str) -> None:
        seen = self.seen.setdefault(hb.process, Seen())
        seen.last_heartbeat, seen.pid, seen.dropped, seen.status = time.monotonic(), hb.pid, hb.dropped, hb.status

    def on_failsafe(self, f: m.FailSafe, _key: str) -> None:
        self.failsafes += 1
        region = f.standby or self.world.site.standby
        self.log.warning("fail-safe for %s: %s; fleet to standby %s, asking for a human", f.region, f.message, region)
        self.publish(
            self.keys.command("fleet"),
            m.SupervisorCommand(action="standby", target="fleet", region=region, reason=f.message),
        )
        self.human_requests += 1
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
            m.Health(processes=processes, failsafes=self.failsafes, human_requests=self.human_requests),
        )

    def status(self) -> str:
        return f"watching {len(self.seen)}"

    def on_shutdown(self) -> None:
        if self.group is not None:
            self.group.stop()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--launch", metavar="FILE", help="start and supervise the mrta processes of this launch file")
    parser.add_argument("--launch-world", metavar="WORLD", help=argparse.SUPPRESS)


def build(world: World, bus: Bus, args: argparse.Namespace) -> Process:
    launch = load_launch_file(args.launch, world=args.launch_world or args.world) if args.launch else None
    connect = args.connect[0] if args.connect else ""
    return SuperviseProcess(world, bus, args.id, launch=launch, connect=connect, world_path=args.world)
