"""Issue 11 and 12.3: exact allocation on the hard families, the makespan objective, the GF automaton.

Every check compares against something independent: the plain ILP (SCIP over every robot,
no reduction, relative gap 0), brute force over subsets, or Spot's own translation.
"""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
import spot
from ortools.linear_solver import pywraplp

from mrta.core import cover, ltl, registry
from mrta.core.allocation import AllocationProblem, covers, reduce
from mrta.core.fleet import Fleet, fleet_of
from mrta.core.loader import load_world
from mrta.core.resource_tree import ResourcePlanningTree
from mrta.core.robot_tree import RoboticPlanningTree
from mrta.core.solve import Solver, make_inference, solve
from mrta.core.world import EPSILON
from mrta.runtime.bench import hard as hard_bench
from mrta.runtime.bench import instances, paper


def plain_ilp(problem: AllocationProblem) -> float:
    """Problem (8) as one SCIP ILP over every robot of the fleet: no reduction, no fixing, gap 0."""
    fleet = problem.fleet
    solver = pywraplp.Solver.CreateSolver("SCIP")
    x = [solver.BoolVar(f"x{i}") for i in range(len(fleet))]
    solver.Minimize(sum(float(t) * v for t, v in zip(problem.times, x, strict=True)))
    for capability, need in problem.required.items():
        col = fleet.column(capability)
        solver.Add(sum(float(col[i]) * x[i] for i in np.flatnonzero(col > 0)) >= need - EPSILON)
    params = pywraplp.MPSolverParameters()
    params.SetDoubleParam(pywraplp.MPSolverParameters.RELATIVE_MIP_GAP, 0.0)
    status = solver.Solve(params)
    return solver.Objective().Value() if status == pywraplp.Solver.OPTIMAL else np.inf


def captured_problems(world) -> list[AllocationProblem]:
    """The allocation problems one offline solve of ``world`` asks."""
    recorder = hard_bench.Recording(registry.create("allocator", "ortools"))
    solver = Solver(world, make_inference(world), RoboticPlanningTree(world, recorder))
    plan = ResourcePlanningTree(world, repair=solver.repair).search()
    assert plan.satisfied
    return recorder.problems


SMALL_FAMILIES = {
    "fleet": lambda: instances.fleet_world(150, types=5, broken=2, per_region=3, seed=1, needs=(10.0, 80.0)),
    "fleet10": lambda: instances.fleet_world(200, types=10, broken=2, per_region=4, seed=2, needs=(10.0, 60.0)),
    "types": lambda: instances.types_world(80, robots=14, seed=3),
    "regions": lambda: instances.regions_world(4, seed=4),
    "robots": lambda: paper.robots_world(60),
    "robots-real": lambda: paper.robots_world(60, integer=False),
    "resources": lambda: paper.resources_world(20),
}


