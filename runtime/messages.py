"""What travels on the bus: msgspec Structs, encoded with msgpack, as one tagged union.

Every message carries ``kind`` (the tag: the class name), ``schema`` (the version of
this module's layout when it was sent), ``sent`` (Unix time) and ``source`` (the
process id). Key layout: ``mrta.runtime.keys``.

Schema evolution, the rules every change to this module follows:

* a new field always gets a default, so an old message still decodes;
* an unknown field is ignored (no ``forbid_unknown_fields``), so an old process reads
  a newer message;
* a field's type and meaning never change; a changed meaning is a new field;
* a new message kind is a new class added to ``Message``; old processes count it as
  malformed and drop it;
* ``SCHEMA`` goes up by one with each change, for logs and debugging only;
* no float may be NaN or ±inf (say "no value" with ``None``), and a new field holding
  resource amounts is named in ``mrta.runtime.bounds.AMOUNTS`` so it is checked as one.

``Decoder`` never raises: a payload that is too large, not msgpack, of an unknown kind,
of the wrong shape, or carrying a value ``mrta.runtime.bounds`` refuses (NaN, ±inf, a
negative or absurd amount) is counted (by reason), logged (rate-limited) and dropped.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from typing import Literal

import msgspec

from mrta.core.issue import Issue
from mrta.runtime.bounds import message_problem

SCHEMA = 4
# Larger payloads are dropped before decoding: no message of ours comes near this.
MAX_SIZE = 1 << 20

log = logging.getLogger("mrta.messages")

State = dict[str, dict[str, float]]


class _Msg(msgspec.Struct, frozen=True, kw_only=True, tag_field="kind", tag=True):
    schema: int = SCHEMA
    sent: float = 0.0
    source: str = ""


class IssueData(msgspec.Struct, frozen=True, kw_only=True):
    """The wire form of ``mrta.core.issue.Issue`` (kept separate so core can evolve)."""

    region: str
    deficits: dict[str, float] = {}
    surpluses: dict[str, float] = {}
    readings: dict[str, float] = {}
    thresholds: dict[str, float] = {}

    @classmethod
    def of(cls, issue: Issue) -> IssueData:
        return cls(
            region=issue.region,
            deficits=dict(issue.deficits),
            surpluses=dict(issue.surpluses),
            readings=dict(issue.readings),
            thresholds=dict(issue.thresholds),
        )

    def to_issue(self) -> Issue:
        return Issue(
            region=self.region,
            deficits=dict(self.deficits),
            surpluses=dict(self.surpluses),
            readings=dict(self.readings),
            thresholds=dict(self.thresholds),
        )


# --- the environment ------------------------------------------------------------------
class ResourceReading(_Msg, frozen=True, kw_only=True):
    """The amount of one resource at one region, from a sensor or the simulator."""

    region: str
    resource: str
    amount: float
    unit: str = ""
    # Increasing per source (0: unsequenced). Zenoh keeps order within one subscriber only,
    # so a reading can be overtaken by a later message on another key; the sequence lets
    # the monitor ignore a reading older than one it already applied from the same source.
    seq: int = 0
    # The life of the source that numbered it (``new_epoch``: larger in every later life), so
    # a restarted simulator's readings, whose ``seq`` starts again, are not taken for old ones.
    # Readings are ordered by (epoch, seq) per source.
    epoch: int = 0


class Disturbance(_Msg, frozen=True, kw_only=True):
    """Something changed a region from outside (a spill, a consumer): ``set`` or ``add`` ``amount``."""

    region: str
    resource: str
    amount: float
    mode: Literal["set", "add"] = "set"


class Refusal(msgspec.Struct, frozen=True, kw_only=True):
    """The latest sample of one resource a consumer refused: its ``sent``, and why."""

    sent: float
    why: str


class Receipt(_Msg, frozen=True, kw_only=True):
    """A consumer's answer to ``…/<region>/<by>/ack``: what it took from sender ``by`` there.

    ``heard``: resource -> ``sent`` of the latest sample of ``by`` it took; ``refused``:
    resource -> the latest it refused. ``mrta publish`` and the ``Sensor`` API wait for
    their sample to show up in one (``mrta.runtime.sensor``).
    """

    region: str
    by: str
    heard: dict[str, float] = {}
    refused: dict[str, Refusal] = {}


class Violation(_Msg, frozen=True, kw_only=True):
    """A region on the verification path breaks its thresholds; ``state`` is what the monitor saw."""

    id: str
    region: str
    issue: IssueData
    state: State = {}
    # When the reading that revealed it arrived at the monitor (for latency accounting).
    detected: float = 0.0


class VerificationState(_Msg, frozen=True, kw_only=True):
    """The environment LTL over the latest readings: verified for ``suffix_cycles`` cycles, or not."""

    verified: bool
    suffix_cycles: int
    violated: list[str] = []
    # Regions with a repair under way (a violation reported and not yet resolved).
    pending: list[str] = []
    path: list[str] = []
    readings: State = {}
    evaluations: int = 0


# --- inference ----------------------------------------------------------------------
class VerifiedTask(_Msg, frozen=True, kw_only=True):
    """A robot task that passed verification, ready to allocate."""

    id: str
    violation_id: str
    region: str
    formula: str
    issue: IssueData
    state: State = {}
    # Capability -> summed amount the allocated robots must cover.
    required: dict[str, float] = {}
    attempts: int = 1
    from_library: bool = False
    regenerations: int = 0
    model_seconds: float = 0.0
    detected: float = 0.0


class TaskFailed(_Msg, frozen=True, kw_only=True):
    """The allocator could not serve a task (``infeasible``) or it was aborted."""

    task_id: str
    violation_id: str = ""
    region: str = ""
    reason: str = "infeasible"
    detail: str = ""
    formula: str = ""


class FailSafe(_Msg, frozen=True, kw_only=True):
    """Inference gave up on a violation: the fleet should stand by, a human should look."""

    violation_id: str
    region: str
    standby: str | None = None
    message: str = ""
    history: list[str] = []


# --- allocation and execution -----------------------------------------------------------
class AllocationPlan(_Msg, frozen=True, kw_only=True):
    """Which robots serve a task and in what order they visit regions.

    ``revision`` goes up with each reallocation of the same task; an executor follows the
    highest revision it has seen and ignores older ones.
    """

    task_id: str
    revision: int = 0
    region: str
    formula: str = ""
    visits: list[str]
    robots: list[str]
    # Robot -> capability -> value, of the allocated robots.
    capabilities: dict[str, dict[str, float]] = {}
    cost: float = 0.0
    issue: IssueData
    # Visits of the original plan already done before this revision (reallocation).
    done: list[str] = []
    # The full visit sequence of the task (what the resource effects are computed from).
    task_visits: list[str] = []
    reason: str = "initial"
    detected: float = 0.0
    # How often the allocator has sent this revision: above 1 it heard neither an ack nor
    # an end, so an executor for which the task is over repeats its final progress.
    sends: int = 1
    # Relative optimality gap of the plan's allocations: 0 when proven optimal; above 0 the
    # plan was answered at the allocator's deadline, and a revision may follow the proof.
    gap: float = 0.0


class PlanAck(_Msg, frozen=True, kw_only=True):
    """The executor's answer to every plan it receives, repeats included.

    ``running`` (it follows this revision or a later one), ``ended`` (the task is over: its
    final progress is published again), ``rejected`` (names unknown robots or regions). A
    plan without an ack within a bound is sent again by the allocator.
    """

    task_id: str
    revision: int = 0
    status: Literal["running", "ended", "rejected"] = "running"
    executing: int = 0  # the revision the executor follows


class RobotState(_Msg, frozen=True, kw_only=True):
    robot: str
    status: Literal["idle", "moving", "working", "failed", "standby"] = "idle"
    position: tuple[float, float] = (0.0, 0.0)
    task_id: str = ""
    sim_time: float = 0.0
    # Numbered like readings (per source, (epoch, seq)), so a state redelivered from a
    # publisher's history never overrides a later one.
    seq: int = 0
    epoch: int = 0
    # --- cargo and paths (issue 14; docs/semantics.md "Cargo on a robot that breaks down") ---
    # Resource -> amount on board. A failed robot's cargo is stranded at ``position`` until
    # its task's next team recovers it or the task writes it off as lost.
    cargo: dict[str, float] = {}
    # A corner of the robot's path, passed at ``sim_time``: the simulator publishes every one,
    # whatever its rate limit, so a track drawn from the states follows the path.
    waypoint: bool = False
    # --- pose (issue 22): ``position`` is in ``frame`` (the site's, "site"), ``heading`` the
    # yaw in radians counter-clockwise from the frame's x axis (None: not known).
    heading: float | None = None
    frame: str = "site"


class ExecutionProgress(_Msg, frozen=True, kw_only=True):
    """A task's execution: ``started``, each ``visited`` region, then ``completed`` or ``aborted``."""

    task_id: str
    revision: int = 0
    region: str = ""
    status: Literal["started", "visited", "completed", "aborted"]
    visited: list[str] = []
    remaining: list[str] = []
    robots: list[str] = []
    # Resource -> amount delivered to / removed from the region (so far; at completion, in all).
    delivered: dict[str, float] = {}
    removed: dict[str, float] = {}
    sim_time: float = 0.0
    detail: str = ""
    # At completion: the readings the repair changed, so the monitor sees the effect
    # together with the completion whatever order the separate keys arrive in.
    readings: list[ResourceReading] = []
    # --- cargo accounting (issue 14; docs/semantics.md "Cargo on a robot that breaks down") ---
    # Resource -> amount, over all revisions of the task so far: taken on board (at suppliers,
    # converters, or the region's surplus), moved from a broken robot to the new team, written
    # off with a broken robot, and on board now (stranded cargo included). They balance:
    # loaded = delivered + removed + lost + carried.
    loaded: dict[str, float] = {}
    recovered: dict[str, float] = {}
    lost: dict[str, float] = {}
    carried: dict[str, float] = {}


