"""Task quality (``mrta bench tasks``): the plan of the inferred task against the best accepted one.

For every repair the resource planning tree asks for at a site (so also with the fleet
where earlier repairs left it), the inferred task is planned by the robotic planning
tree, and so is every alternative the verifier accepts for the same state: each choice
of covering set per need (``logistics.needs``: which supplier, converter, acceptor) in
each order, as a strict nested chain, with the sources before the region and the
acceptors after it, or (a deficit and a surplus) the region first, the acceptors, the
sources and the region again. The ratio is the inferred task's makespan over the best
alternative's (target <= 1.05); ``chain`` is the same for the plan's own strict chain,
the task the symbolic planner wrote before it left the order and the supplier to the
planner.

Sites: the examples and seeded generated camps (``camp_raw``): two suppliers of water
at different distances, one behind a pump house, a converter, an acceptor, and a fleet
in several classes standing anywhere.
"""

from __future__ import annotations

import itertools
import math
import statistics
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mrta.core import logistics, registry
from mrta.core.issue import State, describe
from mrta.core.loader import load_world, world_from_dict
from mrta.core.resource_tree import HOME, Positions, Repair
from mrta.core.robot_tree import RoboticPlanningTree
from mrta.core.solve import Solver, make_inference
from mrta.core.verify import verify
from mrta.core.world import World

EXAMPLES = ("chemlab", "warehouse", "greenhouse")
TARGET = 1.05
MAX_ALTERNATIVES = 400  # accepted alternatives planned per case, beyond which the enumeration stops


@dataclass(frozen=True)
class Case:
    """One repair the resource planning tree asked for: the readings, the region, where the robots stood."""

    site: str
    world: World
    state: State
    region: str
    positions: Positions


@dataclass
class CaseResult:
    site: str
    region: str
    moved: int  # robots standing off their home position
    formula: str
    cost: float
    chain: str
    chain_cost: float
    best: str
    best_cost: float
    alternatives: int  # accepted alternatives planned
    rejected: int  # alternatives the verifier refused (not planned)

    @property
    def ratio(self) -> float:
        return self.cost / self.best_cost if self.best_cost > 0 else 1.0

    @property
    def chain_ratio(self) -> float:
        return self.chain_cost / self.best_cost if self.best_cost > 0 else 1.0

    def as_dict(self) -> dict[str, Any]:
        return {
            "site": self.site,
            "region": self.region,
            "moved": self.moved,
            "formula": self.formula,
            "cost": round(self.cost, 6),
            "chain": self.chain,
            "chain_cost": round(self.chain_cost, 6),
            "best": self.best,
            "best_cost": round(self.best_cost, 6),
            "ratio": round(self.ratio, 6),
            "chain_ratio": round(self.chain_ratio, 6),
            "alternatives": self.alternatives,
            "rejected": self.rejected,
        }


# --- the cases -------------------------------------------------------------------------


