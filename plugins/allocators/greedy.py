"""A greedy baseline for problem (8): cheapest travel time per unit of still-needed capability first.

Always feasible when the fleet can cover the need at all, never better than the ILP;
useful as a comparison and when no solver is installed.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from mrta.core.allocation import AllocationProblem, AllocationResult, infeasible, reduce, result_for, shortfalls
from mrta.core.hookspecs import hookimpl
from mrta.core.world import EPSILON


class GreedyAllocator:
    name = "greedy"

    def solve(self, problem: AllocationProblem) -> AllocationResult:
        if shortfalls(problem):
            return infeasible(problem, self.name)
        reduced = reduce(problem, cap_classes=False)
        remaining = reduced.needs.astype(float).copy()
        free = np.ones(len(reduced.candidates), dtype=bool)
        picked: list[int] = []
        while (remaining > EPSILON).any():
            # Fraction of the remaining need each robot would still cover, summed over capabilities.
            useful = np.minimum(reduced.values, np.maximum(remaining, 0.0)) / np.maximum(reduced.needs, EPSILON)
            gain = useful.sum(axis=1)
            gain[~free] = 0.0
            if not (gain > EPSILON).any():
                return infeasible(problem, self.name, detail="greedy ran out of useful robots")
            ratio = np.where(gain > EPSILON, reduced.times / np.maximum(gain, EPSILON), np.inf)
            best = int(np.argmin(ratio))
            free[best] = False
            picked.append(best)
            remaining = remaining - reduced.values[best]
        return result_for(problem, reduced.candidates[picked], self.name)


def factory(**config: Any) -> GreedyAllocator:
    return GreedyAllocator(**config)


@hookimpl
def register_allocators(register: Callable[..., None]) -> None:
    register("greedy", factory)
