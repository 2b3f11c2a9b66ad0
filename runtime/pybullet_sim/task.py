"""Tasks the simulator executes, and what each robot does at each visit.

A ``Task`` is one repair: the issue at a region, the visit sequence the verified formula
allows, and the robots allocated to it. The amounts come from ``mrta.core.logistics``:
``apply`` on each prefix of the visits says what the whole fleet loads or unloads at
each visit (including a converter's input consumed at a recycling area), and each robot
takes a share in proportion to its capability for that resource. Physical execution
then applies a robot's share only when that robot actually arrives, limited by what the
region can give at that moment, so a robot that breaks down, or a supplier that runs
dry, leaves exactly the undelivered part behind.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from mrta.core import logistics
from mrta.core.errors import InputError
from mrta.core.issue import Issue, State, describe
from mrta.core.world import EPSILON, World

_ids = itertools.count(1)


class SimInputError(InputError):
    """The simulator was asked for something the site does not have (a region, robot, resource)."""


class TaskError(SimInputError):
    """A plan names a region or robot the site does not have, or has nothing to do."""


@dataclass(frozen=True)
class Task:
    region: str
    issue: Issue
    visits: tuple[str, ...]
    robots: tuple[str, ...]
    formula: str = ""
    id: str = field(default_factory=lambda: f"task-{next(_ids)}")

    @classmethod
    def from_issue(
        cls,
        world: World,
        state: State,
        issue: Issue,
        robots: Sequence[str],
        visits: Sequence[str] | None = None,
        **kw: Any,
    ) -> Task:
        """A task for ``issue``; ``visits`` default to the natural order of ``logistics.plan``."""
        order = tuple(visits) if visits is not None else tuple(logistics.plan(world, state, issue).visits())
        return cls(region=issue.region, issue=issue, visits=order, robots=tuple(robots), **kw)

    @classmethod
    def from_repair(cls, world: World, state: State, repair: Mapping[str, Any]) -> Task:
        """A task from one entry of the solver report's ``repairs`` (``mrta solve --json``)."""
        try:
            region = str(repair["region"])
            visits = [str(v) for v in repair["visits"]]
            robots = [str(a["robot"]) for a in repair["allocation"]]
        except (KeyError, TypeError) as exc:
            raise TaskError(f"repair {dict(repair)!r} lacks region, visits or allocation[].robot ({exc})") from None
        issue = describe(world, state, region)
        if issue is None:
            raise TaskError(f"repair for {region}: the region meets its thresholds in the current readings")
        return cls(
            region=region,
            issue=issue,
            visits=tuple(visits),
            robots=tuple(robots),
            formula=str(repair.get("formula", "")),
        )


@dataclass(frozen=True)
class Action:
    """At ``region``: a load takes ``costs`` from the region and puts ``amount`` of ``resource``
    on the robot; an unload moves ``amount`` of ``resource`` from the robot into the region;
    a recover (``region`` empty) moves ``amount`` from the broken robot ``source_robot``, which
    loaded it for task ``source_task``, onto this robot."""

    kind: Literal["load", "unload", "recover"]
    region: str
    resource: str
    amount: float
    costs: dict[str, float] = field(default_factory=dict)
    source_robot: str = ""
    source_task: str = ""

    def scaled(self, factor: float) -> Action:
        return Action(
            self.kind,
            self.region,
            self.resource,
            self.amount * factor,
            {k: v * factor for k, v in self.costs.items()},
            self.source_robot,
            self.source_task,
        )


def fleet_actions(world: World, state: State, issue: Issue, visits: Sequence[str]) -> list[list[Action]]:
    """What the whole team does at each visit, as ``logistics.apply`` computes it for all of them.

    The moves of the whole sequence are split by visit (``apply`` makes them in visit
    order, each at the region visited), so the loads are the ones planned for the whole
    sequence: suppliers first, converters for the rest, whatever the visit order.
    """
    moves = logistics.apply(world, state, issue, visits).moves
    running: dict[str, dict[str, float]] = {r: dict(v) for r, v in state.items()}
    out: list[list[Action]] = []
    i = 0
    for region in visits:
        actions: list[Action] = []
        while i < len(moves):
            src, dst, resource, amount = moves[i]
            if (src if dst == "fleet" else dst) != region:
                break
            i += 1
            if amount <= EPSILON:
                continue
            if dst == "fleet":
                actions.append(Action("load", src, resource, amount, _costs_of(world, running, src, resource, amount)))
            else:
                actions.append(Action("unload", dst, resource, amount))
        out.append(actions)
    return out


def _costs_of(
    world: World, running: dict[str, dict[str, float]], region: str, resource: str, amount: float
) -> dict[str, float]:
    """What loading ``amount`` of ``resource`` at ``region`` takes from it (as ``logistics`` loads):
    the supplier's spare stock first, then a converter's input; elsewhere (a surplus), the resource."""
    held = running.setdefault(region, {})
    costs: dict[str, float] = {}
    left = amount
    index = logistics.site_index(world)
    for s in index.suppliers_of(resource):
        if s.region == region:
            take = min(world.spare(s, running), left)
            if take > EPSILON:
                costs[resource] = take
                held[resource] = held.get(resource, 0.0) - take
                left -= take
            break
    for c in index.converters_to(resource):
        if c.region == region and left > EPSILON:
            used = left / c.ratio
            costs[c.input] = costs.get(c.input, 0.0) + used
            held[c.input] = held.get(c.input, 0.0) - used
            left = 0.0
            break
    if left > EPSILON:  # a surplus picked up at the region
        costs[resource] = costs.get(resource, 0.0) + left
        held[resource] = held.get(resource, 0.0) - left
    return costs


def robot_shares(
    world: World, robots: Mapping[str, Mapping[str, float]], actions: list[list[Action]]
) -> dict[str, list[list[Action]]]:
    """Split the team's actions: each robot moves a share proportional to its capability.

    ``robots`` maps robot id -> capabilities. A robot never loads more of a resource than
    its capability in total; what nobody can carry stays where it is (a remainder).
    """
    loaded: dict[str, dict[str, float]] = {r: {} for r in robots}
    carried: dict[str, dict[str, float]] = {r: {} for r in robots}
    out: dict[str, list[list[Action]]] = {r: [[] for _ in actions] for r in robots}
    for k, visit_actions in enumerate(actions):
        for action in visit_actions:
            capability = world.capability_for(action.resource)
            total = sum(caps.get(capability, 0.0) for caps in robots.values())
            if total <= EPSILON:
                continue
            for rid, caps in robots.items():
                share = action.amount * caps.get(capability, 0.0) / total
                if action.kind == "load":
                    room = caps.get(capability, 0.0) - loaded[rid].get(action.resource, 0.0)
                    share = min(share, max(0.0, room))
                    loaded[rid][action.resource] = loaded[rid].get(action.resource, 0.0) + share
                    carried[rid][action.resource] = carried[rid].get(action.resource, 0.0) + share
                else:
                    share = min(share, carried[rid].get(action.resource, 0.0))
                    carried[rid][action.resource] = carried[rid].get(action.resource, 0.0) - share
                if share > EPSILON:
                    out[rid][k].append(action.scaled(share / action.amount))
    return out
