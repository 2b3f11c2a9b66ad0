"""Allocation problem (8): which robots go to a region so their capabilities cover the need.

An ``AllocationProblem`` is a binary choice per robot: minimise the summed travel time to
the region subject to, for every required capability j, the chosen robots' values of j
summing to at least the amount to move (Remark 5: a robot may have several capabilities).
Allocators are plugins (hook ``register_allocators``) with ``solve(problem)``.

This module holds what every allocator shares:

- ``reduce`` shrinks a problem without changing its optimum: robots without any required
  capability are dropped, identical constraint rows are merged (keeping the largest
  amount), and within a class of robots with identical capability vectors only the
  cheapest ``max_j ceil(need_j / value_j)`` can ever be chosen — more of them add nothing,
  since that many alone already cover every constraint the class contributes to.
- ``enumerate_classes`` solves a reduced problem exactly when robots fall into a few
  classes, by enumerating class counts over sorted prefix sums (no solver at all).
- ``shortfalls`` says what the whole fleet lacks when no allocation exists.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt

from mrta.core.fleet import Fleet, FloatArray
from mrta.core.world import EPSILON

IntArray = npt.NDArray[np.int64]

# Above this many class-count combinations the exact enumeration hands over to the ILP.
MAX_COMBINATIONS = 200_000


@dataclass(frozen=True)
class AllocationProblem:
    """Problem (8) for one region: ``times[i]`` is robot i's travel time to ``region``."""

    fleet: Fleet
    region: str
    times: FloatArray
    required: dict[str, float]
    # Path length the team drives together after reaching ``region`` (the rest of the
    # visits, at the slowest chosen robot's speed): read only by the makespan objective.
    tail: float = 0.0


@dataclass(frozen=True)
class Shortfall:
    """One capability the whole fleet cannot cover."""

    capability: str
    needed: float
    available: float

    @property
    def sentence(self) -> str:
        return f"needs {self.capability} {self.needed:g}, the fleet has {self.available:g}"


@dataclass(frozen=True)
class AllocationResult:
    feasible: bool
    chosen: tuple[int, ...]  # robot indices into the fleet, ascending
    objective: float  # summed travel time of the chosen robots, the objective of (8)
    makespan: float  # the slowest chosen robot's travel time
    solver: str
    shortfalls: tuple[Shortfall, ...] = ()
    detail: str = ""
    # Relative optimality gap: 0 when proven optimal. A time-limited solve that stops
    # early says so here, in ``detail`` and in ``solver``; it is never silent.
    gap: float = 0.0

    @property
    def message(self) -> str:
        """Why there is no allocation, in one line (empty when feasible)."""
        if self.feasible:
            return ""
        if self.shortfalls:
            return "; ".join(s.sentence for s in self.shortfalls)
        return self.detail or "no allocation covers the required capabilities"


class Allocator(Protocol):
    """What an allocator plugin's factory returns."""

    name: str

    def solve(self, problem: AllocationProblem) -> AllocationResult: ...


def shortfalls(problem: AllocationProblem) -> tuple[Shortfall, ...]:
    """Capabilities the whole fleet cannot cover, however it is allocated."""
    fleet = problem.fleet
    # One dict and one column sum: with 10^4 resource types a per-capability lookup is quadratic.
    column = {name: j for j, name in enumerate(fleet.capability_names)}
    totals = fleet.capabilities.sum(axis=0)
    out = []
    for capability, need in problem.required.items():
        if need <= EPSILON:
            continue
        j = column.get(capability)
        have = float(totals[j]) if j is not None else 0.0
        if have + EPSILON < need:
            out.append(Shortfall(capability, need, have))
    return tuple(out)


def result_for(problem: AllocationProblem, chosen: npt.ArrayLike, solver: str) -> AllocationResult:
    """An ``AllocationResult`` for ``chosen`` robots, with objective and makespan from ``times``."""
    idx = np.unique(np.asarray(chosen, dtype=np.int64))
    times = problem.times[idx]
    return AllocationResult(
        feasible=True,
        chosen=tuple(int(i) for i in idx),
        objective=float(times.sum()),
        makespan=float(times.max()) if len(idx) else 0.0,
        solver=solver,
    )


def infeasible(problem: AllocationProblem, solver: str, detail: str = "") -> AllocationResult:
    return AllocationResult(
        feasible=False,
        chosen=(),
        objective=math.inf,
        makespan=math.inf,
        solver=solver,
        shortfalls=shortfalls(problem),
        detail=detail,
    )