class RobotFailure(_Msg, frozen=True, kw_only=True):
    """A robot stopped working (injected, detected by the executor, or gone silent)."""

    robot: str
    reason: str = ""
    task_id: str = ""


# --- robots as processes (issue 22; mrta.runtime.robot, the ``external`` engine) ---------
class Waypoint(msgspec.Struct, frozen=True, kw_only=True):
    """A point of a path (a Struct, not a pair: Foxglove reads no arrays of arrays)."""

    x: float
    y: float


class RobotLeg(_Msg, frozen=True, kw_only=True):
    """The executor's order to one robot (``robot/<id>/leg``): drive to ``region`` for a task, or stop.

    ``leg`` names the order; the executor sends it again until the robot's reports echo it,
    so a robot keeps the latest one and treats a repeat as the same order (idempotent).
    ``path`` is a way around the walls from the site's floor plan (a robot may plan its own).
    """

    robot: str
    leg: str
    action: Literal["go", "stop"] = "go"
    task_id: str = ""
    revision: int = 0
    region: str = ""
    position: tuple[float, float] = (0.0, 0.0)
    path: list[Waypoint] = []
    # The task's visits still ahead after this one, for a robot that plans ahead.
    then: list[str] = []
    frame: str = "site"
    # What the whole team takes on board / drops at this region (resource -> amount), from the
    # task's logistics (``mrta.core.logistics.apply``): a robot's share is its capability's part.
    team_load: dict[str, float] = {}
    team_unload: dict[str, float] = {}