@pytest.mark.parametrize("family", sorted(SMALL_FAMILIES))
def test_allocation_is_the_plain_ilp_optimum_on_every_bench_family(family: str) -> None:
    problems = captured_problems(SMALL_FAMILIES[family]())
    assert problems
    allocator = registry.create("allocator", "ortools")
    for problem in problems:
        ours = allocator.solve(problem)
        assert ours.feasible and ours.gap == 0.0
        assert covers(problem, ours.chosen)
        assert ours.objective == pytest.approx(plain_ilp(problem), rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("plugin", ["highs", "cbc"])
def test_the_other_residue_solvers_are_exact_too(plugin: str) -> None:
    allocator = registry.create("allocator", plugin)
    for problem in captured_problems(SMALL_FAMILIES["fleet"]()):
        assert allocator.solve(problem).objective == pytest.approx(plain_ilp(problem), rel=1e-9, abs=1e-9)


def test_an_unknown_residue_solver_is_named_in_the_error() -> None:
    from mrta.core.errors import AllocationError

    with pytest.raises(AllocationError, match="'gurobi'.*cpsat"):
        registry.create("allocator", "ortools", mip="gurobi")


def _least_cover(values: np.ndarray, rhs: np.ndarray, times: np.ndarray) -> float:
    """The cheapest subset covering ``rhs``, by enumerating every subset (independent of the solvers)."""
    n = len(times)
    masks = ((np.arange(1 << n)[:, None] >> np.arange(n)) & 1).astype(np.float64)
    ok = (masks @ values >= rhs - 1e-12).all(axis=1)
    return float((masks @ times)[ok].min()) if ok.any() else np.inf


@pytest.mark.parametrize("seed", range(12))
def test_the_cpsat_residue_is_exact_on_real_values(seed: int) -> None:
    # Residues of 16-18 columns, 1-4 rows; some robots cost nothing, and some values dwarf
    # their need (cut to it on the integer model) or lie far below the scale of the largest.
    rng = np.random.default_rng(100 + seed)
    n, rows = 16 + seed % 3, 1 + seed % 4
    values = rng.uniform(0.01, 4.0, size=(n, rows)) * (rng.random((n, rows)) < 0.7)
    values[0, 0] = 1e9 if seed % 2 else values[0, 0]
    times = rng.uniform(0.0, 10.0, size=n) * (rng.random(n) < 0.9)
    rhs = values.clip(max=4.0).sum(axis=0) * rng.uniform(0.2, 0.6, size=rows)
    rhs[-1] *= 1e-6 if seed % 3 == 0 else 1.0
    got = cover._mip_cpsat(values, rhs, times, np.arange(n), float(times.sum()), None)
    assert got is not None
    chosen, objective, bound = got
    assert cover._covers(values, rhs, chosen)
    assert objective == pytest.approx(_least_cover(values, rhs, times), rel=1e-9, abs=1e-12)
    assert bound <= objective and objective - bound <= cover._tol(objective)


def test_the_cpsat_residue_says_when_nothing_covers() -> None:
    values = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 0.5]])
    assert cover._mip_cpsat(values, np.array([1.5, 1.0]), np.ones(3), np.arange(3), 3.0, None) is None


def test_a_cpsat_answer_that_only_covers_the_integer_model_goes_to_cbc(monkeypatch) -> None:
    # Three cheap robots fall short of 0.75 by 1.5 units of 2^-40 together: the rounded-up
    # values of the integer model cover, the true ones do not. The dear robot covers alone.
    short = 0.25 - 2.0**-41
    values = np.array([[short], [short], [short], [0.75]])
    times = np.array([1.0, 1.0, 1.0, 10.0])
    rhs = np.array([0.75])
    asked: list[int] = []

    def cbc(values, rhs, times, start, upper, time_limit):
        asked.append(len(times))
        return np.array([3]), 10.0, 10.0

    monkeypatch.setattr(cover, "_mip", cbc)
    assert not cover._covers(values, rhs, np.arange(3))
    chosen, objective, _ = cover._mip_cpsat(values, rhs, times, np.array([3]), 10.0, None)
    assert asked == [4] and chosen.tolist() == [3] and objective == 10.0


