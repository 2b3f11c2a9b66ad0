"""The makespan objective on a whole route: refit the team once the visit sequence is known.

The robotic planning tree allocates at a branch's first task node, before the rest of the
route is known, so a makespan allocator there can only minimise the first hop. The plan's
makespan (10)–(11) is that hop plus the rest of the route driven at the team's slowest
speed. ``refit`` re-solves the allocation of a finished plan with the route length as the
allocator's ``tail``: the team it returns has the least makespan for that visit sequence
(exact, ``allocation.makespan_bound``), so the plan never gets slower. Only allocators
with ``objective == "makespan"`` are refitted; the summed-travel-time objective (8) does
not read the route.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import TYPE_CHECKING

from mrta.core.allocation import AllocationProblem
from mrta.core.resource_tree import Positions

if TYPE_CHECKING:
    from mrta.core.robot_tree import RoboticPlanningTree, RobotPlan


def route_tail(tree: RoboticPlanningTree, visits: tuple[str, ...]) -> float:
    """Length of the route after its first region (the team drives it together)."""
    centres = [tree.world.region(r).center for r in visits]
    return float(sum(math.dist(a, b) for a, b in itertools.pairwise(centres)))


def refit(tree: RoboticPlanningTree, plan: RobotPlan, positions: Positions) -> RobotPlan:
    """``plan`` with the least-makespan team for its whole route (unchanged for other objectives)."""
    if getattr(tree.allocator, "objective", "sum") != "makespan" or not plan.feasible or len(plan.visits) < 2:
        return plan
    first = plan.visits[0]
    times = tree.start_times(first, positions)
    problem = AllocationProblem(tree.fleet, first, times, dict(plan.required), tail=route_tail(tree, plan.visits))
    team = tree.allocator.solve(problem)
    if not team.feasible or team.chosen == plan.robots:
        return plan
    chosen = list(team.chosen)
    slowest = float(tree.fleet.speeds[chosen].min())
    # Costs (10)–(11) along the path: the first visit at the slowest robot's arrival, then hops.
    steps, cost, at = [], 0.0, None
    for step in plan.path:
        if step.region is not None:
            if at is None:
                cost = float(times[chosen].max())
            elif at != step.region:
                cost += math.dist(tree.world.region(at).center, tree.world.region(step.region).center) / slowest
            at = step.region
        steps.append(dataclasses.replace(step, cost=cost))
    if cost >= plan.cost - 1e-12:
        return plan
    where = dict(positions)
    return dataclasses.replace(
        plan,
        robots=team.chosen,
        robot_ids=tuple(tree.fleet.ids[i] for i in chosen),
        capabilities=tuple(tree.fleet.capabilities_of(i) for i in chosen),
        cost=cost,
        objective=team.objective,
        path=tuple(steps),
        solver=f"{team.solver}:route",
        starts=tuple(where.get(i, "home") for i in chosen),
        start_points=tuple(
            tree.world.region(where[i]).center
            if i in where
            else (float(tree.fleet.positions[i][0]), float(tree.fleet.positions[i][1]))
            for i in chosen
        ),
    )
