"""The default allocator: problem (8) solved exactly, with the solver chosen per instance.

Before any solver runs the problem is reduced without changing its optimum
(``mrta.core.allocation.reduce``). Then, per instance:

- robots that fall into a few classes of identical capability vectors: class counts are
  enumerated over sorted prefix sums (``enumerate_classes``), no solver at all;
- otherwise the covering ILP goes to ``mrta.core.cover`` (HiGHS): LP relaxation by
  sifting, reduced-cost fixing against a rounded incumbent, and a MIP over the few
  robots left, with lazily generated rows when there are thousands of capability rows.
  Measured on the hard bench families it is 20–100x faster than SCIP on the same ILPs;
- ``backend="SCIP"`` (or ``"CBC"``, ``"CP-SAT"``) builds the plain ILP in OR-Tools
  instead, with a relative gap of 0. The residue left after fixing goes to CP-SAT; the
  ``cbc`` and ``highs`` plugins send it to CBC or HiGHS's MIP instead (on the hard fleets
  CP-SAT was up to 2x faster than CBC, and CBC 3–10x faster than HiGHS).

Objectives: ``"sum"`` is the paper's (8), the summed travel time. ``"makespan"`` first
minimises the team's makespan exactly — its slowest robot's travel time to the region,
plus ``problem.tail`` driven at its slowest robot's speed (costs (10)–(11)) — and then
the summed travel time among the teams that achieve it (``allocation.makespan_bound``).

Solved problems are memoised on their content (region, needs, travel times, tail), so no
ILP is solved twice, whatever positions tuple or branch asked for it. ``time_limit_s``
bounds one solve; a result that is not proven optimal says its gap (``gap``, ``detail``
and the solver label), it is never returned silently.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import numpy as np
from ortools.linear_solver import pywraplp

from mrta.core import cover
from mrta.core.allocation import (
    AllocationProblem,
    AllocationResult,
    Reduced,
    enumerate_classes,
    infeasible,
    makespan_bound,
    reduce,
    result_for,
    shortfalls,
)
from mrta.core.errors import AllocationError
from mrta.core.hookspecs import hookimpl
from mrta.core.world import EPSILON

OBJECTIVES = ("sum", "makespan")
MEMO_SIZE = 256


class OrToolsAllocator:
    name = "ortools"

    def __init__(
        self,
        backend: str = "auto",
        fast_path: bool = True,
        reduce_problem: bool = True,
        time_limit_s: float | None = None,
        objective: str = "sum",
        mip: str = "cpsat",
    ) -> None:
        if objective not in OBJECTIVES:
            raise AllocationError(f"allocator objective {objective!r} is unknown; use one of {', '.join(OBJECTIVES)}")
        if mip not in cover.MIPS:
            raise AllocationError(f"allocator mip {mip!r} is unknown; use one of {', '.join(cover.MIPS)}")
        self.backend = backend
        self.fast_path = fast_path
        self.reduce_problem = reduce_problem
        self.time_limit_s = time_limit_s
        self.objective = objective
        self.mip = mip
        self.solved = 0  # problems actually solved (memo hits excluded)
        self.memo_hits = 0
        # Values hold the fleet too, so its id() in the key cannot be reused while the entry lives.
        self._memo: OrderedDict[tuple[Any, ...], tuple[Any, AllocationResult]] = OrderedDict()
        # Reductions and LP roots computed by ``team_bounds``, taken by the next ``solve`` of that problem.
        self._roots: OrderedDict[tuple[Any, ...], tuple[Any, Reduced, cover.Relaxation | None]] = OrderedDict()
        self._last_digest: tuple[np.ndarray, bytes] | None = None

    def warm_up(self) -> None:
        """Import the residue's solver now: a live process would otherwise pay it (0.3 s) on its first plan."""
        if self.mip == "cpsat" and self.backend == "auto":
            from ortools.sat.python import cp_model  # noqa: F401

    def _key(self, problem: AllocationProblem) -> tuple[Any, ...]:
        digest = self._digest(problem.times)
        needs = tuple(sorted((c, float(a)) for c, a in problem.required.items()))
        return (id(problem.fleet), problem.region, needs, digest, float(problem.tail))

    def solve(self, problem: AllocationProblem) -> AllocationResult:
        key = self._key(problem)
        hit = self._memo.get(key)
        if hit is not None:
            self.memo_hits += 1
            self._memo.move_to_end(key)
            return hit[1]
        return self._remember(key, problem, self._solve(problem, key))

    def _remember(self, key: tuple[Any, ...], problem: AllocationProblem, result: AllocationResult) -> AllocationResult:
        self.solved += 1
        if result.gap > 0:
            return result  # not proven optimal (a time limit): a later solve with more time may do better
        self._memo[key] = (problem.fleet, result)
        if len(self._memo) > MEMO_SIZE:
            self._memo.popitem(last=False)
        return result

    def team_bounds(self, problem: AllocationProblem) -> tuple[np.ndarray, np.ndarray] | None:
        """(surely, possibly): fleet indices in every answer ``solve(problem)`` can return, and a
        superset of every such answer; None when it cannot say.

        The summed-time objective with the default backend: the LP root of the cover and its
        first incumbent, then reduced-cost fixing (``cover.surely_chosen``,
        ``cover.possibly_chosen``) — ``solve`` never returns a cover costlier than that
        incumbent). Costs the LP only; the root is kept for the ``solve`` that follows. A
        problem the class enumeration settles is solved here outright (cheaper than the LP).
        The robotic planning tree bounds a first leg with it before spending an ILP on it.
        """
        if self.objective != "sum" or self.backend != "auto":
            return None
        key = self._key(problem)
        hit = self._memo.get(key)
        if hit is not None:
            chosen = np.asarray(hit[1].chosen, dtype=np.int64)
            return chosen, chosen
        if shortfalls(problem):
            return None
        reduced = reduce(problem, cap_classes=self.reduce_problem)
        if reduced.needs.size == 0 or not (reduced.needs > EPSILON).any():
            return None  # nothing to move: solve() answers at once
        picked = enumerate_classes(reduced) if self.fast_path else None
        if picked is not None:
            # A few classes: the exact answer costs less than an LP; solve() will find it memoised.
            result = self._remember(key, problem, result_for(problem, picked, f"{self.name}:exact-classes"))
            chosen = np.asarray(result.chosen, dtype=np.int64)
            return chosen, chosen
        root = None
        if reduced.needs.size <= cover.ROWS_AT_ONCE:  # non-empty, and something to move: checked above
            root = cover.relax(reduced.values, cover.cover_rhs(reduced.needs), reduced.times)
        self._roots[key] = (problem.fleet, reduced, root)
        if len(self._roots) > MEMO_SIZE:
            self._roots.popitem(last=False)
        if root is None:
            return None
        if cover.settled(root):  # solve() returns the root's incumbent itself
            chosen = np.sort(reduced.candidates[root.best])
            return chosen, chosen
        return reduced.candidates[cover.surely_chosen(root)], reduced.candidates[cover.possibly_chosen(root)]

    def surely_chosen(self, problem: AllocationProblem) -> np.ndarray | None:
        """Fleet indices in every allocation ``solve(problem)`` can return (``team_bounds``)."""
        got = self.team_bounds(problem)
        return None if got is None else got[0]

    def _digest(self, times: np.ndarray) -> bytes:
        """The times' content hash; remembered for the last read-only array (a planner's cache:
        ``team_bounds`` and ``solve`` of one problem hash it once)."""
        last = self._last_digest
        if last is not None and last[0] is times:
            return last[1]
        digest = hashlib.blake2b(np.ascontiguousarray(times).tobytes(), digest_size=16).digest()
        if not times.flags.writeable:  # nobody can change it under the digest
            self._last_digest = (times, digest)
        return digest

    def _solve(self, problem: AllocationProblem, key: tuple[Any, ...]) -> AllocationResult:
        if shortfalls(problem):
            return infeasible(problem, self.name)
        kept = self._roots.pop(key, None)
        reduced = kept[1] if kept is not None else reduce(problem, cap_classes=self.reduce_problem)
        root = kept[2] if kept is not None else None
        if reduced.needs.size == 0 or not (reduced.needs > EPSILON).any():
            return result_for(problem, [], f"{self.name}:trivial")
        if self.objective == "makespan":
            return self._makespan(problem, reduced)
        if self.fast_path:
            picked = enumerate_classes(reduced)
            if picked is not None:
                return result_for(problem, picked, f"{self.name}:exact-classes")
        return self._cover(problem, reduced, root=root)

    def _cover(
        self, problem: AllocationProblem, reduced: Reduced, label: str = "", root: cover.Relaxation | None = None
    ) -> AllocationResult:
        """The cover ILP over ``reduced`` with the chosen backend (``root``: its LP root, when known)."""
        if self.backend != "auto":
            return self._ilp(problem, reduced.candidates, reduced.values, reduced.needs, reduced.times)
        solution = cover.solve_cover(
            reduced.values, reduced.needs, reduced.times, self.time_limit_s, self.mip, root=root
        )
        name = f"{self.name}:{label or ('HiGHS-MIP' if self.mip == 'highs' else 'HiGHS')}"
        if not solution.feasible:
            return infeasible(problem, name, detail="HiGHS found no cover")
        result = result_for(problem, reduced.candidates[solution.chosen], name)
        if not solution.optimal:
            return _with_gap(result, solution.gap, solution.bound)
        return result

    def _makespan(self, problem: AllocationProblem, reduced: Reduced) -> AllocationResult:
        speeds = problem.fleet.speeds[reduced.candidates]
        found = makespan_bound(reduced, speeds, problem.tail)
        if found is None:
            return infeasible(problem, f"{self.name}:makespan")
        _, t, v = found
        # Every team within the bound has the least makespan; of those, the least summed time.
        inside = np.flatnonzero((reduced.times <= t) & (speeds >= v))
        sub = Reduced(
            reduced.candidates[inside],
            reduced.values[inside],
            reduced.needs,
            reduced.times[inside],
            np.unique(reduced.classes[inside], return_inverse=True)[1].reshape(-1).astype(np.int64),
        )
        if self.fast_path:
            picked = enumerate_classes(sub)
            if picked is not None:
                return result_for(problem, picked, f"{self.name}:makespan")
        return self._cover(problem, sub, label="makespan")

    def _ilp(
        self,
        problem: AllocationProblem,
        candidates: np.ndarray,
        values: np.ndarray,
        needs: np.ndarray,
        times: np.ndarray,
    ) -> AllocationResult:
        solver = pywraplp.Solver.CreateSolver(self.backend)
        if solver is None:
            raise AllocationError(f"OR-Tools has no {self.backend!r} backend in this build; try auto, SCIP or CBC")
        if self.time_limit_s is not None:
            solver.SetTimeLimit(int(self.time_limit_s * 1000))
        x = [solver.BoolVar(f"x{i}") for i in range(len(candidates))]
        # SetCoefficient is far cheaper than building Python expression sums at 10^4 robots.
        objective = solver.Objective()
        for var, t in zip(x, times.tolist(), strict=True):
            objective.SetCoefficient(var, t)
        objective.SetMinimization()
        for j, need in enumerate(needs.tolist()):
            row = solver.RowConstraint(need - EPSILON, solver.infinity(), f"cover{j}")
            column = values[:, j]
            for i in np.flatnonzero(column > 0).tolist():
                row.SetCoefficient(x[i], float(column[i]))
        params = pywraplp.MPSolverParameters()
        params.SetDoubleParam(pywraplp.MPSolverParameters.RELATIVE_MIP_GAP, 0.0)
        status = solver.Solve(params)
        label = f"{self.name}:{self.backend}"
        if status not in (pywraplp.Solver.OPTIMAL, pywraplp.Solver.FEASIBLE):
            return infeasible(problem, label, detail=f"{self.backend} status {status}")
        picked = [int(candidates[i]) for i, var in enumerate(x) if var.solution_value() > 0.5]
        result = result_for(problem, picked, label)
        if status == pywraplp.Solver.FEASIBLE:
            bound = solver.Objective().BestBound()
            return _with_gap(result, max(0.0, (result.objective - bound) / max(result.objective, EPSILON)), bound)
        return result