def covers(problem: AllocationProblem, chosen: tuple[int, ...]) -> bool:
    """Do ``chosen`` robots cover every required capability?"""
    idx = list(chosen)
    return all(float(problem.fleet.column(c)[idx].sum()) + EPSILON >= need for c, need in problem.required.items())


@dataclass(frozen=True)
class Reduced:
    """An equivalent smaller problem: candidates (fleet indices), their values, the needs."""

    candidates: IntArray  # (k,) fleet indices
    values: FloatArray  # (k, m) capability values of the candidates on the kept constraints
    needs: FloatArray  # (m,)
    times: FloatArray  # (k,)
    classes: IntArray  # (k,) class id of each candidate (identical capability vectors)
    dropped_rows: int = 0
    notes: list[str] = field(default_factory=list)


def reduce(problem: AllocationProblem, cap_classes: bool = True) -> Reduced:
    """Shrink ``problem`` to an equivalent one (same optimum); see the module docstring."""
    required = {c: a for c, a in problem.required.items() if a > EPSILON}
    fleet = problem.fleet
    names = list(required)
    if names:
        column = {name: j for j, name in enumerate(fleet.capability_names)}
        cols = [column.get(c, -1) for c in names]
        matrix = np.zeros((len(fleet), len(names)))
        present = [k for k, j in enumerate(cols) if j >= 0]
        if present:
            matrix[:, present] = fleet.capabilities[:, [cols[k] for k in present]]
    else:
        matrix = np.zeros((len(fleet), 0))
    needs = np.array([required[c] for c in names], dtype=float)
    # Robots with none of the required capabilities cannot help and cost time.
    helpful = np.flatnonzero((matrix > 0).any(axis=1)) if names else np.zeros(0, dtype=np.int64)
    values = matrix[helpful]
    # Identical constraint rows (same coefficient on every helpful robot): keep the largest need.
    dropped = 0
    if values.shape[1] > 1:
        rows = np.ascontiguousarray(values.T)
        inverse = _row_classes(rows)
        first = np.full(int(inverse.max()) + 1, -1, dtype=np.int64)
        first[inverse[::-1]] = np.arange(inverse.size)[::-1]  # the first row of each group
        merged = np.full(first.size, -np.inf)
        np.maximum.at(merged, inverse, needs)
        dropped = values.shape[1] - first.size
        values, needs = np.ascontiguousarray(rows[first].T), merged
    times = problem.times[helpful]
    if len(helpful) == 0:
        return Reduced(helpful.astype(np.int64), values, needs, times, np.zeros(0, dtype=np.int64), dropped)
    classes = _row_classes(values)
    if cap_classes:
        kept = _class_caps(values, needs, times, classes)
        helpful, values, times, classes = helpful[kept], values[kept], times[kept], classes[kept]
    return Reduced(helpful.astype(np.int64), values, needs, times, classes, dropped)


def _row_classes(values: FloatArray) -> IntArray:
    """Class id per row, equal for identical rows (ids 0 … C-1).

    Few columns: one lexsort (ids in lexicographic order, as ``np.unique(axis=0)``, 3x
    faster). Many columns (10^4 resource types): a dictionary on each row's bytes, since a
    lexsort over 10^4 keys costs more than hashing the rows.
    """
    if values.shape[1] > 16:
        ids: dict[bytes, int] = {}
        data = np.ascontiguousarray(values)
        return np.fromiter(
            (ids.setdefault(row.tobytes(), len(ids)) for row in data), dtype=np.int64, count=data.shape[0]
        )
    order = np.lexsort(values.T[::-1]) if values.shape[1] else np.arange(values.shape[0])
    ordered = values[order]
    new = np.ones(values.shape[0], dtype=bool)
    if values.shape[0] > 1:
        new[1:] = (ordered[1:] != ordered[:-1]).any(axis=1)
    classes = np.empty(values.shape[0], dtype=np.int64)
    classes[order] = np.cumsum(new) - 1
    return classes


def _class_caps(values: FloatArray, needs: FloatArray, times: FloatArray, classes: IntArray) -> IntArray:
    """Indices kept by the class cap: per class, its ``max_j ceil(need_j / value_j)`` cheapest.

    Vectorised: one sort by (class, time, index) and a rank within each class, so a fleet in
    which every robot is its own class costs O(n log n), not a pass over the fleet per class.
    """
    n = classes.size
    order = np.lexsort((np.arange(n), times, classes))
    sorted_classes = classes[order]
    starts = np.flatnonzero(np.concatenate(([True], sorted_classes[1:] != sorted_classes[:-1])))
    vectors = values[order[starts]]  # one capability vector per class
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(vectors > 0, np.ceil(needs / np.where(vectors > 0, vectors, 1.0) - 1e-9), 0.0)
    bound = ratio.max(axis=1).astype(np.int64)
    rank = np.arange(n) - np.repeat(starts, np.diff(np.append(starts, n)))
    return np.sort(order[rank < bound[np.searchsorted(starts, np.arange(n), side="right") - 1]])


