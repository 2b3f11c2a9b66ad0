"""The resource planning tree Tree^M (section III-A, Alg. 1): verify the environment LTL.

A node is (automaton state s, task state q, stage g, cost J, the resource state along its
branch). Task state q_0 is the void letter (nothing inspected); q_i inspects the region
bound to ``pi_i``. Children are every (s', q') with (s, L(q'), s') a transition, minus
automaton states already on the branch in the same stage (Γ(v).s, repeated-state
pruning) unless the stage changes. Stages follow rule (3)–(5): pre, suf^1 … suf^{n_s},
end, advancing each time an accepting state is reached. Costs follow (2): every step
costs c_v, plus J^A when the inspected region breaks its thresholds and a repair runs.

Pruning (the paper's three rules):
  (i)   cost-based: of nodes with the same automaton state and stage, only the cheapest
        is expanded. The search is best-first by cost, so that is the first one popped;
        later ones are dropped. This bounds the tree as in the paper's complexity (13).
  (ii)  termination: a node whose stage is ``end`` is never expanded; the first one
        popped is the cheapest lasso and ends the search.
  (iii) repeated state: a child whose automaton state is in Γ(v).s with an unchanged
        stage is dropped.

Repairs run when a child is expanded, not when it is generated: a child whose region is
broken enters the heap at its parent's cost plus c_v (a lower bound, J^A >= 0) and is
repaired when popped, then pushed back at its true cost with the same tie-break. The
order of expansions is the one eager repairs give, but a child whose (s, g) is closed
first is never repaired (K repairs for K broken regions instead of 2K - 1).

A violated region calls ``repair(state, region, positions)`` (Alg. 1 line 9: the Robot
Module returns the updated resources *and* the updated robot system). The branch state is
therefore the resources and the robot positions: ``Positions`` lists (robot index,
region) for every robot that has moved off its home position — robots only ever stand at
home or at a region centre, so that tuple is exact and compact. After a repair its
allocated robots stand at the last region of their visit sequence (``Repair.moved``),
the others stay where they were, and the next repair on that branch allocates from
there. Each child gets its own resources and positions; a parent's are never mutated, so
sibling branches never see each other's moves.

Repairs are memoised by the region, the resource values the repair can read (its own
readings, and those of the suppliers, converters and acceptors of the broken
resources) and the positions of the robots that moved. A two-argument callback
``repair(state, region)`` cannot read positions: it is called without them and memoised
without them. A repair may be *pending* (live monitor): it carries an estimated cost and
the state is treated as restored, so the search finds the path and reports the
violations on it without dispatching anything.
"""

from __future__ import annotations

import enum
import heapq
import inspect
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from mrta.core import ltl
from mrta.core.issue import Issue, State, describe
from mrta.core.logistics import site_index
from mrta.core.world import World

StateDict = dict[str, dict[str, float]]
# Robots that stand off their home position: (fleet index, region id), ascending by index.
# The empty tuple is the whole fleet at home.
Positions = tuple[tuple[int, str], ...]
HOME: Positions = ()


def move(positions: Positions, moved: Iterable[tuple[int, str]]) -> Positions:
    """``positions`` with the ``moved`` robots now standing at their regions (a new tuple)."""
    moved = tuple(moved)
    if not moved:
        return positions
    where = dict(positions)
    where.update(moved)
    return tuple(sorted(where.items()))


class Stage(enum.Enum):
    """State stages G = {pre, suf^1, …, suf^{n_s}, end}; suffix stages carry their index."""

    PREFIX = "pre"
    SUFFIX = "suf"
    END = "end"


def stage_kind(g: int, suffix_cycles: int) -> Stage:
    if g == 0:
        return Stage.PREFIX
    return Stage.END if g > suffix_cycles else Stage.SUFFIX


def stage_label(g: int, suffix_cycles: int) -> str:
    """``pre``, ``suf1`` … ``suf{n_s}`` (just ``suf`` when n_s = 1), ``end``."""
    kind = stage_kind(g, suffix_cycles)
    if kind is Stage.SUFFIX and suffix_cycles > 1:
        return f"suf{g}"
    return kind.value