def _random_cover(seed: int, rows: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    values = rng.uniform(0.5, 4.0, size=(n, rows)) * (rng.random((n, rows)) < 0.7)
    times = rng.uniform(0.0, 10.0, size=n)
    needs = values.sum(axis=0) * rng.uniform(0.1, 0.5, size=rows)
    return values, needs, times


def _brute(values: np.ndarray, needs: np.ndarray, times: np.ndarray) -> float:
    best = np.inf
    for mask in itertools.product((0, 1), repeat=len(times)):
        x = np.array(mask, dtype=bool)
        if (values[x].sum(axis=0) + EPSILON >= needs).all():
            best = min(best, float(times[x].sum()))
    return best


@pytest.mark.parametrize("seed", range(10))
def test_cover_solver_matches_brute_force(seed: int) -> None:
    values, needs, times = _random_cover(seed, rows=1 + seed % 4, n=13)
    got = cover.solve_cover(values, needs, times)
    assert got.optimal
    assert got.objective == pytest.approx(_brute(values, needs, times), abs=1e-9)


def test_cover_row_generation_with_thousands_of_rows_matches_brute_force() -> None:
    values, needs, times = _random_cover(7, rows=400, n=12)
    got = cover.solve_cover(values, needs, times)
    assert got.stats.rows < 400  # rows were generated, not all given at once
    assert got.optimal and got.objective == pytest.approx(_brute(values, needs, times), abs=1e-9)


def test_cover_sifting_and_fixing_on_a_tall_cover_match_scip() -> None:
    values, needs, times = _random_cover(11, rows=3, n=3000)
    needs = needs / 10.0
    got = cover.solve_cover(values, needs, times)
    assert got.stats.lp_columns < 3000 and got.stats.free < 3000  # most columns never reached a solver
    fleet = Fleet(
        ids=tuple(f"r{i}" for i in range(3000)),
        classes=("robot",) * 3000,
        positions=np.zeros((3000, 2)),
        speeds=np.ones(3000),
        capability_names=("a", "b", "c"),
        capabilities=values,
    )
    problem = AllocationProblem(fleet, "o1", times, dict(zip(("a", "b", "c"), needs.tolist(), strict=True)))
    assert got.objective == pytest.approx(plain_ilp(problem), rel=1e-9)
    by_highs = cover.solve_cover(values, needs, times, mip="highs")
    assert by_highs.optimal and by_highs.objective == pytest.approx(got.objective, rel=1e-9)


def test_a_time_limited_answer_is_never_silent() -> None:
    values, needs, times = _random_cover(5, rows=3, n=4000)
    fleet = Fleet(
        ids=tuple(f"r{i}" for i in range(4000)),
        classes=("robot",) * 4000,
        positions=np.zeros((4000, 2)),
        speeds=np.ones(4000),
        capability_names=("a", "b", "c"),
        capabilities=values,
    )
    problem = AllocationProblem(fleet, "o1", times, dict(zip(("a", "b", "c"), (needs / 3).tolist(), strict=True)))
    result = registry.create("allocator", "ortools", time_limit_s=0.001).solve(problem)
    assert result.feasible and covers(problem, result.chosen)
    if result.gap > 0:  # stopped early: the label and the detail both say so
        assert "gap" in result.solver and "not proven optimal" in result.detail
    else:
        assert result.objective == pytest.approx(plain_ilp(problem), rel=1e-9)


def test_class_caps_keep_the_cheapest_per_class() -> None:
    rng = np.random.default_rng(3)
    kinds = rng.integers(1, 4, size=(6, 2)).astype(float)
    caps = kinds[rng.integers(0, 6, size=300)]
    fleet = Fleet(
        ids=tuple(f"r{i}" for i in range(300)),
        classes=("robot",) * 300,
        positions=rng.uniform(0, 10, (300, 2)),
        speeds=np.ones(300),
        capability_names=("a", "b"),
        capabilities=caps,
    )
    problem = AllocationProblem(fleet, "o1", fleet.travel_times((5.0, 5.0)), {"a": 7.0, "b": 5.0})
    reduced = reduce(problem)
    for c in range(int(reduced.classes.max()) + 1):
        members = reduced.candidates[reduced.classes == c]
        vec = caps[members[0]]
        bound = int(max(np.ceil(7.0 / vec[0] - 1e-9), np.ceil(5.0 / vec[1] - 1e-9)))
        same = np.flatnonzero((caps == vec).all(axis=1))
        cheapest = same[np.lexsort((same, problem.times[same]))][:bound]
        assert sorted(members.tolist()) == sorted(cheapest.tolist())


# --- the makespan objective ---------------------------------------------------------------
def _makespan_problem(seed: int, tail: float) -> AllocationProblem:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(4, 11))
    caps = rng.uniform(0.5, 3.0, size=(n, 2)) * (rng.random((n, 2)) < 0.7)
    fleet = Fleet(
        ids=tuple(f"r{i}" for i in range(n)),
        classes=("robot",) * n,
        positions=rng.uniform(0, 10, (n, 2)),
        speeds=rng.uniform(0.5, 1.5, n),
        capability_names=("a", "b"),
        capabilities=caps,
    )
    required = {c: float(t * rng.uniform(0.2, 0.6)) for c, t in zip(("a", "b"), caps.sum(axis=0), strict=True) if t}
    return AllocationProblem(fleet, "o1", fleet.travel_times((5.0, 5.0)), required, tail=tail)


