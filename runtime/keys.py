"""Every key expression mrta uses on the bus, in one module.

All keys live under ``mrta/<site>/``; the last chunk names the thing (region, robot,
process). Subscribers use ``*`` for one chunk, never ``**``, so that adding a deeper key
later (``task/<region>/failed``) never reaches an old subscriber by surprise.

A task's messages (its verified task, plans, acks, progress, failure) travel on its
*region's* key and carry the task id in the payload: a region has at most one active task,
so the keys of a site are as many as its regions, not one more per task. A key per task
made every repair declare two advanced publishers (cache, heartbeat) on the path from
reading to plan, and Zenoh's tables grew with every task for the life of the run: that
cost 2-3 ms of `mrta bench latency`, more the longer the site ran.

    mrta/<site>/resource/<region>/<by>   ResourceReading   sensors, sim -> monitor, infer, sim (queryables on sim and monitor)
    mrta/<site>/resource/<region>/<by>/ack   Receipt       queryable on monitor: which readings of <by> it heard
    mrta/<site>/disturbance/<region>/<by>    Disturbance   tests, CLI   -> sim
    mrta/<site>/disturbance/<region>/<by>/ack Receipt      queryable on the executor (sim): which disturbances it applied
    mrta/<site>/violation/<region>       Violation         monitor      -> infer (queryable on infer: violations handled)
    mrta/<site>/verification/<by>        VerificationState monitor      -> run, infer
    mrta/<site>/task/<region>            VerifiedTask      infer        -> allocate (queryables on infer and allocate: open tasks)
    mrta/<site>/task/<region>/failed     TaskFailed        allocate     -> infer, monitor
    mrta/<site>/failsafe/<region>        FailSafe          infer        -> supervise, monitor (queryable on infer: engaged)
    mrta/<site>/plan/<region>            AllocationPlan    allocate     -> sim (queryables on sim and allocate: plans running)
    mrta/<site>/plan/<region>/ack        PlanAck           sim          -> allocate
    mrta/<site>/robot/<id>/state         RobotState        sim          -> allocate
    mrta/<site>/robot/<id>/failure       RobotFailure      sim, tests   -> allocate, sim
    mrta/<site>/robot/<id>/leg           RobotLeg          sim (external engine) -> robot <id>
    mrta/<site>/robot/<id>/report        RobotReport       robot <id> (its own identity only) -> sim
    mrta/<site>/progress/<region>        ExecutionProgress sim          -> monitor, infer, allocate
    mrta/<site>/holding/<region>         (queryable only)  allocate, sim answer the region's tasks held and ended
    mrta/<site>/command/<target>         SupervisorCommand supervise    -> sim (``fleet``), processes
    mrta/<site>/human                    HumanInterventionRequest  supervise -> operators
    mrta/<site>/health                   Health            supervise    -> operators, run
    mrta/<site>/heartbeat/<process>      Heartbeat         every process -> supervise
    mrta/<site>/alive/<process>          liveliness token  every process -> supervise

``<by>`` (readings, disturbances, verification) and ``<process>`` (heartbeats, tokens) are the identity
that publishes: the ACL lets each identity put there only under its own name, so a
receiver knows the sender from the key, never from a payload field (``source``).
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

    def resource(self, region: str = "*", by: str = "*") -> str:
        return f"{self.prefix}/resource/{region}/{by}"

    def resource_ack(self, region: str = "*", by: str = "*") -> str:
        return f"{self.prefix}/resource/{region}/{by}/ack"

    def disturbance(self, region: str = "*", by: str = "*") -> str:
        return f"{self.prefix}/disturbance/{region}/{by}"

    def disturbance_ack(self, region: str = "*", by: str = "*") -> str:
        return f"{self.prefix}/disturbance/{region}/{by}/ack"

    def violation(self, region: str = "*") -> str:
        return f"{self.prefix}/violation/{region}"

    def verification(self, by: str = "*") -> str:
        return f"{self.prefix}/verification/{by}"

    def task(self, region: str = "*") -> str:
        return f"{self.prefix}/task/{region}"

    def task_failed(self, region: str = "*") -> str:
        return f"{self.prefix}/task/{region}/failed"

    def failsafe(self, region: str = "*") -> str:
        return f"{self.prefix}/failsafe/{region}"

    def plan(self, region: str = "*") -> str:
        return f"{self.prefix}/plan/{region}"

    def plan_ack(self, region: str = "*") -> str:
        return f"{self.prefix}/plan/{region}/ack"

    def robot_state(self, robot: str = "*") -> str:
        return f"{self.prefix}/robot/{robot}/state"

    def robot_failure(self, robot: str = "*") -> str:
        return f"{self.prefix}/robot/{robot}/failure"

    def robot_leg(self, robot: str = "*") -> str:
        return f"{self.prefix}/robot/{robot}/leg"

    def robot_report(self, robot: str = "*") -> str:
        return f"{self.prefix}/robot/{robot}/report"

    def progress(self, region: str = "*") -> str:
        return f"{self.prefix}/progress/{region}"

    def holding(self, region: str = "*") -> str:
        """Queryable only: the allocator and the simulator answer what they hold of a region's tasks."""
        return f"{self.prefix}/holding/{region}"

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
            self.resource("p1", "sensor"),
            self.resource_ack("p1", "sensor"),
            self.disturbance("p1", "sensor"),
            self.disturbance_ack("p1", "sensor"),
            self.violation("p1"),
            self.verification("monitor"),
            self.task("p1"),
            self.task_failed("p1"),
            self.failsafe("p1"),
            self.plan("p1"),
            self.plan_ack("p1"),
            self.robot_state("r1"),
            self.robot_failure("r1"),
            self.robot_leg("r1"),
            self.progress("p1"),
            self.holding("p1"),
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
