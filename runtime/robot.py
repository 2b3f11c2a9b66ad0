"""The robot side of a site: a robot's own process on the bus (``mrta.Robot``).

A robot (its own computer, its own process) joins the site as its own identity, hears
its legs of the plans and reports back; the site's executor (``mrta sim --engine
external``, ``mrta.runtime.engine.external``) does the rest (plan acks, progress, the
repair's effects on the readings, journals)::

    import mrta

    with mrta.Robot("chemlab", "r1", "tcp/127.0.0.1:7447") as robot:
        robot.report(position=(1.0, 2.0), heading=0.0)     # where it stands, in the site's frame
        for leg in robot.legs():                           # until closed
            if leg.stop:
                continue                                   # taken off its task: stand still
            for x, y, yaw in drive_to(leg.position):       # your hardware
                robot.report(position=(x, y), heading=yaw, status="moving")
            robot.arrived(leg, cargo={"water": 2.5})

While driving, ``robot.next_leg(timeout=0)`` says whether a new leg replaces the one
under way (a reallocation, or a stop); ``examples/robots/robot.py`` is a whole robot
program built that way.

What the protocol guarantees (keys in ``mrta.runtime.keys``):

* **Identity.** The robot's id is its identity on the router (``MRTA_CREDENTIALS``, the
  file the launcher gives each child): the ACL lets it put only ``robot/<id>/report``,
  its heartbeat and its liveliness token, and the executor takes the robot's id from the
  key, never from the payload.
* **Legs** (``RobotLeg`` on ``robot/<id>/leg``): "go to region R at (x, y) for task T"
  or "stop". The executor repeats the current leg until the robot's reports echo it
  (``report.leg``), so a robot that restarts, or missed it, gets it again; a repeat of
  the leg it follows is not yielded twice.
* **Reports** (``RobotReport`` on ``robot/<id>/report``): pose (position in ``frame``,
  heading in radians), status, the leg followed, ``arrived`` (the region reached for it),
  progress along it, cargo on board, a failure's reason. Sent on every call and every
  ``REPORT_PERIOD`` seconds by a thread of the robot's own, with a heartbeat each second.
* **Supervision.** A robot silent for the executor's timeout (3 s) is *lost*: the
  allocator reallocates its task to others. A robot heard again is back in the fleet.
  Under ``mrta launch``/``mrta run --executor external`` it is supervised like every
  process (liveliness token, heartbeat, restarts).

A failure the robot notices itself: ``robot.fail("wheel motor")`` (the task is
reallocated); back in order: ``robot.recover()``.
"""

from __future__ import annotations

import logging
import math
import os
import queue
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from types import TracebackType

from mrta.core.world import check_value
from mrta.runtime import messages as m
from mrta.runtime.bus.base import Bus, Handle, Sample
from mrta.runtime.keys import Keys, check_chunk

REPORT_PERIOD = 0.5  # seconds between a robot's reports when nothing changed
HEARTBEAT_PERIOD = 1.0

log = logging.getLogger("mrta.robot")


@dataclass(frozen=True)
class Leg:
    """One order of the executor: drive to ``region`` (at ``position``, in ``frame``) for ``task_id``, or stop."""

    id: str
    action: str = "go"
    task_id: str = ""
    revision: int = 0
    region: str = ""
    position: tuple[float, float] = (0.0, 0.0)
    # A way around the site's walls from its floor plan, ending at ``position`` (plan your own if you like).
    path: tuple[tuple[float, float], ...] = ()
    # The task's visits still ahead after this leg.
    then: tuple[str, ...] = ()
    frame: str = "site"
    # What the whole team takes on board / drops at ``region`` (resource -> amount).
    team_load: Mapping[str, float] = field(default_factory=dict)
    team_unload: Mapping[str, float] = field(default_factory=dict)

    @property
    def stop(self) -> bool:
        """Taken off its task (or the task is over): stand still and wait for the next leg."""
        return self.action == "stop"

    @classmethod
    def of(cls, msg: m.RobotLeg) -> Leg:
        return cls(
            id=msg.leg,
            action=msg.action,
            task_id=msg.task_id,
            revision=msg.revision,
            region=msg.region,
            position=(float(msg.position[0]), float(msg.position[1])),
            path=tuple((float(p.x), float(p.y)) for p in msg.path),
            then=tuple(msg.then),
            frame=msg.frame,
            team_load=dict(msg.team_load),
            team_unload=dict(msg.team_unload),
        )