def _brute_makespan(problem: AllocationProblem) -> tuple[float, float]:
    """(least makespan, least summed time among teams with it) over every subset."""
    n = len(problem.fleet)
    best = (np.inf, np.inf)
    for mask in range(1, 1 << n):
        team = tuple(i for i in range(n) if mask >> i & 1)
        if not covers(problem, team):
            continue
        idx = list(team)
        span = float(problem.times[idx].max() + problem.tail / problem.fleet.speeds[idx].min())
        total = float(problem.times[idx].sum())
        if span < best[0] - 1e-9 or (abs(span - best[0]) <= 1e-9 and total < best[1]):
            best = (span, total)
    return best


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("tail", [0.0, 6.0])
def test_makespan_objective_matches_brute_force(seed: int, tail: float) -> None:
    problem = _makespan_problem(seed, tail)
    result = registry.create("allocator", "makespan").solve(problem)
    span, total = _brute_makespan(problem)
    assert result.feasible == np.isfinite(span)
    if result.feasible:
        idx = list(result.chosen)
        got = float(problem.times[idx].max() + tail / problem.fleet.speeds[idx].min()) if idx else 0.0
        assert got == pytest.approx(span, abs=1e-9)
        if tail == 0.0:  # without a tail the bound is one threshold, so the tie-break is exact too
            assert result.objective == pytest.approx(total, abs=1e-9)


def test_makespan_never_slower_than_the_summed_time_team() -> None:
    for seed in range(20):
        problem = _makespan_problem(100 + seed, tail=0.0)
        by_sum = registry.create("allocator", "ortools").solve(problem)
        by_span = registry.create("allocator", "makespan").solve(problem)
        if by_sum.feasible:
            assert by_span.makespan <= by_sum.makespan + 1e-9
            assert by_span.objective >= by_sum.objective - 1e-9


def test_objective_comparison_reports_shares(monkeypatch) -> None:
    # The real allocators, watched: every plan's three solves (summed time with the route,
    # makespan with the route, makespan at the first hop), to count the shares by hand.
    solves: list[tuple[AllocationProblem, object]] = []
    create = registry.create

    class Watched:
        def __init__(self, inner) -> None:
            self.inner = inner

        def solve(self, problem):
            result = self.inner.solve(problem)
            solves.append((problem, result))
            return result

    monkeypatch.setattr(hard_bench.registry, "create", lambda *a, **kw: Watched(create(*a, **kw)))
    result = hard_bench.compare_objectives(plans=30, seed=1)

    def span(problem: AllocationProblem, chosen, tail: float) -> float:  # (10)-(11)
        team = list(chosen)
        return max(problem.times[i] for i in team) + tail / min(problem.fleet.speeds[i] for i in team)

    feasible = 0
    shorter, longer = {"route": 0, "first_hop": 0}, {"route": 0, "first_hop": 0}
    assert len(solves) == 3 * 30
    for k in range(30):
        (route, by_sum), (_, by_span), (hop, by_hop) = solves[3 * k : 3 * k + 3]
        assert route.region == hop.region == f"plan{k}" and hop.tail == 0.0
        if not (by_sum.feasible and by_span.feasible and by_hop.feasible):
            continue
        feasible += 1
        base = span(route, by_sum.chosen, route.tail)
        for key, team in (("route", by_span), ("first_hop", by_hop)):
            mine = span(route, team.chosen, route.tail)  # both teams then drive the whole route
            shorter[key] += int(mine < base - 1e-9)
            longer[key] += int(mine > base + 1e-9)
    assert result["plans"] == feasible > 0
    for key in ("route", "first_hop"):
        got = result[key]
        assert (got["shorter"], got["longer"]) == (shorter[key], longer[key]), (key, got)
        assert got["shorter_share"] == pytest.approx(shorter[key] / feasible), (key, got)
    assert result["route"]["longer"] == 0  # with the route known, the makespan team is never slower
    assert result["first_hop"]["shorter"] < result["route"]["shorter"]  # the route is worth knowing