class _Recorder(Solver):
    """A solver that keeps every repair the search asks for (state, region, positions)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.asked: list[tuple[State, str, Positions]] = []

    def repair(self, state: State, region: str, positions: Positions = HOME) -> Repair | None:
        self.asked.append(({r: dict(v) for r, v in state.items()}, region, tuple(positions)))
        return super().repair(state, region, positions)


def cases(site: str, world: World, allocator: str = "ortools") -> list[Case]:
    """The repairs ``mrta solve`` asks for at ``world`` (each once), with the readings and positions of then."""
    from mrta.core.resource_tree import ResourcePlanningTree

    tree = RoboticPlanningTree(world, registry.create("allocator", allocator))
    solver = _Recorder(world, make_inference(world), tree)
    ResourcePlanningTree(world, repair=solver.repair).search()
    out, seen = [], set()
    for state, region, positions in solver.asked:
        key = (region, positions, repr(sorted((r, sorted(v.items())) for r, v in state.items())))
        if key not in seen:
            seen.add(key)
            out.append(Case(site, world, state, region, positions))
    return out


# --- the alternatives ------------------------------------------------------------------


def alternatives(world: World, state: State, region: str) -> Iterator[str]:
    """Strict chains over every choice of covering set per need, in every order (see the module docstring)."""
    from mrta.plugins.backends.symbolic import nested_eventually

    issue = describe(world, state, region)
    if issue is None:
        return
    needs = logistics.needs(world, state, issue)
    seen: set[str] = set()
    for choice in itertools.product(*(need.covers for need in needs)):
        before = list(
            dict.fromkeys(c.region for need, cover in zip(needs, choice, strict=True) if need.before for c in cover)
        )
        after = list(
            dict.fromkeys(c.region for need, cover in zip(needs, choice, strict=True) if not need.before for c in cover)
        )
        for pre in itertools.permutations(before):
            for post in itertools.permutations(after):
                orders = [[*pre, region, *post]]
                if pre and post:
                    orders.append([region, *post, *pre, region])  # take the surplus away first, then bring
                for order in orders:
                    formula = nested_eventually(order)
                    if formula not in seen:
                        seen.add(formula)
                        yield formula


def measure(case: Case, tree: RoboticPlanningTree) -> CaseResult | None:
    """Plan the inferred task, the plan's strict chain and every accepted alternative of one case."""
    from mrta.plugins.backends.symbolic import nested_eventually, visit_orders

    world, state = case.world, case.state
    issue = describe(world, state, case.region)
    if issue is None:
        return None
    rules = logistics.site_rules(world, state, issue)
    required = issue.required(world)

    def cost(formula: str) -> float:
        plan = tree.plan(formula, required, case.positions, rules=rules)
        return plan.cost if plan.feasible else math.inf

    result = make_inference(world).infer(state, case.region)
    if not result.ok or result.formula is None:
        return None
    formula = result.formula
    inferred = cost(formula)
    if not math.isfinite(inferred):
        return None  # the fleet cannot cover the need at all: no plan to compare
    chain = nested_eventually(next(visit_orders(logistics.plan(world, state, issue))))
    best, best_cost, planned, rejected = formula, inferred, 0, 0
    for alt in alternatives(world, state, case.region):
        if planned >= MAX_ALTERNATIVES:
            break
        if not verify(world, state, issue, alt).ok:
            rejected += 1
            continue
        planned += 1
        c = cost(alt)
        if c < best_cost - 1e-9:
            best, best_cost = alt, c
    chain_cost = cost(chain) if verify(world, state, issue, chain).ok else math.inf
    return CaseResult(
        site=case.site,
        region=case.region,
        moved=len(case.positions),
        formula=formula,
        cost=inferred,
        chain=chain,
        chain_cost=chain_cost,
        best=best,
        best_cost=best_cost,
        alternatives=planned,
        rejected=rejected,
    )


# --- generated sites -------------------------------------------------------------------


def camp_raw(seed: int) -> dict[str, Any]:
    """A seeded camp: water from a near well behind a pump house or a far tanker, a recycler, a drain.

    Two or three watched regions, short of water or fuel, holding too much wastewater, or
    all three at once;
    8–12 robots in four classes spread over the site (so "nearest to the region" is not
    "nearest to the robots").
    """
    rng = np.random.default_rng(seed)

    def point() -> list[float]:
        return [round(float(x), 2) for x in rng.uniform(0.0, 40.0, size=2)]

    k = int(rng.integers(2, 4))
    watched = [f"w{i + 1}" for i in range(k)]
    regions: list[dict[str, Any]] = [{"id": "depot", "center": [0.0, 0.0]}]
    for i, rid in enumerate(watched):
        kind = ("water", "fuel", "waste", "both")[int(rng.integers(0, 4))] if i else "water"
        held: dict[str, float]
        if kind == "both":
            held = {"water": float(rng.integers(0, 4)), "fuel": 1.0, "wastewater": float(rng.integers(8, 12))}
            th = {"water": float(rng.integers(6, 10)), "fuel": float(rng.integers(4, 7)), "wastewater": -6.0}
        elif kind == "water":
            held, th = {"water": float(rng.integers(0, 5))}, {"water": float(rng.integers(8, 14))}
        elif kind == "fuel":
            held, th = {"fuel": float(rng.integers(0, 3)), "water": 5.0}, {"fuel": float(rng.integers(5, 9))}
        else:
            held, th = {"wastewater": float(rng.integers(9, 14))}, {"wastewater": -5.0}
        regions.append({"id": rid, "center": point(), "resources": held, "thresholds": th})
    regions += [
        {"id": "well", "center": point(), "resources": {"water": float(rng.integers(12, 30))}},
        {"id": "tanker", "center": point(), "resources": {"water": float(rng.integers(12, 30))}},
        {"id": "pumphouse", "center": point()},
        {"id": "fuelfarm", "center": point(), "resources": {"fuel": 50.0}},
        {"id": "recycler", "center": point(), "resources": {"wastewater": float(rng.integers(0, 12))}},
        {"id": "drain", "center": point(), "resources": {"wastewater": 0.0}},
    ]
    classes = [
        ("bowser", {"carry_water": [3, 6]}),
        ("fueller", {"carry_fuel": [2, 4]}),
        ("sucker", {"carry_wastewater": [3, 6]}),
        ("utility", {"carry_water": [1, 3], "carry_fuel": [1, 2], "carry_wastewater": [1, 3]}),
    ]
    fleets = [
        {
            "class": name,
            "count": int(rng.integers(2, 4)),
            "seed": seed * 10 + j,
            "id_prefix": name[:3],
            "speed": [0.8, 1.4],
            "spawn": {"min": [0.0, 0.0], "max": [40.0, 40.0]},
            "capabilities": caps,
        }
        for j, (name, caps) in enumerate(classes)
    ]
    return {
        "site": {"name": f"camp-{seed}", "standby": "depot"},
        "environment": {
            "ltl": " & ".join(f"GF pi{i + 1}" for i in range(k)),
            "propositions": {f"pi{i + 1}": rid for i, rid in enumerate(watched)},
            "suffix_cycles": 2,
        },
        "resources": [
            {"name": "water", "unit": "L"},
            {"name": "fuel", "unit": "L"},
            {"name": "wastewater", "unit": "L"},
        ],
        "regions": regions,
        "suppliers": [
            {"region": "well", "resource": "water"},
            {"region": "tanker", "resource": "water"},
            {"region": "fuelfarm", "resource": "fuel"},
        ],
        "converters": [{"region": "recycler", "input": "wastewater", "output": "water", "ratio": 0.8}],
        "acceptors": [{"region": "drain", "resource": "wastewater", "capacity": 100}],
        "rules": [{"visit": "pumphouse", "before_visiting": "well", "reason": "the well's pump is started there"}],
        "fleets": fleets,
    }