class RobotReport(_Msg, frozen=True, kw_only=True):
    """A robot process's own report (``robot/<id>/report``: only identity ``<id>`` may put there).

    Sent on every change and at least every ``mrta.runtime.robot.REPORT_PERIOD``: a robot
    silent for longer than the executor's timeout is lost and its task reallocated.
    ``leg`` echoes the order it follows; ``arrived`` the region it stands at for it.
    """

    status: Literal["idle", "moving", "working", "arrived", "failed"] = "idle"
    position: tuple[float, float] = (0.0, 0.0)
    heading: float | None = None
    frame: str = "site"
    leg: str = ""
    arrived: str = ""
    # How far along the leg, 0 to 1 (None: not known).
    progress: float | None = None
    cargo: dict[str, float] = {}
    reason: str = ""
    seq: int = 0


# --- supervision ------------------------------------------------------------------------
class SupervisorCommand(_Msg, frozen=True, kw_only=True):
    """An order to a process or the fleet: ``standby``, ``resume``, ``fail_robot``, ``shutdown``."""

    action: str
    target: str = "fleet"
    region: str | None = None
    robot: str = ""
    reason: str = ""


class HumanInterventionRequest(_Msg, frozen=True, kw_only=True):
    region: str
    message: str
    history: list[str] = []
    violation_id: str = ""