# --- many regions -------------------------------------------------------------------------
@pytest.mark.parametrize("k", range(1, 8))
def test_gf_conjunction_is_built_as_spot_builds_it(k: int) -> None:
    props = [f"pi{i + 1}" for i in range(k)]
    formula = " & ".join(f"GF {p}" for p in props)
    ours = ltl.translate(formula, props)
    theirs = ltl.from_twa(formula, tuple(props), spot.translate(formula, "Buchi", "sbacc"))
    assert ours.num_states == k + 1 == theirs.num_states
    assert (ours.initial, ours.accepting, ours.successors) == (theirs.initial, theirs.accepting, theirs.successors)
    assert spot.are_equivalent(ours.twa, spot.formula(formula))


def test_other_formulas_still_go_through_spot() -> None:
    assert ltl._gf_conjuncts(spot.formula("GF pi1 & G !pi2")) is None
    aut = ltl.translate("F(p7 & F p1)")
    assert aut.accepts(["p7", "p1"]) and not aut.accepts(["p1"])


def test_fifty_regions_all_broken_one_repair_each() -> None:
    world = instances.regions_world(50)
    report = solve(world)
    assert report.satisfied and len(report.repairs) == 50
    assert report.plan.stats.repair_calls == 50  # repairs at expansion: K repairs, not 2K - 1


def test_generated_site_round_trips_through_toml(tmp_path) -> None:
    import tomllib

    import msgspec

    from mrta.core.loader import world_from_dict

    raw = instances.latency_raw(regions=4, robots=50, seed=7)  # not the default seed: a lost one shows
    path = instances.write_toml(raw, tmp_path)
    assert tomllib.loads(path.read_text(encoding="utf-8")) == raw  # the file says what was generated
    world, generated = load_world(path), world_from_dict(raw)
    for field in msgspec.structs.fields(generated):
        if field.name != "source":
            assert getattr(world, field.name) == getattr(generated, field.name), field.name
    ours, theirs = fleet_of(world), fleet_of(generated)
    assert len(ours) == 50 and ours.ids == theirs.ids and ours.classes == theirs.classes
    assert ours.capability_names == theirs.capability_names
    for column in ("positions", "speeds", "capabilities"):
        assert np.array_equal(getattr(ours, column), getattr(theirs, column)), column
    assert len(world.environment.propositions) == 4
    assert not any(world.region(r).violations() for r in world.environment.propositions.values())


def test_cli_bench_hard_and_objectives(cli) -> None:
    out = cli("bench", "hard-regions", "--points", "10", "--repeat", "1", "--seeds", "2", "--no-cold", "--json")
    assert out.code == 0, out.err
    (row,) = json.loads(out.out)["hard"]
    assert row["family"] == "regions" and row["satisfied"] and row["ilps"] >= 10
    assert row["lp_floor_s"] is not None and "warm run" in out.err  # progress on stderr
    obj = cli("bench", "objectives", "--plans", "10", "--json")
    assert obj.code == 0, obj.err
    objectives = json.loads(obj.out)["objectives"]
    assert objectives["plans"] > 0 and {"route", "first_hop"} <= set(objectives), objectives


def test_makespan_plan_refits_the_team_for_its_whole_route(chemlab) -> None:
    """Tree^A allocates before the route is known; the makespan objective refits the team to it."""
    import math

    fleet = fleet_of(chemlab)
    need = {"carry_water": 5.0}
    plan = RoboticPlanningTree(chemlab, registry.create("allocator", "makespan")).plan("F(p7 & F p1)", need)
    assert plan.feasible and plan.visits == ("p7", "p1")
    tail = math.dist(chemlab.region("p7").center, chemlab.region("p1").center)
    times = fleet.travel_times(chemlab.region("p7").center)
    problem = AllocationProblem(fleet, "p7", times, need, tail=tail)
    span, _ = _brute_makespan(problem)
    assert plan.cost == pytest.approx(span, abs=1e-9)
    by_sum = RoboticPlanningTree(chemlab, registry.create("allocator", "ortools")).plan("F(p7 & F p1)", need)
    assert plan.cost <= by_sum.cost + 1e-9


