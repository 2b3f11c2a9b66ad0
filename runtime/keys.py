"""Every key expression mrta uses on the bus, in one module.

All keys live under ``mrta/<site>/``; the last chunk names the thing (region, task,
robot, process). Subscribers use ``*`` for one chunk, never ``**``, so that adding a
deeper key later (``task/<id>/failed``) never reaches an old subscriber by surprise.

    mrta/<site>/resource/<region>        ResourceReading   sensors, sim -> monitor, infer, sim (queryables on sim and monitor)
    mrta/<site>/disturbance/<region>     Disturbance       tests, CLI   -> sim
    mrta/<site>/violation/<region>       Violation         monitor      -> infer (queryable on infer: violations handled)
    mrta/<site>/verification             VerificationState monitor      -> run, supervise
    mrta/<site>/task/<id>                VerifiedTask      infer        -> allocate (queryables on infer and allocate: open tasks)
    mrta/<site>/task/<id>/failed         TaskFailed        allocate     -> infer, monitor
    mrta/<site>/failsafe/<region>        FailSafe          infer        -> supervise, monitor (queryable on infer: engaged)
    mrta/<site>/plan/<task>              AllocationPlan    allocate     -> sim (queryables on sim and allocate: plans running)
    mrta/<site>/plan/<task>/ack          PlanAck           sim          -> allocate
    mrta/<site>/robot/<id>/state         RobotState        sim          -> allocate
    mrta/<site>/robot/<id>/failure       RobotFailure      sim, tests   -> allocate, sim
    mrta/<site>/progress/<task>          ExecutionProgress sim          -> monitor, infer, allocate
    mrta/<site>/command/<target>         SupervisorCommand supervise    -> sim (``fleet``), processes
    mrta/<site>/human                    HumanInterventionRequest  supervise -> operators
    mrta/<site>/health                   Health            supervise    -> operators, run
    mrta/<site>/heartbeat/<process>      Heartbeat         every process -> supervise
    mrta/<site>/alive/<process>          liveliness token  every process -> supervise
"""

from __future__ import annotations

import re

ROOT = "mrta"
_CHUNK = re.compile(r"^[A-Za-z0-9_.\-]+$")


def check_chunk(value: str, what: str = "name") -> str:
    """A site, region, task or process name must be one plain key chunk (no ``/``, ``*``, ``$``)."""
    if not _CHUNK.match(value):
        from mrta.core.errors import InputError

        raise InputError(f"{what} {value!r} cannot be used in a bus key: use letters, digits, '_', '-' or '.'")
    return value


class Keys:
    """The key expressions of one site; ``"*"`` arguments give the subscription pattern."""

    def __init__(self, site: str) -> None:
        self.site = check_chunk(site, "site")
        self.prefix = f"{ROOT}/{site}"

    def resource(self, region: str = "*") -> str:
        return f"{self.prefix}/resource/{region}"

    def disturbance(self, region: str = "*") -> str:
        return f"{self.prefix}/disturbance/{region}"

    def violation(self, region: str = "*") -> str:
        return f"{self.prefix}/violation/{region}"

    def verification(self) -> str:
        return f"{self.prefix}/verification"

    def task(self, task_id: str = "*") -> str:
        return f"{self.prefix}/task/{task_id}"

    def task_failed(self, task_id: str = "*") -> str:
        return f"{self.prefix}/task/{task_id}/failed"

    def failsafe(self, region: str = "*") -> str:
        return f"{self.prefix}/failsafe/{region}"

    def plan(self, task_id: str = "*") -> str:
        return f"{self.prefix}/plan/{task_id}"

    def plan_ack(self, task_id: str = "*") -> str:
        return f"{self.prefix}/plan/{task_id}/ack"

    def robot_state(self, robot: str = "*") -> str:
        return f"{self.prefix}/robot/{robot}/state"

    def robot_failure(self, robot: str = "*") -> str:
        return f"{self.prefix}/robot/{robot}/failure"

    def progress(self, task_id: str = "*") -> str:
        return f"{self.prefix}/progress/{task_id}"

    def command(self, target: str = "*") -> str:
        return f"{self.prefix}/command/{target}"

    def human(self) -> str:
        return f"{self.prefix}/human"

    def health(self) -> str:
        return f"{self.prefix}/health"

    def heartbeat(self, process: str = "*") -> str:
        return f"{self.prefix}/heartbeat/{process}"

    def alive(self, process: str = "*") -> str:
        return f"{self.prefix}/alive/{process}"

    def every_key(self) -> list[str]:
        """One concrete key of every kind (tests publish garbage on each)."""
        return [
            self.resource("p1"),
            self.disturbance("p1"),
            self.violation("p1"),
            self.verification(),
            self.task("t-x"),
            self.task_failed("t-x"),
            self.failsafe("p1"),
            self.plan("t-x"),
            self.plan_ack("t-x"),
            self.robot_state("r1"),
            self.robot_failure("r1"),
            self.progress("t-x"),
            self.command("fleet"),
            self.human(),
            self.health(),
            self.heartbeat("x"),
        ]

    def last_chunk(self, key: str) -> str:
        return key.rsplit("/", 1)[-1]


def matches(pattern: str, key: str) -> bool:
    """Does concrete ``key`` match key expression ``pattern`` (``*`` one chunk, ``**`` any number)?

    The in-memory bus uses this; Zenoh does its own matching with the same rules.
    """
    return _match(pattern.split("/"), key.split("/"))


def _match(pat: list[str], key: list[str]) -> bool:
    if not pat:
        return not key
    head, rest = pat[0], pat[1:]
    if head == "**":
        return any(_match(rest, key[i:]) for i in range(len(key) + 1))
    if not key:
        return False
    if head == "*" or head == key[0]:
        return _match(rest, key[1:])
    return False