def next_stage(g: int, accepting: bool, suffix_cycles: int) -> int:
    """Rule (3): advance one stage on reaching an accepting state (suf^{n_s} -> end)."""
    return min(g + 1, suffix_cycles + 1) if accepting else g


def partition(stages: list[int], suffix_cycles: int) -> dict[str, list[int]]:
    """Backtracking partition (6): node i >= 1 belongs to its parent's stage; the root to pre."""
    out: dict[str, list[int]] = {stage_label(g, suffix_cycles): [] for g in range(suffix_cycles + 1)}
    for i in range(len(stages)):
        owner = 0 if i == 0 else stages[i - 1]
        out[stage_label(owner, suffix_cycles)].append(i)
    return out


@dataclass(frozen=True)
class Repair:
    """What a repair does to one branch: its cost J^A and the resource amounts it sets."""

    region: str
    cost: float
    changes: dict[str, dict[str, float]]  # region -> resource -> new amount
    issue: Issue | None = None
    pending: bool = False  # estimated, not executed (live monitor mode)
    detail: Any = None  # what produced it (``mrta.core.solve.RepairRecord`` offline)
    # Where the allocated robots stand afterwards: (fleet index, last region visited).
    moved: tuple[tuple[int, str], ...] = ()


# ``repair(state, region)`` or ``repair(state, region, positions)``.
RepairFn = Callable[..., "Repair | None"]


def reads_positions(fn: Callable[..., Any]) -> bool:
    """Whether ``fn`` takes the branch's robot positions: a third positional or a ``positions`` parameter."""
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return False
    positional = 0
    for p in params:
        if p.name == "positions" or p.kind is inspect.Parameter.VAR_POSITIONAL:
            return True
        if p.kind in (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD):
            positional += 1
    return positional >= 3


def assume_restored(world: World, estimate: float = 0.0) -> RepairFn:
    """A repair callback for the live monitor: every violation becomes a pending repair.

    The state is treated as restored (each broken resource set to its threshold) at the
    ``estimate`` cost, so the search finds the lasso and the monitor can publish the
    violations on it instead of executing anything here.
    """

    def repair(state: State, region: str) -> Repair | None:
        issue = describe(world, state, region)
        if issue is None:
            return None
        thresholds = world.region(region).thresholds
        changes = {region: {r: abs(thresholds[r]) for r in issue.broken}}
        return Repair(region=region, cost=estimate, changes=changes, issue=issue, pending=True)

    return repair


def involved_key(world: World, state: State, region: str) -> tuple[Any, ...]:
    """The resource values a repair at ``region`` can read: the memo key of repairs."""
    held = state.get(region, {})
    reg = world.region(region)
    index = site_index(world)
    cells: list[tuple[str, str, float]] = [(region, r, float(held.get(r, 0.0))) for r in sorted(reg.thresholds)]
    for resource in sorted(reg.violations(held)):
        for s in index.suppliers_of(resource):
            cells.append((s.region, resource, float(state.get(s.region, {}).get(resource, 0.0))))
        for c in index.converters_to(resource):
            cells.append((c.region, c.input, float(state.get(c.region, {}).get(c.input, 0.0))))
        for a in index.acceptors_of(resource):
            cells.append((a.region, resource, float(state.get(a.region, {}).get(resource, 0.0))))
    return (region, tuple(cells))


@dataclass(frozen=True)
class PathNode:
    state: int  # automaton state
    proposition: str | None  # environment proposition inspected (None: void q_0)
    region: str | None
    stage: str  # the node's own stage g
    cost: float


@dataclass
class SearchStats:
    expanded: int = 0
    generated: int = 0
    pruned_cost: int = 0
    pruned_repeated: int = 0
    pruned_unrepaired: int = 0
    repair_calls: int = 0
    repair_memo_hits: int = 0