def enumerate_classes(reduced: Reduced, limit: int = MAX_COMBINATIONS) -> IntArray | None:
    """Exact optimum of a reduced problem by enumerating how many robots each class sends.

    Within a class all robots are interchangeable except for time, so sending k of them
    means sending the k cheapest: the cost of k is a prefix sum of sorted times. Returns
    fleet indices of the optimum, an empty array when nothing is needed, or ``None`` when
    there are too many combinations (or none is feasible; the caller then asks the ILP,
    which reports infeasibility properly).
    """
    if reduced.needs.size == 0 or not (reduced.needs > EPSILON).any():
        return np.zeros(0, dtype=np.int64)
    n_classes = int(reduced.classes.max()) + 1 if reduced.classes.size else 0
    if n_classes == 0:
        return None
    members: list[IntArray] = []
    prefix: list[FloatArray] = []
    vectors = np.zeros((n_classes, reduced.needs.size))
    total = 1
    for c in range(n_classes):
        idx = np.flatnonzero(reduced.classes == c)
        idx = idx[np.lexsort((idx, reduced.times[idx]))]
        members.append(idx)
        prefix.append(np.concatenate(([0.0], np.cumsum(reduced.times[idx]))))
        vectors[c] = reduced.values[idx[0]]
        total *= len(idx) + 1
        if total > limit:
            return None
    grids = np.array(list(itertools.product(*[range(len(m) + 1) for m in members])), dtype=np.int64)
    supplied = grids @ vectors  # (combos, m)
    ok = (supplied + EPSILON >= reduced.needs).all(axis=1)
    if not ok.any():
        return None
    cost = np.zeros(len(grids))
    for c in range(n_classes):
        cost += prefix[c][grids[:, c]]
    cost[~ok] = np.inf
    best = grids[int(np.argmin(cost))]
    picked = [members[c][: best[c]] for c in range(n_classes)]
    local = np.concatenate(picked) if picked else np.zeros(0, dtype=np.int64)
    return reduced.candidates[local]


# --- the makespan objective ----------------------------------------------------------------
def bottleneck(values: FloatArray, needs: FloatArray, times: FloatArray, order: IntArray) -> float | None:
    """The least T such that the robots of ``order`` (sorted by time) with time <= T cover every row."""
    if needs.size == 0 or not (needs > EPSILON).any():
        return 0.0
    if order.size == 0:
        return None
    supplied = np.cumsum(values[order], axis=0) + EPSILON >= needs  # (k, m)
    if not supplied[-1].all():
        return None
    first = supplied.argmax(axis=0)  # per row, the first prefix that covers it
    return float(times[order[int(first.max())]])


def makespan_bound(reduced: Reduced, speeds: FloatArray, tail: float) -> tuple[float, float, float] | None:
    """Exact least makespan ``max_i t_i + tail / min_i v_i`` over covering teams: (makespan, T, v).

    A team's makespan depends only on its slowest travel time T and its slowest speed v,
    and covering is monotone (adding robots never uncovers a row), so the best team with
    thresholds (T, v) is "every robot with t <= T and speed >= v". For each speed
    threshold, fastest first, the least covering T is a prefix search over the robots
    sorted by time; the scan stops once even the whole fleet's T plus ``tail / v``
    cannot beat the best found. Without a tail (or with one speed) it is one prefix search.
    """
    order = np.lexsort((np.arange(reduced.times.size), reduced.times)).astype(np.int64)
    t_all = bottleneck(reduced.values, reduced.needs, reduced.times, order)
    if t_all is None:
        return None
    if tail <= 0 or speeds.size == 0 or np.ptp(speeds) == 0:
        v = float(speeds.min()) if speeds.size else 1.0
        return t_all + (tail / v if tail > 0 else 0.0), t_all, v
    best: tuple[float, float, float] | None = None
    for v in np.unique(speeds)[::-1].tolist():
        if best is not None and t_all + tail / v >= best[0]:
            break  # slower thresholds only add to the tail
        t = bottleneck(reduced.values, reduced.needs, reduced.times, order[speeds[order] >= v])
        if t is not None and (best is None or t + tail / v < best[0]):
            best = (t + tail / v, t, v)
    return best