@dataclass
class _Report:
    status: str = "idle"
    position: tuple[float, float] = (0.0, 0.0)
    heading: float | None = None
    frame: str = "site"
    leg: str = ""
    arrived: str = ""
    progress: float | None = None
    cargo: dict[str, float] = field(default_factory=dict)
    reason: str = ""


class Robot:
    """A robot's session on its site's bus: legs in, reports out (see the module's docstring).

    ``site``, ``robot`` and ``connect`` default to ``$MRTA_SITE``, ``$MRTA_ROBOT`` and
    ``$MRTA_CONNECT`` (else ``tcp/127.0.0.1:7447``); the credentials are
    ``$MRTA_CREDENTIALS``'s. ``bus`` is for tests (an open ``mrta.runtime.bus`` session).
    """

    def __init__(
        self,
        site: str | None = None,
        robot: str | None = None,
        connect: str | Sequence[str] | None = None,
        *,
        bus: Bus | None = None,
        timeout: float = 15.0,
    ) -> None:
        from mrta.core.errors import InputError

        site = site or os.environ.get("MRTA_SITE", "")
        robot = robot or os.environ.get("MRTA_ROBOT", "")
        if not site or not robot:
            raise InputError("a Robot needs its site and its id (arguments, or $MRTA_SITE and $MRTA_ROBOT)")
        self.keys = Keys(site)
        self.id = check_chunk(robot, "robot id")
        self._own = bus is None
        if bus is None:
            from mrta.runtime.bus.zenoh_bus import ZenohBus

            connect = connect or os.environ.get("MRTA_CONNECT") or None
            endpoints = [connect] if isinstance(connect, str) else connect
            bus = ZenohBus.open(endpoints, timeout=timeout)
        self.bus = bus
        self.decoder = m.Decoder()
        self.current: Leg | None = None
        self._inbox: queue.Queue[Sample] = queue.Queue()
        self._report = _Report()
        self._lock = threading.Lock()
        self._seq = 0
        self._published = 0
        self._started = time.monotonic()
        self._closed = threading.Event()
        self._handles: list[Handle] = [
            # On Zenoh's thread: enqueue only; decoding happens on the caller's.
            bus.subscribe(self.keys.robot_leg(self.id), self._inbox.put),
            bus.declare_token(self.keys.alive(self.id)),
        ]
        self._thread = threading.Thread(target=self._keep_reporting, name=f"robot-{self.id}", daemon=True)
        self._thread.start()

    # --- legs --------------------------------------------------------------------------
    def next_leg(self, timeout: float | None = None) -> Leg | None:
        """The next new leg (not a repeat of the current one), or None after ``timeout`` seconds or on close."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._closed.is_set():
            wait = 0.2 if deadline is None else max(0.0, min(0.2, deadline - time.monotonic()))
            try:
                sample = self._inbox.get(timeout=wait)
            except queue.Empty:
                if deadline is not None and time.monotonic() >= deadline:
                    return None
                continue
            msg = self.decoder.decode(sample.payload, sample.key)
            if not isinstance(msg, m.RobotLeg) or msg.robot != self.id:
                continue  # malformed, or not ours: counted by the decoder (or simply not for us)
            leg = Leg.of(msg)
            if self.current is not None and leg.id == self.current.id:
                self._publish()  # a repeat: the executor has not heard our echo yet
                continue
            self.current = leg
            with self._lock:
                self._report.leg, self._report.arrived, self._report.progress = leg.id, "", None
                if leg.stop and self._report.status in {"moving", "arrived", "working"}:
                    self._report.status = "idle"
            self._publish()
            return leg
        return None

    def legs(self, idle_timeout: float | None = None) -> Iterator[Leg]:
        """Every new leg, until the robot is closed (or no leg came for ``idle_timeout`` seconds)."""
        while True:
            leg = self.next_leg(idle_timeout)
            if leg is None:
                return
            yield leg

    # --- reports -------------------------------------------------------------------------
    def report(
        self,
        *,
        position: tuple[float, float] | None = None,
        heading: float | None = None,
        status: str | None = None,
        progress: float | None = None,
        cargo: Mapping[str, float] | None = None,
        frame: str | None = None,
    ) -> None:
        """Say where the robot is and what it does; sent now (and again every ``REPORT_PERIOD``).

        ``status``: ``idle``, ``moving`` or ``working`` (``arrived`` and ``failed`` have
        their own methods). Values are checked here (NaN, infinite) so nothing bad leaves.
        """
        with self._lock:
            r = self._report
            if position is not None:
                x = check_value(float(position[0]), f"robot {self.id} position x")
                y = check_value(float(position[1]), f"robot {self.id} position y")
                r.position = (x, y)
            if heading is not None:
                r.heading = math.remainder(check_value(float(heading), f"robot {self.id} heading"), math.tau)
            if status is not None:
                if status not in {"idle", "moving", "working"}:
                    raise ValueError(f"status is idle, moving or working, not {status!r} (see arrived(), fail())")
                r.status = status
                if status == "moving":
                    r.arrived = ""
            if progress is not None:
                r.progress = min(1.0, max(0.0, check_value(float(progress), f"robot {self.id} progress")))
            if cargo is not None:
                r.cargo = {k: check_value(float(v), f"cargo {k}", non_negative=True) for k, v in cargo.items()}
            if frame is not None:
                r.frame = check_chunk(frame, "frame")
        self._publish()

    def arrived(self, leg: Leg, cargo: Mapping[str, float] | None = None) -> None:
        """The robot stands at ``leg.region`` (its share of the work there done, ``cargo`` now on board)."""
        if cargo is not None:
            self.report(cargo=cargo)
        with self._lock:
            self._report.status, self._report.arrived, self._report.leg = "arrived", leg.region, leg.id
            self._report.progress = 1.0
        self._publish()

    def fail(self, reason: str) -> None:
        """The robot cannot go on (its task is reallocated); ``recover()`` when it can again."""
        with self._lock:
            self._report.status, self._report.reason = "failed", reason or "failed"
        self._publish()

    def recover(self) -> None:
        """Back in order after ``fail``: idle, available to the allocator again."""
        with self._lock:
            self._report.status, self._report.reason, self._report.arrived = "idle", "", ""
        self._publish()

    def _message(self) -> m.RobotReport:
        with self._lock:
            r = self._report
            self._seq += 1
            return m.RobotReport(
                status=r.status,  # type: ignore[arg-type]
                position=r.position,
                heading=r.heading,
                frame=r.frame,
                leg=r.leg,
                arrived=r.arrived,
                progress=r.progress,
                cargo=dict(r.cargo),
                reason=r.reason,
                seq=self._seq,
            )

    def _publish(self) -> None:
        if self._closed.is_set():
            return
        self.bus.publish(self.keys.robot_report(self.id), m.encode(m.stamp(self._message(), self.id)))
        self._published += 1

    def _keep_reporting(self) -> None:
        # Silence is how the site tells a lost robot: report even when nothing changes.
        last_beat = 0.0
        while not self._closed.wait(REPORT_PERIOD):
            try:
                self._publish()
                now = time.monotonic()
                if now - last_beat >= HEARTBEAT_PERIOD:
                    last_beat = now
                    self._heartbeat(now)
            except Exception:  # a bus hiccup must not end the reporting for good
                log.exception("robot %s: report failed", self.id)

    def _heartbeat(self, now: float) -> None:
        with self._lock:
            status = self._report.status
        beat = m.Heartbeat(
            process=self.id,
            process_kind="robot",
            pid=os.getpid(),
            uptime=now - self._started,
            received=self.decoder.received,
            dropped=self.decoder.dropped_total,
            published=self._published,
            status=status,
        )
        self.bus.publish(self.keys.heartbeat(self.id), m.encode(m.stamp(beat, self.id)))

    # --- lifecycle -----------------------------------------------------------------------
    @property
    def closed(self) -> bool:
        return self._closed.is_set()

    def close(self) -> None:
        """Stop reporting, drop the token (the executor sees the robot gone) and close an own session.

        Call it from the robot's own loop; a signal handler should only set a flag it checks
        (``examples/robots/robot.py``), since closing waits for the reporting thread.
        """
        if self._closed.is_set():
            return
        self._closed.set()
        self._thread.join(timeout=2.0)
        for handle in reversed(self._handles):
            handle.undeclare()
        self._handles.clear()
        if self._own:
            self.bus.close()

    def __enter__(self) -> Robot:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
