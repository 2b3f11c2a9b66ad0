"""Allocation (8): exact fast path vs the ILP, greedy vs the ILP, multi-capability, infeasibility."""

from __future__ import annotations

import numpy as np
import pytest

from mrta.core import registry
from mrta.core.allocation import AllocationProblem, covers, reduce
from mrta.core.fleet import Fleet


def make_fleet(caps: np.ndarray, names: tuple[str, ...], seed: int = 0) -> Fleet:
    rng = np.random.default_rng(seed)
    n = caps.shape[0]
    return Fleet(
        ids=tuple(f"r{i}" for i in range(n)),
        classes=("robot",) * n,
        positions=rng.uniform(0, 10, (n, 2)),
        speeds=rng.uniform(0.5, 1.5, n),
        capability_names=names,
        capabilities=caps.astype(float),
    )


def random_problem(seed: int, classes: bool) -> AllocationProblem:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(4, 14))
    names = ("carry_a", "carry_b", "carry_c")
    if classes:
        kinds = rng.integers(0, 4, size=(3, 3)) * (rng.random((3, 3)) < 0.7)
        caps = kinds[rng.integers(0, 3, size=n)]
    else:
        caps = rng.integers(0, 5, size=(n, 3)) * (rng.random((n, 3)) < 0.6)
    fleet = make_fleet(caps, names, seed)
    totals = caps.sum(axis=0)
    required = {c: float(max(1, int(t * rng.uniform(0.2, 0.8)))) for c, t in zip(names, totals, strict=True) if t > 0}
    return AllocationProblem(fleet, "p1", fleet.travel_times((5.0, 5.0)), required)


def brute_force(problem: AllocationProblem) -> float:
    n = len(problem.fleet)
    best = np.inf
    for mask in range(1 << n):
        chosen = tuple(i for i in range(n) if mask >> i & 1)
        if covers(problem, chosen):
            best = min(best, float(problem.times[list(chosen)].sum()))
    return best


@pytest.mark.parametrize("seed", range(12))
def test_exact_fast_path_equals_ilp_and_brute_force(seed: int) -> None:
    problem = random_problem(seed, classes=True)
    fast = registry.create("allocator", "ortools").solve(problem)
    ilp = registry.create("allocator", "ortools", backend="SCIP", fast_path=False, reduce_problem=False).solve(problem)
    assert fast.feasible == ilp.feasible
    if fast.feasible:
        assert fast.solver.endswith("exact-classes")
        assert ilp.solver.endswith("SCIP")
        assert fast.objective == pytest.approx(ilp.objective, abs=1e-6)
        assert fast.objective == pytest.approx(brute_force(problem), abs=1e-6)
        assert covers(problem, fast.chosen)


@pytest.mark.parametrize("seed", range(8))
def test_greedy_feasible_but_never_better_than_ilp(seed: int) -> None:
    problem = random_problem(100 + seed, classes=False)
    ilp = registry.create("allocator", "ortools", fast_path=False).solve(problem)
    greedy = registry.create("allocator", "greedy").solve(problem)
    assert greedy.feasible == ilp.feasible
    if ilp.feasible:
        assert covers(problem, greedy.chosen)
        assert greedy.objective >= ilp.objective - 1e-9
        assert ilp.objective == pytest.approx(brute_force(problem), abs=1e-6)


def test_multi_capability_needs_every_row() -> None:
    # Robot 0 is fast but carries only water; the reagent row forces robot 2 in (Remark 5).
    caps = np.array([[5, 0], [0, 0], [3, 4], [0, 2]])
    fleet = make_fleet(caps, ("carry_reagent", "carry_water")[::-1])
    times = np.array([1.0, 0.5, 4.0, 9.0])
    problem = AllocationProblem(fleet, "p3", times, {"carry_water": 5.0, "carry_reagent": 4.0})
    result = registry.create("allocator", "ortools", fast_path=False).solve(problem)
    assert result.feasible and result.chosen == (0, 2)
    assert result.objective == pytest.approx(5.0) and result.makespan == pytest.approx(4.0)
    only_water = AllocationProblem(fleet, "p3", times, {"carry_water": 5.0})
    assert registry.create("allocator", "ortools").solve(only_water).chosen == (0,)


def test_infeasibility_names_need_and_fleet_total() -> None:
    fleet = make_fleet(np.array([[4, 1], [3, 0]]), ("carry_reagent", "carry_water"))
    problem = AllocationProblem(fleet, "p1", np.ones(2), {"carry_water": 12.0, "carry_reagent": 5.0})
    for name in ("ortools", "greedy"):
        result = registry.create("allocator", name).solve(problem)
        assert not result.feasible and result.chosen == ()
        assert [(s.capability, s.needed, s.available) for s in result.shortfalls] == [("carry_water", 12.0, 1.0)]
        assert result.message == "needs carry_water 12, the fleet has 1"


def test_reduce_drops_useless_robots_and_duplicate_rows() -> None:
    # 3 groups x 10 robots carrying 50 resource types equally: 50 rows collapse to one.
    names = tuple(f"carry_r{k}" for k in range(50))
    caps = np.repeat(np.array([[1.0], [2.0], [3.0], [0.0]]), [10, 10, 10, 5], axis=0) * np.ones((35, 50))
    fleet = make_fleet(caps, names)
    required = {n: 3.0 + (k % 3) for k, n in enumerate(names)}
    problem = AllocationProblem(fleet, "p7", fleet.travel_times((1.0, 1.0)), required)
    reduced = reduce(problem)
    assert reduced.needs.tolist() == [5.0] and reduced.dropped_rows == 49
    assert set(reduced.candidates.tolist()) <= set(range(30))  # the five empty robots are gone
    # Per class only ceil(5 / value) robots can matter: 5 + 3 + 2.
    assert len(reduced.candidates) == 10
    fast = registry.create("allocator", "ortools").solve(problem)
    ilp = registry.create("allocator", "ortools", fast_path=False, reduce_problem=False).solve(problem)
    assert fast.objective == pytest.approx(ilp.objective, abs=1e-6)