# --- robots surely chosen (the robotic planning tree's bound before an ILP) ----------------
def test_surely_chosen_columns_are_in_every_cover_no_worse_than_the_first_incumbent() -> None:
    """Brute force over subsets: every cover costing at most the first incumbent holds them."""
    nonempty = 0
    for seed in range(40):
        values, needs, times = _random_cover(100 + seed, rows=1 + seed % 3, n=12)
        rhs = cover.cover_rhs(needs)
        root = cover.relax(values, rhs, times)
        if root is None:
            continue
        surely = cover.surely_chosen(root)
        nonempty += surely.size > 0
        masks = ((np.arange(1 << 12)[:, None] >> np.arange(12)) & 1).astype(bool)
        ok = (masks.astype(float) @ values >= rhs - 1e-12).all(axis=1) & (
            masks.astype(float) @ times <= root.upper + 1e-9
        )
        assert ok.any()  # the incumbent itself
        assert masks[ok][:, surely].all(), seed
        got = cover.solve_cover(values, needs, times, root=root)
        assert set(surely.tolist()) <= set(got.chosen.tolist())
    assert nonempty >= 10  # the check above is not vacuous


def test_the_allocator_surely_chosen_are_in_its_answer_on_the_bench_families() -> None:
    seen = 0
    for family in ("fleet", "fleet10", "robots-real"):
        for problem in captured_problems(SMALL_FAMILIES[family]()):
            fresh = registry.create("allocator", "ortools")
            surely = fresh.surely_chosen(problem)
            answer = fresh.solve(problem)  # takes the root kept by surely_chosen
            assert answer.objective == pytest.approx(plain_ilp(problem), rel=1e-9, abs=1e-9)
            if surely is not None:
                seen += len(surely)
                assert set(surely.tolist()) <= set(answer.chosen)
    assert seen > 0


class _NoBound:
    """The OR-Tools allocator without ``surely_chosen``: the tree then bounds a first leg as before."""

    name = "nobound"

    def __init__(self) -> None:
        self.inner = registry.create("allocator", "ortools")

    def solve(self, problem: AllocationProblem):
        return self.inner.solve(problem)


def test_the_tighter_first_leg_bound_keeps_the_tree_exact(chemlab) -> None:
    """Real-valued fleets of 6–9 robots: the same plan cost as brute force and as the tree without it."""
    import random

    import msgspec

    from .test_robot_tree import TEMPLATES, _brute_force

    rng = random.Random(5)
    regions = [r.id for r in chemlab.regions]
    refined = checked = 0
    for trial in range(36):
        robots = [
            msgspec.structs.replace(
                chemlab.robots[0],
                id=f"b{i}",
                position=(rng.uniform(0, 16), rng.uniform(0, 10)),
                speed=rng.uniform(0.4, 1.6),
                capabilities={"carry_water": round(rng.uniform(0.5, 3.0), 3)},
            )
            for i in range(rng.randint(6, 9))
        ]
        world = msgspec.structs.replace(chemlab, robots=robots)
        a, b, c, d = rng.sample(regions, 4)
        formula = TEMPLATES[trial % len(TEMPLATES)].format(a=a, b=b, c=c, d=d)
        need = {"carry_water": round(rng.uniform(1.0, 5.0), 3)}
        tree = RoboticPlanningTree(world, registry.create("allocator", "ortools"))
        plan = tree.plan(formula, need)
        plain = RoboticPlanningTree(world, _NoBound()).plan(formula, need)
        assert plan.feasible and plan.cost == pytest.approx(plain.cost, rel=1e-9), (formula, need)
        assert plan.cost == pytest.approx(_brute_force(tree, formula, need, max_len=5), rel=1e-9)
        assert plan.ilp_calls <= plain.ilp_calls
        refined += tree.stats.refined
        checked += 1
    assert checked == 36 and refined > 0  # the tighter bound was used, and was right


