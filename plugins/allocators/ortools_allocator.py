"""The default allocator: problem (8) as an ILP in OR-Tools, with an exact fast path.

SCIP through ``pywraplp`` is the default backend: on these set-cover-like instances it
was ~15x faster than CP-SAT at 15,000 robots (measured: 1.1 s against 18 s for one
capability), and CBC is no faster while being less robust on multi-capability rows.

Before any model is built the problem is reduced without changing its optimum
(``mrta.core.allocation.reduce``); when the remaining robots fall into a few classes of
identical capability vectors the optimum is found by enumerating class counts over
sorted prefix sums, and no solver runs at all. The tests check this path against the
plain ILP on random instances.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from ortools.linear_solver import pywraplp

from mrta.core.allocation import (
    AllocationProblem,
    AllocationResult,
    enumerate_classes,
    infeasible,
    reduce,
    result_for,
    shortfalls,
)
from mrta.core.errors import AllocationError
from mrta.core.hookspecs import hookimpl
from mrta.core.world import EPSILON


class OrToolsAllocator:
    name = "ortools"

    def __init__(
        self,
        backend: str = "SCIP",
        fast_path: bool = True,
        reduce_problem: bool = True,
        time_limit_s: float | None = None,
    ) -> None:
        self.backend = backend
        self.fast_path = fast_path
        self.reduce_problem = reduce_problem
        self.time_limit_s = time_limit_s

    def solve(self, problem: AllocationProblem) -> AllocationResult:
        if shortfalls(problem):
            return infeasible(problem, self.name)
        reduced = reduce(problem, cap_classes=self.reduce_problem)
        if self.fast_path:
            picked = enumerate_classes(reduced)
            if picked is not None:
                return result_for(problem, picked, f"{self.name}:exact-classes")
        if reduced.needs.size == 0 or not (reduced.needs > EPSILON).any():
            return result_for(problem, [], f"{self.name}:trivial")
        return self._ilp(problem, reduced.candidates, reduced.values, reduced.needs, reduced.times)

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
            raise AllocationError(f"OR-Tools has no {self.backend!r} backend in this build; try SCIP or CBC")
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
        status = solver.Solve()
        label = f"{self.name}:{self.backend}"
        if status not in (pywraplp.Solver.OPTIMAL, pywraplp.Solver.FEASIBLE):
            return infeasible(problem, label, detail=f"{self.backend} status {status}")
        picked = [int(candidates[i]) for i, var in enumerate(x) if var.solution_value() > 0.5]
        return result_for(problem, picked, label)


def factory(**config: Any) -> OrToolsAllocator:
    return OrToolsAllocator(**config)


@hookimpl
def register_allocators(register: Callable[..., None]) -> None:
    register("ortools", factory)