@dataclass(frozen=True)
class ResourcePlan:
    satisfied: bool
    path: tuple[PathNode, ...]
    stages: dict[str, list[int]]
    repairs: tuple[Repair, ...]  # in path order
    cost: float
    final: StateDict
    suffix_cycles: int
    stats: SearchStats = field(default_factory=SearchStats)
    failures: tuple[str, ...] = ()
    positions: Positions = ()  # where the robots stand at the end of the chosen branch

    repaired_at: tuple[int, ...] = ()  # path index of each repair, same order as ``repairs``

    @property
    def violations(self) -> list[tuple[int, Repair]]:
        """(path index, repair) for every repaired node: what the live monitor publishes."""
        return list(zip(self.repaired_at, self.repairs, strict=True))


@dataclass
class _Node:
    state: int
    letter: int
    stage: int
    cost: float
    parent: int
    resources: StateDict
    positions: Positions
    repair: Repair | None
    gamma: frozenset[int]
    # A broken region not yet repaired: the child was generated at its parent's cost plus
    # c_v (a lower bound, J^A >= 0) and the repair runs only when it is popped.
    unrepaired: str | None = None


class ResourcePlanningTree:
    """Tree^M over one world: ``search()`` returns the cheapest verified lasso and its repairs."""

    def __init__(
        self,
        world: World,
        repair: RepairFn | None = None,
        suffix_cycles: int | None = None,
        verification_cost: float | None = None,
        formula: str | None = None,
    ) -> None:
        env = world.environment
        self.world = world
        self.repair_fn = repair
        self.repair_reads_positions = repair is not None and reads_positions(repair)
        self.suffix_cycles = env.suffix_cycles if suffix_cycles is None else suffix_cycles
        self.verification_cost = env.verification_cost if verification_cost is None else verification_cost
        self.automaton = ltl.translate(formula or env.ltl, sorted(env.propositions))
        self.stats = SearchStats()
        self.failures: list[str] = []
        self._memo: dict[tuple[Any, ...], Repair | None] = {}

    def _region_of(self, letter: int) -> str | None:
        prop = self.automaton.proposition_of(letter)
        return None if prop is None else self.world.region_of_proposition[prop]

    def memo_key(self, resources: State, positions: Positions, region: str) -> tuple[Any, ...]:
        """The memo key of a repair: ``involved_key`` and, if the repair reads them, the positions."""
        key = involved_key(self.world, resources, region)
        return (key, positions) if self.repair_reads_positions else key

    def _inspect(
        self, resources: StateDict, positions: Positions, region: str
    ) -> tuple[float, StateDict, Positions, Repair | None] | None:
        """CheckResource: (extra cost J^A, branch state and positions after, repair) or None when unrepairable."""
        reg = self.world.region(region)
        if not reg.violations(resources.get(region, {})):
            return 0.0, resources, positions, None
        if self.repair_fn is None:
            self.failures.append(f"{region} breaks its thresholds and no repair is available")
            return None
        key = self.memo_key(resources, positions, region)
        if key in self._memo:
            self.stats.repair_memo_hits += 1
            repair = self._memo[key]
        else:
            self.stats.repair_calls += 1
            if self.repair_reads_positions:
                repair = self.repair_fn(resources, region, positions)
            else:
                repair = self.repair_fn(resources, region)
            self._memo[key] = repair
        if repair is None:
            return None
        after = dict(resources)
        for rid, cells in repair.changes.items():
            after[rid] = {**resources.get(rid, {}), **cells}
        if reg.violations(after.get(region, {})):
            # Same memo key, same outcome: the repair does not restore the region.
            self.failures.append(f"the repair at {region} leaves {reg.violations(after.get(region, {}))}")
            return None
        return repair.cost, after, move(positions, repair.moved), repair

    def _repair_popped(self, node: _Node) -> bool:
        """Run the deferred repair of a popped child; False when the region cannot be repaired."""
        assert node.unrepaired is not None
        inspected = self._inspect(node.resources, node.positions, node.unrepaired)
        node.unrepaired = None
        if inspected is None:
            return False
        extra, node.resources, node.positions, node.repair = inspected
        node.cost += extra
        return True

    def search(self, state: State | None = None, positions: Positions = HOME) -> ResourcePlan:
        """Best-first search from ``state`` (default: the world's) with the robots at ``positions``."""
        aut = self.automaton
        n_s = self.suffix_cycles
        end = n_s + 1
        start: StateDict = self.world.initial_state() if state is None else {r: dict(v) for r, v in state.items()}
        root = _Node(aut.initial, ltl.VOID, 0, 0.0, -1, start, tuple(positions), None, frozenset({aut.initial}))
        nodes = [root]
        heap: list[tuple[float, int]] = [(0.0, 0)]
        closed: set[tuple[int, int]] = set()
        while heap:
            _, index = heapq.heappop(heap)
            node = nodes[index]
            if node.unrepaired is not None:
                if (node.state, node.stage) in closed and node.stage != end:
                    self.stats.pruned_cost += 1  # (i): never repaired, a cheaper (s, g) was expanded
                    continue
                if not self._repair_popped(node):
                    self.stats.pruned_unrepaired += 1
                    continue
                heapq.heappush(heap, (node.cost, index))  # its true cost; same index, same tie-break
                continue
            if node.stage == end:
                return self._result(nodes, index, satisfied=True)
            if (node.state, node.stage) in closed:
                self.stats.pruned_cost += 1  # (i): a cheaper node with this (s, g) was expanded
                continue
            closed.add((node.state, node.stage))
            self.stats.expanded += 1
            for letter in range(len(aut.alphabet) + 1):
                for succ in aut.successors[node.state][letter]:
                    stage = next_stage(node.stage, succ in aut.accepting, n_s)
                    if stage == node.stage and succ in node.gamma:
                        self.stats.pruned_repeated += 1  # (iii)
                        continue
                    if (succ, stage) in closed:
                        self.stats.pruned_cost += 1  # (i)
                        continue
                    region = self._region_of(letter)
                    cost = node.cost + self.verification_cost
                    # Repairs run at expansion, not generation: a broken child waits in the heap
                    # at a lower bound of its cost, and most are never popped (K repairs, not 2K - 1).
                    broken = region is not None and bool(
                        self.world.region(region).violations(node.resources.get(region, {}))
                    )
                    gamma = node.gamma | {succ} if stage == node.stage else frozenset({succ})
                    child = _Node(succ, letter, stage, cost, index, node.resources, node.positions, None, gamma)
                    child.unrepaired = region if broken else None
                    nodes.append(child)
                    self.stats.generated += 1
                    heapq.heappush(heap, (cost, len(nodes) - 1))
        return self._result(nodes, 0, satisfied=False)

    def _result(self, nodes: list[_Node], index: int, satisfied: bool) -> ResourcePlan:
        branch: list[int] = []
        i = index
        while i >= 0:
            branch.append(i)
            i = nodes[i].parent
        branch.reverse()
        n_s = self.suffix_cycles
        path = tuple(
            PathNode(
                state=nodes[i].state,
                proposition=self.automaton.proposition_of(nodes[i].letter),
                region=self._region_of(nodes[i].letter),
                stage=stage_label(nodes[i].stage, n_s),
                cost=nodes[i].cost,
            )
            for i in branch
        )
        repaired_at = tuple(k for k, i in enumerate(branch) if nodes[i].repair is not None)
        repairs = tuple(r for r in (nodes[i].repair for i in branch) if r is not None)
        if not satisfied:
            path, repairs, repaired_at = path[:1], (), ()
        return ResourcePlan(
            satisfied=satisfied,
            path=path,
            stages=partition([nodes[i].stage for i in branch], n_s) if satisfied else {},
            repairs=repairs,
            cost=nodes[index].cost if satisfied else math.inf,
            final={r: dict(v) for r, v in nodes[index].resources.items()},
            suffix_cycles=n_s,
            stats=self.stats,
            failures=tuple(dict.fromkeys(self.failures)),
            positions=nodes[index].positions,
            repaired_at=repaired_at,
        )


__all__ = [
    "HOME",
    "PathNode",
    "Positions",
    "Repair",
    "RepairFn",
    "ResourcePlan",
    "ResourcePlanningTree",
    "SearchStats",
    "Stage",
    "assume_restored",
    "involved_key",
    "move",
    "next_stage",
    "partition",
    "reads_positions",
    "stage_label",
]