@pytest.mark.parametrize("seed", range(8))
def test_team_makespan_is_the_least_over_covering_teams_holding_the_forced(seed: int) -> None:
    from mrta.core.robot_tree import team_makespan

    rng = np.random.default_rng(seed)
    n = 9
    values = rng.uniform(0.5, 3.0, size=(n, 2)) * (rng.random((n, 2)) < 0.7)
    needs = values.sum(axis=0) * 0.4
    times, speeds = rng.uniform(1, 10, n), np.round(rng.uniform(0.5, 1.5, n), 1)
    forced = rng.random(n) < 0.2
    distance = float(rng.uniform(0, 20))
    best = np.inf
    for mask in range(1, 1 << n):
        team = np.array([mask >> i & 1 for i in range(n)], dtype=bool)
        if (forced & ~team).any() or not (values[team].sum(axis=0) + EPSILON >= needs).all():
            continue
        best = min(best, float(times[team].max() + distance / speeds[team].min()))
    got = team_makespan(values, needs, times, speeds, distance, forced)
    assert got == pytest.approx(best, rel=1e-6)


# --- issue 21: every family over several seeds ----------------------------------------------
SEEDED_SMALL = {
    "fleet": lambda seed: instances.fleet_world(150, types=5, broken=2, per_region=3, seed=seed, needs=(10.0, 80.0)),
    "fleet10": lambda seed: instances.fleet_world(200, types=10, broken=2, per_region=4, seed=seed, needs=(10.0, 60.0)),
    "types": lambda seed: instances.types_world(80, robots=14, seed=seed),
    "regions": lambda seed: instances.regions_world(4, seed=seed),
}


@pytest.mark.parametrize("seed", [11, 12, 13])
@pytest.mark.parametrize("family", sorted(SEEDED_SMALL))
def test_allocation_is_the_plain_ilp_optimum_on_several_seeds_per_family(family: str, seed: int) -> None:
    problems = captured_problems(SEEDED_SMALL[family](seed))
    assert problems
    allocator = registry.create("allocator", "ortools")
    for problem in problems:
        ours = allocator.solve(problem)
        assert ours.feasible and ours.gap == 0.0
        assert covers(problem, ours.chosen)
        assert ours.objective == pytest.approx(plain_ilp(problem), rel=1e-9, abs=1e-9)


def test_bench_hard_reports_the_distribution_over_seeds(cli) -> None:
    out = cli("bench", "hard-regions", "--points", "10", "--seeds", "3", "--no-cold", "--json")
    assert out.code == 0, out.err
    (row,) = json.loads(out.out)["hard"]
    assert row["seeds"] == 3 and [r["seed"] for r in row["per_seed"]] == [0, 1, 2]
    warm = row["warm"]
    assert warm["median_s"] <= warm["p90_s"] <= warm["max_s"]
    worst = max(row["per_seed"], key=lambda r: r["warm_s"])
    assert warm["worst_seed"] == worst["seed"] and warm["worst_seed_lp_floor_s"] == worst["lp_floor_s"]
    assert all(r["lp_floor_s"] is not None and r["satisfied"] for r in row["per_seed"])
    # The seeds are different instances, not one instance three times.
    assert len({json.dumps(instances.regions_raw(10, seed=s)["regions"]) for s in range(3)}) == 3
    bad = cli("bench", "hard-regions", "--seeds", "0")
    assert bad.code == 2 and "--seeds" in bad.err


# --- issue 21: robot tables (CSV) beside world.toml --------------------------------------------
def test_a_site_with_a_robot_table_loads_as_the_same_site_in_toml(tmp_path) -> None:
    raw = instances.types_raw(40, robots=12, seed=5)
    in_toml = load_world(instances.write_toml(raw, tmp_path / "toml"))
    in_csv = load_world(instances.write_toml(raw, tmp_path / "csv", robot_table=True))
    assert (tmp_path / "csv" / "robots.csv").exists() and "[[robots]]" not in (tmp_path / "csv/world.toml").read_text()
    assert [r.id for r in in_csv.robots] == [r.id for r in in_toml.robots]
    assert all(a == b for a, b in zip(in_csv.robots, in_toml.robots, strict=True))
    a, b = fleet_of(in_csv), fleet_of(in_toml)
    assert np.array_equal(a.capabilities, b.capabilities) and np.array_equal(a.positions, b.positions)


