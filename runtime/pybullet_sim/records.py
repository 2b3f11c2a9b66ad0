"""What the simulator reports: events, robot states, task outcomes.

Plain frozen dataclasses with ``to_dict`` so the runtime's ``sim`` process can turn them
into bus messages and the run log can store them as JSON, without this package knowing
either format.
"""

from __future__ import annotations

import enum
from dataclasses import asdict, dataclass, field
from typing import Any


class EventKind(enum.StrEnum):
    TASK_STARTED = "task_started"
    DEPARTED = "departed"
    ARRIVED = "arrived"
    LOADED = "loaded"
    UNLOADED = "unloaded"
    WAITING = "waiting"  # yielded to another robot (collision avoidance)
    REPLANNED = "replanned"
    ROBOT_DONE = "robot_done"
    ROBOT_FAILED = "robot_failed"
    TASK_FINISHED = "task_finished"
    TASK_INCOMPLETE = "task_incomplete"  # a team robot failed: see the task's remainder
    DISTURBANCE = "disturbance"
    SUPPLIER_DRY = "supplier_dry"
    NO_PATH = "no_path"
    CARGO_RECOVERED = "cargo_recovered"  # moved from a broken robot onto a robot of a later task
    CARGO_LOST = "cargo_lost"  # written off with a broken robot (its task ended, or nobody could take it)
    ROBOT_REPAIRED = "robot_repaired"


class RobotStatus(enum.StrEnum):
    IDLE = "idle"
    MOVING = "moving"
    SERVICING = "servicing"  # loading or unloading at a region
    WAITING = "waiting"
    FAILED = "failed"


class TaskStatus(enum.StrEnum):
    RUNNING = "running"
    FINISHED = "finished"
    INCOMPLETE = "incomplete"


@dataclass(frozen=True)
class SimEvent:
    t: float
    kind: EventKind
    robot: str = ""
    region: str = ""
    task: str = ""
    resource: str = ""
    amount: float = 0.0
    detail: str = ""

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["kind"] = str(self.kind)
        return d


@dataclass(frozen=True)
class RobotState:
    id: str
    robot_class: str
    position: tuple[float, float]
    heading: float
    status: RobotStatus
    task: str = ""
    target: str = ""
    cargo: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["status"] = str(self.status)
        return d


@dataclass(frozen=True)
class Remainder:
    """What a task left undone: enough for reallocation to hand it to other robots.

    ``undelivered``/``not_removed`` are planned minus achieved amounts; ``visits_left``
    lists, per failed robot, the visits it never made; ``stranded`` is the cargo still on
    failed robots (the next team recovers it: ``PyBulletSimulator.execute(recover=...)``,
    or it is written off as lost). ``still_broken`` is the region's violation in the
    current readings (equation (7), signed: > 0 bring, < 0 take away), empty when the
    surviving robots managed anyway.
    """

    task: str
    region: str
    failed_robots: tuple[str, ...]
    undelivered: dict[str, float]
    not_removed: dict[str, float]
    visits_left: dict[str, tuple[str, ...]]
    stranded: dict[str, dict[str, float]]
    still_broken: dict[str, float]

    @property
    def empty(self) -> bool:
        return not self.still_broken

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Stranded:
    """Cargo on a broken robot, loaded for task ``task``: recover it, or write it off."""

    robot: str
    task: str
    cargo: dict[str, float]
    position: tuple[float, float]


@dataclass(frozen=True)
class TaskOutcome:
    id: str
    region: str
    robots: tuple[str, ...]
    visits: tuple[str, ...]
    formula: str
    status: TaskStatus
    started: float
    ended: float | None
    delivered: dict[str, float]
    removed: dict[str, float]
    remainder: Remainder | None = None
    # Resource -> amount taken on board, moved over from broken robots, written off as lost.
    loaded: dict[str, float] = field(default_factory=dict)
    recovered: dict[str, float] = field(default_factory=dict)
    lost: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["status"] = str(self.status)
        return d
