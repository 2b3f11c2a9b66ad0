"""The robotic planning tree Tree^A (section III-C, Alg. 3): one robot formula -> visits and a fleet.

A node is (automaton state s, task state q, alloc, stage g) with stages pre/suf/end
(n_s = 1, rule (9)). Children follow the Büchi transitions under one-proposition letters
(the void letter included: the fleet may idle), minus automaton states already on the
branch in the same stage (Γ, repeated-state pruning). All propositions of one formula
share one fleet (the mapping L_F): the ILP (8) is solved at the first task node of a
branch and reused below it. After a node the allocated fleet stands at that region, so
the next node's cost (10)–(11) is the slowest allocated robot's travel time from there,
each robot at its own speed. The search is best-first by cost, so the first accepted
leaf is the cheapest one (12).

The plan's visit list, followed by the fleet resting forever (no proposition), must be
accepted by the formula — that is how ``mrta solve`` output is checked — so a leaf is
taken only once Spot accepts that word.

Each plan starts the fleet from ``positions`` (``mrta.core.resource_tree.Positions``:
the robots that stand at a region centre instead of their home position, as earlier
repairs on the same branch of Tree^M left them — Alg. 1 line 9 returns the updated robot
system). The ILP (8) and the first hop of (10) use each robot's travel time from where it
stands; after the plan the allocated robots stand at the last region visited
(``RobotPlan.moved``). The ILP memo is keyed on the region, the amounts and the positions,
so a plan is never reused for a fleet standing elsewhere. In live operation the allocator
reads positions afresh from the robots instead.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from mrta.core import ltl, makespan
from mrta.core.allocation import AllocationProblem, AllocationResult, Allocator, Shortfall
from mrta.core.errors import LTLError
from mrta.core.fleet import Fleet, FloatArray, fleet_of
from mrta.core.resource_tree import HOME, Positions, Stage, partition, stage_label
from mrta.core.world import World

AT_HOME = "home"  # ``RobotPlan.starts`` entry of a robot that starts from its home position


@dataclass(frozen=True)
class RobotStep:
    """One node of the chosen branch."""

    state: int
    region: str | None
    stage: str
    cost: float


@dataclass(frozen=True)
class RobotPlan:
    formula: str
    required: dict[str, float]
    feasible: bool
    visits: tuple[str, ...] = ()
    robots: tuple[int, ...] = ()  # fleet indices
    robot_ids: tuple[str, ...] = ()
    capabilities: tuple[dict[str, float], ...] = ()
    cost: float = math.inf  # J^A of the cheapest leaf: the makespan, (10)–(11)
    objective: float = math.inf  # summed travel time of the allocation, (8)
    path: tuple[RobotStep, ...] = ()
    stages: dict[str, list[int]] = field(default_factory=dict)
    shortfalls: tuple[Shortfall, ...] = ()
    message: str = ""
    solver: str = ""
    ilp_calls: int = 0  # ILPs actually solved for this plan (memo hits excluded)
    starts: tuple[str, ...] = ()  # per allocated robot: the region it starts from, or "home"
    start_points: tuple[tuple[float, float], ...] = ()  # per allocated robot: its starting coordinates

    @property
    def moved(self) -> tuple[tuple[int, str], ...]:
        """Where the allocated robots stand after the plan: (fleet index, last region visited)."""
        if not self.visits:
            return ()
        return tuple((i, self.visits[-1]) for i in self.robots)


@dataclass
class _Node:
    state: int
    letter: int
    stage: int
    cost: float
    parent: int
    alloc: AllocationResult | None
    at: str | None  # region where the allocated fleet stands, None = where the plan started it
    gamma: frozenset[int]


@dataclass
class TreeStats:
    expanded: int = 0
    pruned_repeated: int = 0
    pruned_cost: int = 0
    rejected_leaves: int = 0
    ilp_solved: int = 0
    ilp_memo_hits: int = 0


class RoboticPlanningTree:
    """Plans robot formulas for one world with one allocator; ILPs are memoised across plans."""

    def __init__(self, world: World, allocator: Allocator, fleet: Fleet | None = None) -> None:
        self.world = world
        self.allocator = allocator
        self.fleet = fleet if fleet is not None else fleet_of(world)
        self.stats = TreeStats()
        self._ilp_memo: dict[tuple[str, tuple[tuple[str, float], ...], Positions], AllocationResult] = {}
        self._home_times: dict[str, FloatArray] = {}
        self._start_times: dict[tuple[str, Positions], FloatArray] = {}
        self._accepts: dict[tuple[str, tuple[str, ...]], bool] = {}

    # --- allocation ---------------------------------------------------------------
    def home_times(self, region: str) -> FloatArray:
        times = self._home_times.get(region)
        if times is None:
            times = self.fleet.travel_times(self.world.region(region).center)
            self._home_times[region] = times
        return times

    def start_times(self, region: str, positions: Positions = HOME) -> FloatArray:
        """Each robot's travel time to ``region`` from where it stands: home, or the region in ``positions``."""
        if not positions:
            return self.home_times(region)
        key = (region, positions)
        times = self._start_times.get(key)
        if times is None:
            times = self.home_times(region).copy()
            idx = np.fromiter((i for i, _ in positions), dtype=np.int64, count=len(positions))
            starts = np.array([self.world.region(r).center for _, r in positions], dtype=float).reshape(-1, 2)
            target = self.world.region(region).center
            times[idx] = np.hypot(starts[:, 0] - target[0], starts[:, 1] - target[1]) / self.fleet.speeds[idx]
            self._start_times[key] = times
        return times

    def allocate(self, region: str, required: Mapping[str, float], positions: Positions = HOME) -> AllocationResult:
        """ILP (8) at ``region`` from ``positions``, memoised on (region, required, positions)."""
        key = (region, tuple(sorted((c, float(a)) for c, a in required.items())), positions)
        hit = self._ilp_memo.get(key)
        if hit is not None:
            self.stats.ilp_memo_hits += 1
            return hit
        problem = AllocationProblem(self.fleet, region, self.start_times(region, positions), dict(required))
        result = self.allocator.solve(problem)
        self.stats.ilp_solved += 1
        self._ilp_memo[key] = result
        return result

    def _travel(self, alloc: AllocationResult, at: str | None, region: str, positions: Positions) -> float:
        """Makespan increment: the slowest allocated robot's time from where it stands to ``region``."""
        if not alloc.chosen:
            return 0.0
        if at is None:
            return float(self.start_times(region, positions)[list(alloc.chosen)].max())
        if at == region:
            return 0.0
        a, b = self.world.region(at).center, self.world.region(region).center
        speeds = self.fleet.speeds[list(alloc.chosen)]
        return float(math.hypot(a[0] - b[0], a[1] - b[1]) / speeds.min())

    # --- search -------------------------------------------------------------------
    def plan(self, formula: str, required: Mapping[str, float], positions: Positions = HOME) -> RobotPlan:
        """Search Tree^A for ``formula`` needing ``required`` capability amounts, the fleet at ``positions``."""
        need = {c: float(a) for c, a in required.items()}
        positions = tuple(positions)
        aut = ltl.translate(formula)
        unknown = [p for p in aut.alphabet if p not in self.world.region_by_id]
        if unknown:
            raise LTLError(f"{formula!r} names {', '.join(unknown)}, which are not regions of {self.world.site.name}")
        solved_before = self.stats.ilp_solved
        nodes: list[_Node] = [_Node(aut.initial, ltl.VOID, 0, 0.0, -1, None, None, frozenset({aut.initial}))]
        heap: list[tuple[float, int, int]] = [(0.0, 0, 0)]
        closed: set[tuple[int, int, int, str | None, frozenset[int]]] = set()
        last_failure: AllocationResult | None = None
        end = 2  # stage index of end with n_s = 1
        while heap:
            _, _, index = heapq.heappop(heap)
            node = nodes[index]
            if node.stage == end:
                # Termination node: never expanded; take it if the visit word is accepted.
                visits = self._visits(nodes, index, aut)
                if self._accepted(aut, tuple(visits)):
                    found = self._result(formula, need, aut, nodes, index, visits, solved_before, positions)
                    refitted: RobotPlan = makespan.refit(self, found, positions)  # makespan: team for the route
                    return refitted
                self.stats.rejected_leaves += 1
                continue
            key = (node.state, node.stage, id(node.alloc) if node.alloc else 0, node.at, node.gamma)
            if key in closed:
                self.stats.pruned_cost += 1
                continue
            closed.add(key)
            self.stats.expanded += 1
            best: dict[tuple[int, int], _Node] = {}
            for letter in range(len(aut.alphabet) + 1):
                for succ in aut.successors[node.state][letter]:
                    stage = _next_stage(node.stage, succ in aut.accepting)
                    if stage == node.stage and succ in node.gamma:
                        self.stats.pruned_repeated += 1
                        continue
                    child = self._child(node, index, letter, succ, stage, aut, need, positions)
                    if child is None:
                        continue
                    if isinstance(child, AllocationResult):
                        last_failure = child
                        continue
                    # Cost-based pruning among siblings with the same (s, g).
                    other = best.get((succ, stage))
                    if other is not None and other.cost <= child.cost:
                        self.stats.pruned_cost += 1
                        continue
                    if other is not None:
                        self.stats.pruned_cost += 1
                    best[(succ, stage)] = child
            for child in best.values():
                nodes.append(child)
                heapq.heappush(heap, (child.cost, len(nodes) - 1, len(nodes) - 1))
        return self._failure(formula, need, last_failure, solved_before)

    def _child(
        self,
        node: _Node,
        index: int,
        letter: int,
        succ: int,
        stage: int,
        aut: ltl.Automaton,
        need: dict[str, float],
        positions: Positions,
    ) -> _Node | AllocationResult | None:
        gamma = node.gamma | {succ} if stage == node.stage else frozenset({succ})
        if letter == ltl.VOID:
            # Idling moves nobody: the cost (10) of every robot stays J(parent).
            return _Node(succ, letter, stage, node.cost, index, node.alloc, node.at, gamma)
        region = aut.alphabet[letter - 1]
        alloc = node.alloc
        if alloc is None:
            # First task node of this branch: L_F gives the whole formula one fleet, solved here.
            alloc = self.allocate(region, need, positions)
            if not alloc.feasible:
                return alloc
        cost = node.cost + self._travel(alloc, node.at, region, positions)
        return _Node(succ, letter, stage, cost, index, alloc, region, gamma)

    def _branch(self, nodes: list[_Node], index: int) -> list[int]:
        out = []
        while index >= 0:
            out.append(index)
            index = nodes[index].parent
        return out[::-1]

    def _visits(self, nodes: list[_Node], index: int, aut: ltl.Automaton) -> list[str]:
        return [aut.alphabet[nodes[i].letter - 1] for i in self._branch(nodes, index) if nodes[i].letter != ltl.VOID]

    def _accepted(self, aut: ltl.Automaton, visits: tuple[str, ...]) -> bool:
        key = (aut.formula, visits)
        hit = self._accepts.get(key)
        if hit is None:
            hit = aut.accepts(visits)
            self._accepts[key] = hit
        return hit

    def _result(
        self,
        formula: str,
        need: dict[str, float],
        aut: ltl.Automaton,
        nodes: list[_Node],
        index: int,
        visits: list[str],
        solved_before: int,
        positions: Positions,
    ) -> RobotPlan:
        branch = self._branch(nodes, index)
        steps = tuple(
            RobotStep(
                nodes[i].state, aut.proposition_of(nodes[i].letter), stage_label(nodes[i].stage, 1), nodes[i].cost
            )
            for i in branch
        )
        stages = partition([nodes[i].stage for i in branch], 1)
        alloc = nodes[index].alloc
        chosen = alloc.chosen if alloc is not None else ()
        where = dict(positions)
        starts = tuple(where.get(i, AT_HOME) for i in chosen)
        points = tuple(
            self.world.region(where[i]).center if i in where else _point(self.fleet.positions[i]) for i in chosen
        )
        return RobotPlan(
            formula=formula,
            required=need,
            feasible=True,
            visits=tuple(visits),
            robots=chosen,
            robot_ids=tuple(self.fleet.ids[i] for i in chosen),
            capabilities=tuple(self.fleet.capabilities_of(i) for i in chosen),
            cost=nodes[index].cost,
            objective=alloc.objective if alloc is not None else 0.0,
            path=steps,
            stages=stages,
            solver=alloc.solver if alloc is not None else "",
            ilp_calls=self.stats.ilp_solved - solved_before,
            starts=starts,
            start_points=points,
        )

    def _failure(
        self, formula: str, need: dict[str, float], failure: AllocationResult | None, solved_before: int
    ) -> RobotPlan:
        if failure is not None:
            message = f"allocation infeasible for {formula}: {failure.message}"
            shortfalls = failure.shortfalls
        else:
            message = f"no visit sequence of {formula} is accepted with the fleet resting afterwards"
            shortfalls = ()
        return RobotPlan(
            formula=formula,
            required=need,
            feasible=False,
            shortfalls=shortfalls,
            message=message,
            ilp_calls=self.stats.ilp_solved - solved_before,
        )


def _point(xy: FloatArray) -> tuple[float, float]:
    return float(xy[0]), float(xy[1])


def _next_stage(stage: int, accepting: bool) -> int:
    """Rule (9): pre -> suf on reaching acceptance, suf -> end on reaching it again."""
    return stage + 1 if accepting else stage


__all__ = ["AT_HOME", "HOME", "Positions", "RobotPlan", "RobotStep", "RoboticPlanningTree", "Stage", "TreeStats"]