def _table_site(tmp_path, table: str, extra: str = "") -> str:
    (tmp_path / "robots.csv").write_text(table, encoding="utf-8")
    site = (
        '[site]\nname = "t"\n[environment]\nltl = "GF pi1"\npropositions = { pi1 = "p1" }\n'
        '[[resources]]\nname = "water"\n[[resources]]\nname = "soil"\n[[regions]]\nid = "p1"\ncenter = [1.0, 1.0]\n'
        "resources = { water = 1.0 }\nthresholds = { water = 2.0 }\n"
        '[[regions]]\nid = "p2"\ncenter = [5.0, 5.0]\nresources = { water = 100.0 }\n'
        '[[suppliers]]\nregion = "p2"\nresource = "water"\n'
        f'[[robot_tables]]\nfile = "robots.csv"\nclass = "carrier"\n{extra}'
    )
    (tmp_path / "world.toml").write_text(site, encoding="utf-8")
    return str(tmp_path / "world.toml")


def test_a_robot_table_may_leave_cells_empty_and_quote_ids(tmp_path) -> None:
    table = 'id,x,y,speed,carry_water,carry_soil\n"r1",0,0,,3,0\nr2,1.5,2,0.5,,2\nr3,2,2,1,1,1\n'
    world = load_world(_table_site(tmp_path, table))
    assert [(r.id, r.robot_class, r.speed) for r in world.robots] == [
        ("r1", "carrier", 1.0),
        ("r2", "carrier", 0.5),
        ("r3", "carrier", 1.0),
    ]
    assert world.robots[0].capabilities == {"carry_water": 3.0} and world.robots[1].capabilities == {"carry_soil": 2.0}


@pytest.mark.parametrize(
    ("table", "where", "what"),
    [
        ("id,x,y,carry_water\nr1,0,zero,3\n", "row 2, column y", "'zero' is not a number"),
        ("id,x,carry_water\nr1,0,3\n", "row 1", "no column 'y'"),
        ("id,x,y,carry_water\nr1,0,0,3\nr2,0,0\n", "row 3", "3 cells, the header has 4"),
        ("id,x,y,carry_water\nr1,0,0,-3\n", "row 2, column carry_water", ">= 0"),
        ("id,x,y,carry_water\nr1,,0,3\n", "row 2, column x", "needs a position"),
        ("id,x,y,carry_water,carry_water\nr1,0,0,3,3\n", "row 1, column 5", "appears twice"),
        ("id,x,y,carry_water\nr1,0,0,inf\n", "row 2, column carry_water", "finite"),
    ],
)
def test_a_bad_robot_table_names_its_file_row_and_column(tmp_path, table: str, where: str, what: str) -> None:
    from mrta.core.errors import WorldError

    with pytest.raises(WorldError) as err:
        load_world(_table_site(tmp_path, table))
    assert err.value.file.endswith("robots.csv") and err.value.where == where and what in err.value.detail


def test_a_missing_robot_table_or_a_bad_entry_is_named(tmp_path, cli) -> None:
    from mrta.core.errors import WorldError

    path = _table_site(tmp_path, "id,x,y,carry_water\nr1,0,0,3\n")
    (tmp_path / "robots.csv").unlink()
    with pytest.raises(WorldError, match="robot table not found"):
        load_world(path)
    with pytest.raises(WorldError, match=r"robot_tables\[1\].colour"):
        load_world(_table_site(tmp_path, "id,x,y,carry_water\nr1,0,0,3\n", '[[robot_tables]]\ncolour = "red"\n'))
    out = cli("world", "check", _table_site(tmp_path, "id,x,y,carry_water\nr1,0,zz,3\n"))
    assert out.code == 2 and "robots.csv: row 2, column y" in out.err and "Traceback" not in out.err