def _with_gap(result: AllocationResult, gap: float, bound: float) -> AllocationResult:
    """``result`` marked as not proven optimal (time limit): its gap in the label and the detail."""
    from dataclasses import replace

    return replace(
        result,
        gap=gap,
        solver=f"{result.solver} (gap {gap:.2%})",
        detail=f"not proven optimal (time limit or solver tolerance): gap {gap:.2%}, bound {bound:.6g}",
    )


def factory(**config: Any) -> OrToolsAllocator:
    return OrToolsAllocator(**config)


def makespan_factory(**config: Any) -> OrToolsAllocator:
    return OrToolsAllocator(**{"objective": "makespan", **config})


def highs_factory(**config: Any) -> OrToolsAllocator:
    """HiGHS alone: the LP and the residual MIP (the default sends the residue to CP-SAT)."""
    return OrToolsAllocator(**{"mip": "highs", **config})


def cbc_factory(**config: Any) -> OrToolsAllocator:
    """The residual MIP on CBC, the default before CP-SAT: for comparison (``mrta bench --allocator cbc``)."""
    return OrToolsAllocator(**{"mip": "cbc", **config})


@hookimpl
def register_allocators(register: Callable[..., None]) -> None:
    register("ortools", factory)
    register("makespan", makespan_factory)
    register("highs", highs_factory)
    register("cbc", cbc_factory)