def sites(generated: int, examples_dir: Path | None) -> list[tuple[str, World]]:
    out: list[tuple[str, World]] = []
    if examples_dir is not None:
        for name in EXAMPLES:
            path = examples_dir / name / "world.toml"
            if path.exists():
                out.append((name, load_world(path)))
    for seed in range(generated):
        raw = camp_raw(seed)
        out.append((raw["site"]["name"], world_from_dict(raw, source=f"<camp {seed}>")))
    return out


@dataclass
class Report:
    results: list[CaseResult] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        ratios = [r.ratio for r in self.results if math.isfinite(r.ratio)]
        chains = [r.chain_ratio for r in self.results if math.isfinite(r.chain_ratio)]
        return {
            "cases": len(self.results),
            "target": TARGET,
            "max_ratio": max(ratios, default=1.0),
            "mean_ratio": statistics.fmean(ratios) if ratios else 1.0,
            "within_target": sum(r <= TARGET + 1e-9 for r in ratios),
            "chain_max_ratio": max(chains, default=1.0),
            "chain_mean_ratio": statistics.fmean(chains) if chains else 1.0,
        }

    def as_dict(self) -> dict[str, Any]:
        return {"summary": self.summary(), "cases": [r.as_dict() for r in self.results]}


def run(generated: int = 12, examples_dir: Path | None = None, allocator: str = "ortools", say: Any = None) -> Report:
    report = Report()
    for site, world in sites(generated, examples_dir):
        if say is not None:
            say(f"tasks: {site}")
        tree = RoboticPlanningTree(world, registry.create("allocator", allocator))
        for case in cases(site, world, allocator):
            measured = measure(case, tree)
            if measured is not None:
                report.results.append(measured)
    return report


def text(report: Report) -> str:
    lines = [
        f"{'site':<12} {'region':<7} {'moved':>5}  {'inferred':>9} {'chain':>9} {'best':>9}  {'ratio':>6} "
        f"{'chain':>6}  alts  inferred task",
    ]
    for r in report.results:
        lines.append(
            f"{r.site:<12} {r.region:<7} {r.moved:>5}  {r.cost:>9.3f} {r.chain_cost:>9.3f} {r.best_cost:>9.3f}  "
            f"{r.ratio:>6.3f} {r.chain_ratio:>6.3f}  {r.alternatives:>4}  {r.formula}"
        )
    s = report.summary()
    lines += [
        "",
        f"{s['cases']} repairs: inferred/best max {s['max_ratio']:.3f}, mean {s['mean_ratio']:.3f}, "
        f"{s['within_target']} within {TARGET}; the plan's strict chain/best max {s['chain_max_ratio']:.3f}, "
        f"mean {s['chain_mean_ratio']:.3f}",
    ]
    return "\n".join(lines)


def worst(results: Sequence[CaseResult]) -> CaseResult | None:
    return max(results, key=lambda r: r.ratio, default=None)
