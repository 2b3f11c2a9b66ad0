"""The robotic planning tree Tree^A (section III-C, Alg. 3): one robot formula -> visits and a fleet.

A node is (automaton state s, task state q, alloc, stage g) with stages pre/suf/end
(n_s = 1, rule (9)). Children follow the Büchi transitions under one-proposition letters
(the void letter included: the fleet may idle). All propositions of one formula share one
fleet (the mapping L_F): the ILP (8) is solved at the first task node of a branch and
reused below it. After a node the allocated fleet stands at that region, so the next
node's cost (10)–(11) is the slowest allocated robot's travel time from there, each robot
at its own speed.

The search is A* (a consistent lower bound of the rest, ``_to_go``) and exact: the future
cost of a node depends only on its key — automaton state, stage, the region where the
fleet stands and the team — so of the nodes with one key only the first popped (the
cheapest) is expanded. First task nodes wait at a lower bound before their ILP is solved. That subsumes the
repeated-state pruning Γ (a state revisited in the same stage with the fleet at the same
place and team is the same key) and, unlike pruning by (state, stage) alone, never drops
a costlier prefix that leaves the fleet nearer the rest (``F(p7 & F p1) | F(p6 & F p1)``).
A leaf is a node in stage ``end`` whose automaton state can rest forever on the void
letter; the first one popped is the cheapest (12). Its visit list, followed by the fleet
resting (no proposition), is accepted by the formula — how ``mrta solve`` output is checked.

Site rules (``logistics.site_rules``) are enforced here: the tree searches the automaton
of formula ∧ the rules that bind the formula's regions, so "visit the key cabinet before
the storeroom" holds on every plan whether or not the formula says so.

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
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from mrta.core import logistics, ltl, makespan
from mrta.core.allocation import AllocationProblem, AllocationResult, Allocator, Shortfall, bottleneck
from mrta.core.errors import LTLError
from mrta.core.fleet import Fleet, FloatArray, fleet_of
from mrta.core.logistics import SiteRule
from mrta.core.resource_tree import HOME, Positions, Stage, partition, stage_label
from mrta.core.verify import resting_states
from mrta.core.world import EPSILON, World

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
    rules: tuple[str, ...] = ()  # the site rules enforced on the visits, beside the formula (LTL)

    @property
    def moved(self) -> tuple[tuple[int, str], ...]:
        """Where the allocated robots stand after the plan: (fleet index, last region visited)."""
        if not self.visits:
            return ()
        return tuple((i, self.visits[-1]) for i in self.robots)


# What decides a node's future: automaton state, stage, where the fleet stands, which team.
_Key = tuple[int, int, str | None, tuple[int, ...] | None]
_END = 2  # stage index of end with n_s = 1


@dataclass
class _Node:
    state: int
    letter: int
    stage: int
    cost: float
    parent: int
    alloc: AllocationResult | None
    at: str | None  # region where the allocated fleet stands, None = where the plan started it
    hops: int = 0  # visits on the branch: among equal costs the shorter plan wins
    # A first task node whose ILP is not solved yet: ``cost`` is a lower bound (the fastest
    # capable robot's travel time), so the ILP runs only if the node could still be cheapest.
    pending: bool = False
    # A pending node whose bound was tightened by the allocator's surely-chosen robots.
    refined: bool = False

    @property
    def key(self) -> _Key:
        """Two nodes with the same key have the same children at the same extra costs (10)–(11).

        The cost of what follows depends on the automaton state and stage, on where the
        fleet stands and on which robots it is (their speeds), nothing else: so of the
        nodes with one key only the cheapest is expanded, and best-first order makes it
        the first popped. Keying by (state, stage) alone would drop a costlier prefix that
        leaves the fleet nearer the rest of the task.
        """
        return (self.state, self.stage, self.at, self.alloc.chosen if self.alloc is not None else None)


@dataclass
class TreeStats:
    expanded: int = 0
    pruned_repeated: int = 0
    pruned_cost: int = 0
    rejected_leaves: int = 0
    ilp_solved: int = 0
    ilp_memo_hits: int = 0
    refined: int = 0  # pending first task nodes re-queued at a tighter bound instead of solving their ILP


class RoboticPlanningTree:
    """Plans robot formulas for one world with one allocator; ILPs are memoised across plans."""

    def __init__(self, world: World, allocator: Allocator, fleet: Fleet | None = None) -> None:
        self.world = world
        self.allocator = allocator
        self.fleet = fleet if fleet is not None else fleet_of(world)
        self.stats = TreeStats()
        self._ilp_memo: dict[tuple[str, tuple[tuple[str, float], ...], Positions], AllocationResult] = {}
        self._factors: dict[tuple[int, ...], float] = {}
        self._home_times: dict[str, FloatArray] = {}
        self._start_times: dict[tuple[str, Positions], FloatArray] = {}
        self._accepts: dict[tuple[str, tuple[str, ...]], bool] = {}

    # --- allocation ---------------------------------------------------------------
    def home_times(self, region: str) -> FloatArray:
        times = self._home_times.get(region)
        if times is None:
            times = self.fleet.travel_times(self.world.region(region).center)
            times.setflags(write=False)  # cached and shared: read-only, so allocators may hash it once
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
            times.setflags(write=False)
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
    def plan(
        self,
        formula: str,
        required: Mapping[str, float],
        positions: Positions = HOME,
        rules: Sequence[SiteRule] = (),
    ) -> RobotPlan:
        """Search Tree^A for ``formula`` needing ``required`` capability amounts, the fleet at ``positions``.

        ``rules`` are the site's ordering rules for this repair (``logistics.site_rules``):
        the plan satisfies formula ∧ the rules that bind its regions (``logistics.binding``),
        so the fleet fetches the key before the storeroom even when the formula forgot it.
        """
        need = {c: float(a) for c, a in required.items()}
        positions = tuple(positions)
        own = ltl.translate(formula)
        unknown = [p for p in own.alphabet if p not in self.world.region_by_id]
        if unknown:
            raise LTLError(f"{formula!r} names {', '.join(unknown)}, which are not regions of {self.world.site.name}")
        enforced = tuple(logistics.binding(rules, own.alphabet))
        conjunct = logistics.rules_formula(enforced)
        aut = own if conjunct is None else ltl.translate(f"({formula}) & {conjunct}")
        resting = resting_states(aut)
        solved_before = self.stats.ilp_solved
        nodes: list[_Node] = [_Node(aut.initial, ltl.VOID, 0, 0.0, -1, None, None)]
        heap: list[tuple[float, int, int]] = [(0.0, 0, 0)]
        closed: set[_Key] = set()
        last_failure: AllocationResult | None = None
        bound, vmax = self._first_leg_bound(aut.alphabet, need, positions)
        h = self._to_go(aut, resting, vmax)

        def priority(n: _Node) -> float:
            # A*: the cost so far plus a lower bound of the rest: straight lines at the team's
            # slowest speed (cost (11) exactly, hop by hop), so consistent for every node of one team.
            if n.at is None or n.alloc is None:
                return round(n.cost, 9)
            return round(n.cost + h.get((n.state, n.at), 0.0) * self._slow_factor(n.alloc, vmax), 9)

        while heap:
            popped, _, index = heapq.heappop(heap)
            node = nodes[index]
            if node.pending and not node.refined:
                # Before its ILP: a tighter bound from the robots surely in its team (an LP, no MIP).
                tighter = self._refined_bound(nodes[node.parent], node, aut, need, bound, h, vmax, positions)
                if tighter is not None and tighter > popped:
                    self.stats.refined += 1
                    node.refined = True
                    heapq.heappush(heap, (tighter, node.hops, index))
                    continue
            if node.pending:
                # Popped at its lower bound: now solve the ILP (8) for this first task node.
                real = self._first_task(nodes[node.parent], node, aut, need, positions)
                if isinstance(real, AllocationResult):
                    last_failure = real
                elif real.key not in closed:
                    nodes.append(real)
                    heapq.heappush(heap, (priority(real), real.hops, len(nodes) - 1))
                continue
            key = node.key
            if key in closed:
                self.stats.pruned_cost += 1
                continue
            closed.add(key)
            if node.stage == _END and node.state in resting:
                # A termination node whose fleet can rest forever: the cheapest one, popped first (12).
                visits = self._visits(nodes, index, aut)
                if self._accepted(own, tuple(visits)):
                    found = self._result(formula, need, aut, nodes, index, visits, solved_before, positions, enforced)
                    refitted: RobotPlan = makespan.refit(self, found, positions)  # makespan: team for the route
                    return refitted
                self.stats.rejected_leaves += 1
            self.stats.expanded += 1
            for letter in range(len(aut.alphabet) + 1):
                for succ in aut.successors[node.state][letter]:
                    # Rule (9), with end absorbing: a run may pass acceptance before its last visit.
                    stage = min(_END, _next_stage(node.stage, succ in aut.accepting))
                    child = self._child(node, index, letter, succ, stage, aut, bound)
                    if not child.pending and child.key in closed:
                        self.stats.pruned_cost += 1
                        continue
                    nodes.append(child)
                    # Costs rounded so that float noise does not beat the shorter of two equal plans.
                    pending = h.get((child.state, aut.alphabet[child.letter - 1]), 0.0) if child.pending else 0.0
                    heapq.heappush(heap, (round(priority(child) + pending, 9), child.hops, len(nodes) - 1))
        return self._failure(formula, need, last_failure, solved_before)

    def _child(
        self, node: _Node, index: int, letter: int, succ: int, stage: int, aut: ltl.Automaton, bound: dict[str, float]
    ) -> _Node:
        if letter == ltl.VOID:
            # Idling moves nobody: the cost (10) of every robot stays J(parent).
            return _Node(succ, letter, stage, node.cost, index, node.alloc, node.at, node.hops)
        region = aut.alphabet[letter - 1]
        if node.alloc is None:
            # First task node of this branch: L_F gives the whole formula one fleet, solved
            # lazily (see ``pending``) so that an ILP is spent only on a branch that can win.
            return _Node(succ, letter, stage, node.cost + bound[region], index, None, None, node.hops + 1, True)
        cost = node.cost + self._travel(node.alloc, node.at, region, HOME)
        return _Node(succ, letter, stage, cost, index, node.alloc, region, node.hops + 1)

    def _first_task(
        self, parent: _Node, node: _Node, aut: ltl.Automaton, need: dict[str, float], positions: Positions
    ) -> _Node | AllocationResult:
        region = aut.alphabet[node.letter - 1]
        alloc = self.allocate(region, need, positions)
        if not alloc.feasible:
            return alloc
        cost = parent.cost + self._travel(alloc, None, region, positions)
        return _Node(node.state, node.letter, node.stage, cost, node.parent, alloc, region, node.hops)

    def _slow_factor(self, alloc: AllocationResult, vmax: float) -> float:
        """``vmax`` over the team's slowest speed: ``h`` (hops at ``vmax``) times it is the team's own hops."""
        if not alloc.chosen or not math.isfinite(vmax):
            return 0.0 if not alloc.chosen else 1.0
        key = alloc.chosen
        factor = self._factors.get(key)
        if factor is None:
            factor = vmax / float(self.fleet.speeds[list(key)].min())
            self._factors[key] = factor
        return factor

    def _refined_bound(
        self,
        parent: _Node,
        node: _Node,
        aut: ltl.Automaton,
        need: dict[str, float],
        bound: dict[str, float],
        h: dict[tuple[int, str], float],
        vmax: float,
        positions: Positions,
    ) -> float | None:
        """A lower bound on every plan through pending first task ``node``, from what the allocator knows of its team.

        An allocator may say, from its LP root, which robots every answer to a problem
        holds (F) and which it may hold (A ⊇ team ⊇ F): ``team_bounds``, reduced-cost
        fixing to 1 and to 0. Such a team arrives at its slowest robot's time T and drives
        the rest (``h``, straight lines at ``vmax``) at its slowest speed v, and the team
        "every robot of A with t <= T and speed >= v" covers too; so the least
        ``T + rest / v`` over speed thresholds v <= min speed of F, with T at least F's
        slowest arrival and the least T at which A's robots as fast as v cover the need,
        bounds every plan through the node (``team_makespan``). The node's real priority
        after its ILP (its team's own arrival and speed) is never below it: A* stays exact.
        """
        ask = getattr(self.allocator, "team_bounds", None)
        if ask is None:
            return None
        region = aut.alphabet[node.letter - 1]
        key = (region, tuple(sorted((c, float(a)) for c, a in need.items())), positions)
        if key in self._ilp_memo:
            return None  # the ILP is solved already: nothing to save
        times = self.start_times(region, positions)
        got = ask(AllocationProblem(self.fleet, region, times, dict(need)))
        if got is None:
            return None
        surely, possibly = (np.asarray(a, dtype=np.int64) for a in got)
        if possibly.size == 0:
            return None
        rest = h.get((node.state, region), 0.0)
        distance = rest * vmax if rest > 0 and math.isfinite(vmax) else 0.0
        if surely.size == possibly.size:  # the answer itself (memoised or settled by enumeration)
            exact = float(times[possibly].max()) + distance / float(self.fleet.speeds[possibly].min())
            return round(parent.cost + max(bound[region] + rest, exact), 9)
        column = self.fleet.column_of
        columns = [column[c] for c, a in need.items() if a > 0 and c in column]
        values = self.fleet.capabilities[np.ix_(possibly, np.asarray(columns, dtype=np.int64))]
        needs = np.array([need[self.fleet.capability_names[j]] for j in columns], dtype=float)
        least = team_makespan(
            values, needs, times[possibly], self.fleet.speeds[possibly], distance, surely_in(possibly, surely)
        )
        if least is None:
            return None
        return round(parent.cost + max(bound[region] + rest, least), 9)

    def _first_leg_bound(
        self, regions: Sequence[str], need: Mapping[str, float], positions: Positions
    ) -> tuple[dict[str, float], float]:
        """Per region, a lower bound on the first leg (10) — no covering team arrives before the
        least T such that the capable robots within T cover the need (``allocation.bottleneck``;
        at least its fastest capable robot) — and the top speed of a capable robot (no team
        moves faster)."""
        column = self.fleet.column_of  # a dict: ``names.index`` per need is quadratic at 10^4 types
        columns = [column[c] for c, a in need.items() if a > 0 and c in column]
        capable = (
            (self.fleet.capabilities[:, columns] > 0).any(axis=1) if columns else np.ones(len(self.fleet.ids), bool)
        )
        values = self.fleet.capabilities[np.ix_(capable, columns)]  # type: ignore[arg-type]  # numpy's stubs want arrays; lists of ints index fine
        needs = np.array([need[self.fleet.capability_names[j]] for j in columns], dtype=float)
        out: dict[str, float] = {}
        for region in regions:
            times = self.start_times(region, positions)[capable]
            order = np.argsort(times, kind="stable").astype(np.int64)
            least = bottleneck(values, needs, times, order) if times.size else None
            out[region] = least if least is not None else (float(times.min()) if times.size else 0.0)
        speeds = self.fleet.speeds[capable]
        return out, float(speeds.max()) if speeds.size else math.inf

    def _to_go(self, aut: ltl.Automaton, resting: frozenset[int], vmax: float) -> dict[tuple[int, str], float]:
        """h(s, at): the cheapest way from automaton state s, the fleet at ``at``, to a state that can rest.

        Straight-line hops at ``vmax`` (a relaxation of (11): the team moves at its slowest
        robot's speed), by a backward Dijkstra over (state, region); consistent, so A* with
        it stays exact. Pairs that cannot finish are absent (read as 0: never pruned by it).
        """
        regions = aut.alphabet
        centre = {r: self.world.region(r).center for r in regions}
        preds: dict[tuple[int, str], list[tuple[tuple[int, str], float]]] = {}
        for s in range(aut.num_states):
            for a in regions:
                for letter in range(len(regions) + 1):
                    y = a if letter == ltl.VOID else regions[letter - 1]
                    hop = 0.0 if y == a or vmax == math.inf else math.dist(centre[a], centre[y]) / vmax
                    for d in aut.successors[s][letter]:
                        preds.setdefault((d, y), []).append(((s, a), hop))
        best: dict[tuple[int, str], float] = {}
        heap = [(0.0, s, a) for s in resting for a in regions]
        heapq.heapify(heap)
        while heap:
            cost, s, a = heapq.heappop(heap)
            if (s, a) in best:
                continue
            best[(s, a)] = cost
            for (ps, pa), hop in preds.get((s, a), []):
                if (ps, pa) not in best:
                    heapq.heappush(heap, (cost + hop, ps, pa))
        return best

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
        enforced: tuple[SiteRule, ...] = (),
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
            rules=tuple(r.formula for r in enforced),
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


def surely_in(possibly: npt.NDArray[np.int64], surely: npt.NDArray[np.int64]) -> npt.NDArray[np.bool_]:
    """Mask over ``possibly`` of the robots in ``surely``."""
    return np.isin(possibly, surely)


def team_makespan(
    values: FloatArray,
    needs: FloatArray,
    times: FloatArray,
    speeds: FloatArray,
    distance: float,
    forced: npt.NDArray[np.bool_],
) -> float | None:
    """Least ``max_T t + distance / min_T v`` over teams T of these robots that cover ``needs`` and hold ``forced``.

    Covering is monotone, so for a speed threshold v the best team is every robot as fast
    as v up to the least time T at which they cover (and at least the forced robots'
    slowest arrival); v ranges over the speeds no faster than the slowest forced robot,
    fastest first, and the scan stops once even the least T of all plus ``distance / v``
    cannot win. None when no team covers. Needs are taken 1e-9 low, so float noise only
    lowers the bound.
    """
    low = needs - EPSILON - 1e-9
    t_floor = float(times[forced].max()) if forced.any() else 0.0
    v_cap = float(speeds[forced].min()) if forced.any() else math.inf
    order = np.argsort(times, kind="stable").astype(np.int64)
    t_all = bottleneck(values, low, times, order)
    if t_all is None:
        return None
    t_all = max(t_all, t_floor)
    if distance <= 0:
        return t_all
    best = math.inf
    for v in np.unique(speeds[speeds <= v_cap])[::-1].tolist():
        if t_all + distance / v >= best:
            break
        t = bottleneck(values, low, times, order[speeds[order] >= v])
        if t is not None:
            best = min(best, max(t, t_floor) + distance / v)
    return best if math.isfinite(best) else None


def _point(xy: FloatArray) -> tuple[float, float]:
    return float(xy[0]), float(xy[1])


def _next_stage(stage: int, accepting: bool) -> int:
    """Rule (9): pre -> suf on reaching acceptance, suf -> end on reaching it again."""
    return stage + 1 if accepting else stage


__all__ = ["AT_HOME", "HOME", "Positions", "RobotPlan", "RobotStep", "RoboticPlanningTree", "Stage", "TreeStats"]