class Heartbeat(_Msg, frozen=True, kw_only=True):
    """Sent by every process each second: alive, and what it has seen."""

    process: str
    process_kind: str = ""
    pid: int = 0
    uptime: float = 0.0
    received: int = 0
    dropped: int = 0
    published: int = 0
    status: str = "running"
    degraded: str = ""  # why the process works on with less than it should (its journal not written)


class ProcessHealth(msgspec.Struct, frozen=True, kw_only=True):
    alive: bool
    last_heartbeat: float = 0.0
    restarts: int = 0
    dropped: int = 0
    status: str = ""


class Health(_Msg, frozen=True, kw_only=True):
    processes: dict[str, ProcessHealth] = {}
    failsafes: int = 0
    human_requests: int = 0
    # What a process reports stuck ("allocate: task p1-… no progress for 60 sim s"), one line each.
    stuck: list[str] = []


Message = (
    ResourceReading
    | Disturbance
    | Receipt
    | Violation
    | VerificationState
    | VerifiedTask
    | TaskFailed
    | FailSafe
    | AllocationPlan
    | PlanAck
    | RobotState
    | ExecutionProgress
    | RobotFailure
    | RobotLeg
    | RobotReport
    | SupervisorCommand
    | HumanInterventionRequest
    | Heartbeat
    | Health
)

_encoder = msgspec.msgpack.Encoder()


def newer(msg: ResourceReading | RobotState, last: ResourceReading | RobotState | None) -> bool:
    """Is ``msg`` newer than ``last`` (the one applied for the same cell or robot)?

    From one sequenced source: by (epoch, seq), so a restarted source (a new epoch, seq
    from 1) is newer and a repeat is not. Otherwise by ``sent``: a sample redelivered
    from a publisher's history (Zenoh's recovery) is older than what was applied since.
    """
    if last is None:
        return True
    if msg.source == last.source and msg.seq and last.seq:
        return (msg.epoch, msg.seq) > (last.epoch, last.seq)
    if msg.sent and last.sent:
        return msg.sent >= last.sent
    return True


def encode(message: _Msg) -> bytes:
    return _encoder.encode(message)


def stamp(message: _Msg, source: str) -> _Msg:
    """The message with ``sent`` and ``source`` filled in (Structs are frozen: a copy)."""
    return msgspec.structs.replace(message, sent=time.time(), source=source)


class Decoder:
    """Decode payloads into messages; malformed ones are counted, logged and dropped."""

    def __init__(self, max_size: int = MAX_SIZE, log_every: float = 5.0) -> None:
        self.max_size = max_size
        self.received = 0
        self.dropped: Counter[str] = Counter()
        self._decoder = msgspec.msgpack.Decoder(Message)
        self._log_every = log_every
        self._last_log = 0.0

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    def decode(self, payload: bytes, key: str = "") -> Message | None:
        self.received += 1
        if len(payload) > self.max_size:
            self._drop("oversized", key, f"{len(payload)} bytes > {self.max_size}")
            return None
        try:
            message: Message = self._decoder.decode(payload)
        except msgspec.ValidationError as exc:
            self._drop("invalid", key, str(exc))
            return None
        except msgspec.DecodeError as exc:
            self._drop("undecodable", key, str(exc))
            return None
        except Exception as exc:  # anything else msgspec may raise on hostile bytes
            self._drop("undecodable", key, repr(exc))
            return None
        # NaN, ±inf, negative or absurd amounts never enter a process (mrta.runtime.bounds).
        problem = message_problem(message)
        if problem is not None:
            self._drop("bad-value", key, problem)
            return None
        return message

    def _drop(self, reason: str, key: str, detail: str) -> None:
        self.dropped[reason] += 1
        now = time.monotonic()
        # Rate-limited: garbage flooding a key must not flood the log as well.
        if now - self._last_log >= self._log_every:
            self._last_log = now
            log.warning(
                "dropped a %s message on %s: %s (%d dropped so far)",
                reason,
                (key or "?")[:200],
                detail[:200],
                self.dropped_total,
            )
        return None
