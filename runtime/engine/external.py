"""The ``external`` engine: the robots are processes of their own (``mrta.runtime.robot``), not simulated.

``mrta sim --engine external`` is the site's executor for real robots (or for
``mrta robot``, the simulated stand-in one process per robot). It is the kinematic
engine with the motion taken out: everything the sim process guarantees stays as it is
(plan acks, one ``started``/``visited``/``completed`` per task and revision, the repair's
effects applied at completion over the task's visits, readings, journals, resuming a
restarted executor), and where the kinematic engine moves a robot along its path, this
one hands the robot a *leg* (``RobotLeg`` on ``robot/<id>/leg``: region, position, a
path on the floor plan, the visits after it, what the team loads and unloads there) and waits for the robot's report that it
has arrived there. A visit counts when the whole team has arrived, as in the kinematic
engine.

* Legs are repeated every ``LEG_RESEND`` wall seconds until the robot's report echoes
  them, so a robot that missed one, or restarted, gets it again; a leg's id is stable
  across the executor's restarts (task, revision, visits done, region).
* A robot's pose (position, heading, frame) and cargo come from its reports and go out
  in its ``RobotState``. Its id is taken from the key, which the ACL lets only that
  robot's identity put.
* A robot silent for ``lost_after`` wall seconds (no report) fails as ``lost``: its state
  says ``failed``, and the allocator reallocates its task (``processes/allocate.py``).
  Heard again, it is back (idle, told to stop). A robot reporting ``failed`` fails the
  same way, and is back when it reports otherwise; a failure injected from outside
  (``RobotFailure``, a supervisor command) is not undone by the robot's reports.
* A robot taken off a task (a new revision without it) is told to stop.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import msgspec

from mrta.core import logistics
from mrta.core.world import World
from mrta.runtime import messages as m
from mrta.runtime.engine.base import Outgoing
from mrta.runtime.engine.kinematic import Execution, KinematicEngine, KinematicRobot

log = logging.getLogger("mrta.sim")

LOST_AFTER = 3.0  # wall seconds without a report before a robot is lost
LEG_RESEND = 0.5  # wall seconds between repeats of a leg the robot has not echoed


class ExternalEngine(KinematicEngine):
    name = "external"

    def __init__(self, world: World, lost_after: float = LOST_AFTER) -> None:
        super().__init__(world)
        self.lost_after = lost_after
        self._orders: dict[str, m.RobotLeg] = {}  # robot -> the leg it is to follow
        self._sent_at: dict[str, float] = {}
        self._reports: dict[str, m.RobotReport] = {}  # robot -> its latest report
        self._heard: dict[str, float] = {}  # robot -> when (monotonic) it last reported
        self._revivable: set[str] = set()  # failed by silence or by its own report: back when heard
        self._started = time.monotonic()
        self._stops = 0
        self._moves: dict[tuple[str, int], list[tuple[str, str, str, float]]] = {}  # (task, revision) -> its moves

    def subscriptions(self) -> dict[str, dict[type, Callable[[Any, str], None]]]:
        """What the sim process subscribes to for this engine: every robot's reports."""
        return {self.keys.robot_report(): {m.RobotReport: self.on_report}}

    # --- the robots' side ------------------------------------------------------------------
    def on_report(self, report: m.RobotReport, key: str) -> None:
        rid = key.split("/")[-2]  # robot/<id>/report: the identity the router let put it
        robot = self.robots.get(rid)
        if robot is None:
            log.warning("a report from %s, which is no robot of this site; ignored", rid)
            return
        last = self._reports.get(rid)
        if last is not None and report.sent and last.sent and report.sent < last.sent:
            return  # an older report redelivered from the publisher's history
        self._reports[rid] = report
        self._heard[rid] = time.monotonic()
        robot.position = (float(report.position[0]), float(report.position[1]))
        if report.status == "failed":
            if robot.status != "failed":
                log.warning("robot %s reports a failure: %s", rid, report.reason or "(no reason given)")
                self.fail_robot(rid, report.reason)
                self._revivable.add(rid)
        elif robot.status == "failed" and rid in self._revivable:
            log.info("robot %s is back", rid)
            self._revivable.discard(rid)
            self.repair_robot(rid)
            self._order_stop(rid)

    def _order_stop(self, rid: str) -> None:
        self._stops += 1
        self._order(m.RobotLeg(robot=rid, leg=f"stop:{self._stops}", action="stop"))

    def _order(self, leg: m.RobotLeg) -> None:
        self._orders[leg.robot] = leg
        self._sent_at[leg.robot] = 0.0

    # --- the kinematic engine's motion, handed to the robots -----------------------------------
    def _move(self, robot: KinematicRobot, region: str, dt: float) -> bool:
        """Has ``robot`` arrived at ``region`` for its current leg? (Order the leg if it is new.)"""
        leg = self._leg_id(robot, region)
        order = self._orders.get(robot.id)
        if order is None or order.leg != leg:
            goal = self.world.region(region).center
            path = self.floor.grid.plan(robot.position, goal) or []
            execution = self.executions.get(robot.task_id)
            ahead = list(execution.plan.visits[execution.index + 1 :]) if execution is not None else []
            load, unload = self._work_at(execution, region)
            self._order(
                m.RobotLeg(
                    robot=robot.id,
                    leg=leg,
                    task_id=robot.task_id,
                    revision=execution.plan.revision if execution is not None else 0,
                    region=region,
                    position=(float(goal[0]), float(goal[1])),
                    path=[m.Waypoint(x=float(x), y=float(y)) for x, y in path[1:]],
                    then=ahead,
                    team_load=load,
                    team_unload=unload,
                )
            )
            robot.heading_to = region
            return False
        report = self._reports.get(robot.id)
        return report is not None and report.leg == leg and report.status == "arrived" and report.arrived == region

    def _work_at(self, execution: Execution | None, region: str) -> tuple[dict[str, float], dict[str, float]]:
        """What the team loads and unloads at ``region`` for its task (the kinematic engine's logistics)."""
        if execution is None:
            return {}, {}
        plan = execution.plan
        key = (plan.task_id, plan.revision)
        moves = self._moves.get(key)
        if moves is None:
            visits = list(plan.task_visits or plan.visits)
            moves = self._moves[key] = logistics.apply(self.world, self.state, plan.issue.to_issue(), visits).moves
        load: dict[str, float] = {}
        unload: dict[str, float] = {}
        for src, dst, resource, amount in moves:
            if src == region and dst == "fleet":
                load[resource] = load.get(resource, 0.0) + amount
            elif src == "fleet" and dst == region:
                unload[resource] = unload.get(resource, 0.0) + amount
        return load, unload

    def _leg_id(self, robot: KinematicRobot, region: str) -> str:
        execution = self.executions.get(robot.task_id)
        if execution is None:
            return f"standby:{region}"
        # Stable across the executor's restarts: a resumed plan keeps its visits done.
        return f"{robot.task_id}:{execution.plan.revision}:{len(execution.done)}:{region}"

    def _release(self, robot: KinematicRobot) -> None:
        order = self._orders.get(robot.id)
        report = self._reports.get(robot.id)
        super()._release(robot)
        if order is not None and order.action == "go" and (report is None or report.arrived != order.region):
            self._order_stop(robot.id)  # taken off the task on its way

    def fail_robot(self, robot_id: str, reason: str = "") -> bool:
        failed = super().fail_robot(robot_id, reason)
        if failed:
            self._orders.pop(robot_id, None)
        return failed

    def repair_robot(self, robot_id: str) -> bool:
        self._revivable.discard(robot_id)
        return super().repair_robot(robot_id)

    # --- time -------------------------------------------------------------------------------
    def pump(self, dt: float) -> Outgoing:
        now = time.monotonic()
        for rid, robot in self.robots.items():
            silent = now - self._heard.get(rid, self._started)
            if robot.status != "failed" and silent > self.lost_after:
                log.warning("robot %s lost: no report for %.1f s", rid, silent)
                self.fail_robot(rid, "lost")
                self._revivable.add(rid)
        out = super().pump(dt)
        for rid, order in self._orders.items():
            report = self._reports.get(rid)
            if report is not None and report.leg == order.leg:
                continue  # it follows this leg
            if now - self._sent_at.get(rid, 0.0) >= LEG_RESEND:
                self._sent_at[rid] = now
                out.append((self.keys.robot_leg(rid), order))
        return out

    def robot_states(self) -> list[m.RobotState]:
        states = []
        for state in super().robot_states():
            report = self._reports.get(state.robot)
            if report is not None:
                state = msgspec.structs.replace(
                    state, heading=report.heading, frame=report.frame, cargo=dict(report.cargo)
                )
            states.append(state)
        return states
