"""The paper's scalability sweeps (section IV-A 2–4), generated and timed in one process.

Each point builds its world (not timed), runs the whole loop once to warm the caches
(Spot translations and inference, which the paper times separately), then times only the
tree search — Tree^M with its repairs, Tree^A and the ILPs, the offline execution — with
fresh allocation memos per repeat. The median of ``repeat`` runs is printed next to the
paper's figure and the ratio paper / ours.

``monolithic`` solves the same instance as one global ILP over the product of the
environment automaton and every task state (variables per robot x task node, and a flow
picking the path), to show what the decomposition into small local ILPs saves.
"""

from __future__ import annotations

import gc
import resource
import statistics
import time
import tracemalloc
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from ortools.linear_solver import pywraplp

from mrta.core import ltl, registry
from mrta.core.fleet import fleet_of
from mrta.core.issue import describe
from mrta.core.loader import world_from_dict
from mrta.core.resource_tree import ResourcePlanningTree
from mrta.core.robot_tree import RoboticPlanningTree
from mrta.core.solve import CachedInference, InferenceLike, Solver, make_inference
from mrta.core.world import World

# The paper's tree-search times in seconds (MATLAB, i9-13900K).
PAPER: dict[str, dict[int, float]] = {
    "robots": {6: 2.638, 60: 2.947, 150: 3.403, 300: 4.115, 3000: 23.918, 9000: 292.805, 15000: 1218.149},
    "resources": {2: 0.362, 20: 0.558, 50: 1.169, 100: 1.569, 500: 7.091, 1000: 13.798, 10000: 141.833},
    "regions": {1: 0.330, 2: 0.843, 3: 1.135, 4: 1.372, 5: 1.414},
}
# The robots sweep again with real-valued capabilities: no two robots are alike, so the
# exact class enumeration cannot apply and every allocation goes to the SCIP ILP. This is
# the honest worst case of the robots sweep, set against the same paper figures.
PAPER["robots-real"] = PAPER["robots"]
SWEEPS = tuple(PAPER)

_LAB = [  # the chemical laboratory's rooms (Fig. 4), id -> (name, centre)
    ("p1", "Instrument Room", (2.0, 9.0)),
    ("p2", "Reagent Preparation Room", (8.0, 9.0)),
    ("p3", "Main Laboratory", (14.0, 9.0)),
    ("p4", "Analytical Chemistry Laboratory", (14.0, 3.0)),
    ("p5", "Organic Chemistry Laboratory", (8.0, 3.0)),
    ("p6", "Wastewater Treatment Area", (2.0, 3.0)),
    ("p7", "Water Reservoir", (5.0, 6.0)),
    ("p8", "Washroom", (11.0, 6.0)),
]


def _regions(resources: dict[str, dict[str, float]], thresholds: dict[str, dict[str, float]]) -> list[dict[str, Any]]:
    return [
        {
            "id": rid,
            "name": name,
            "center": list(c),
            "resources": resources.get(rid, {}),
            "thresholds": thresholds.get(rid, {}),
        }
        for rid, name, c in _LAB
    ]


def _env(k: int, watched: Sequence[str]) -> dict[str, Any]:
    return {
        "ltl": " & ".join(f"GF pi{i + 1}" for i in range(k)),
        "propositions": {f"pi{i + 1}": watched[i] for i in range(k)},
        "suffix_cycles": 2,
    }


def robots_world(count: int, seed: int = 0, integer: bool = True) -> World:
    """Sweep 2): ``count`` robots, GF pi1 & GF pi2 & GF pi3, the reservoir out of water.

    With ``integer=False`` capabilities are drawn as reals, so robots form no classes; the
    ranges move up by 0.5 so that the 6-robot fleet still covers the shortage, as the
    whole-number draw of the same ranges does.
    """
    thirds = [count - 2 * (count // 3), count // 3, count // 3]
    spawn = {"min": [0.0, 0.0], "max": [16.0, 10.0]}
    fleets: list[dict[str, Any]] = [
        {
            "class": "water_carrier",
            "count": thirds[0],
            "seed": seed,
            "id_prefix": "w",
            "speed": [0.8, 1.2],
            "spawn": spawn,
            "capabilities": {"carry_water": [1, 4]},
        },
        {
            "class": "reagent_carrier",
            "count": thirds[1],
            "seed": seed + 1,
            "id_prefix": "g",
            "speed": [0.8, 1.2],
            "spawn": spawn,
            "capabilities": {"carry_reagent": [1, 4]},
        },
        {
            "class": "mobile_manipulator",
            "count": thirds[2],
            "seed": seed + 2,
            "id_prefix": "m",
            "speed": [0.8, 1.2],
            "spawn": spawn,
            "capabilities": {"carry_water": [1, 3], "carry_reagent": [1, 3]},
        },
    ]
    raw = {
        "site": {"name": f"bench-robots-{count}"},
        "environment": _env(3, ["p7", "p1", "p2"]),
        "resources": [{"name": "water", "unit": "L"}, {"name": "reagent", "unit": "g"}],
        "regions": _regions(
            {"p7": {"water": 1.0}, "p1": {"water": 9.0}, "p2": {"water": 6.0, "reagent": 30.0}, "p8": {"water": 200.0}},
            {"p7": {"water": 10.0}, "p1": {"water": 8.0}, "p2": {"water": -10.0}},
        ),
        "suppliers": [{"region": "p8", "resource": "water"}],
        "acceptors": [{"region": "p6", "resource": "water"}],
        "fleets": [_real_valued(f) if not integer else f for f in fleets if int(f["count"]) > 0],
    }
    return world_from_dict(raw, source=f"<bench robots {count}>")


def _real_valued(fleet: dict[str, Any]) -> dict[str, Any]:
    caps = {name: [lo + 0.5, hi + 0.5] for name, (lo, hi) in fleet["capabilities"].items()}
    return {**fleet, "capabilities": caps, "integer": False}


def resources_world(types: int) -> World:
    """Sweep 3): 30 robots in three capability groups, the reservoir short of ``types`` resources."""
    names = [f"res{i + 1}" for i in range(types)]
    robots = []
    for group, value in enumerate((1.0, 2.0, 3.0)):
        for k in range(10):
            robots.append(
                {
                    "id": f"r{group * 10 + k + 1}",
                    "class": f"group{group + 1}",
                    "position": [1.0 + k * 1.4, 0.5 + group * 0.5],
                    "speed": 1.0,
                    "capabilities": {f"carry_{n}": value for n in names},
                }
            )
    reservoir_need = {n: 3.0 + (i % 3) for i, n in enumerate(names)}
    raw = {
        "site": {"name": f"bench-resources-{types}"},
        "environment": _env(3, ["p7", "p1", "p2"]),
        "resources": [{"name": n} for n in names],
        "regions": _regions(
            {"p7": {n: 0.0 for n in names}, "p8": {n: 100.0 for n in names}, "p1": {names[0]: 1.0}},
            {"p7": reservoir_need, "p1": {names[0]: 1.0}},
        ),
        "suppliers": [{"region": "p8", "resource": n} for n in names],
        "robots": robots,
    }
    return world_from_dict(raw, source=f"<bench resources {types}>")


def regions_world(k: int) -> World:
    """Sweep 4): GF pi1 & ... & GF pi_k over the lab, one more broken room per step (Table II)."""
    order = ["p1", "p2", "p3", "p4", "p5"]
    # Table II: short, excess, excess, short, excess water.
    broken = {
        "p1": ({"water": 3.0}, {"water": 8.0}),
        "p2": ({"water": 14.0}, {"water": -10.0}),
        "p3": ({"water": 18.0}, {"water": -12.0}),
        "p4": ({"water": 2.0}, {"water": 6.0}),
        "p5": ({"water": 15.0}, {"water": -9.0}),
    }
    resources = {r: broken[r][0] for r in order[:k]} | {"p8": {"water": 200.0}}
    thresholds = {r: broken[r][1] for r in order[:k]}
    robots = [
        {
            "id": f"r{i + 1}",
            "class": ("water_carrier", "reagent_carrier", "mobile_manipulator")[i % 3],
            "position": [0.5 + (i % 10) * 1.5, 0.5 + (i // 10) * 0.5],
            "speed": 0.8 + 0.1 * (i % 5),
            "capabilities": {"carry_water": float(1 + i % 4)} if i % 3 != 1 else {"carry_reagent": 3.0},
        }
        for i in range(30)
    ]
    raw = {
        "site": {"name": f"bench-regions-{k}"},
        "environment": _env(k, order),
        "resources": [{"name": "water", "unit": "L"}, {"name": "reagent", "unit": "g"}],
        "regions": _regions(resources, thresholds),
        "suppliers": [{"region": "p8", "resource": "water"}],
        "acceptors": [{"region": "p6", "resource": "water"}],
        "robots": robots,
    }
    return world_from_dict(raw, source=f"<bench regions {k}>")


BUILDERS: dict[str, Callable[[int], World]] = {
    "robots": robots_world,
    "robots-real": lambda n: robots_world(n, integer=False),
    "resources": resources_world,
    "regions": regions_world,
}


@dataclass
class Point:
    sweep: str
    size: int
    seconds: list[float]
    paper: float | None
    peak_bytes: int = 0
    maxrss_bytes: int = 0
    satisfied: bool = False
    repairs: int = 0
    ilps: int = 0
    baseline: dict[str, float] = field(default_factory=dict)

    @property
    def median(self) -> float:
        return statistics.median(self.seconds)

    @property
    def ratio(self) -> float | None:
        return self.paper / self.median if self.paper and self.median > 0 else None

    def as_dict(self) -> dict[str, Any]:
        return {
            "sweep": self.sweep,
            "size": self.size,
            "median_s": self.median,
            "runs_s": self.seconds,
            "paper_s": self.paper,
            "speedup": self.ratio,
            "peak_traced_bytes": self.peak_bytes,
            "maxrss_bytes": self.maxrss_bytes,
            "satisfied": self.satisfied,
            "repairs": self.repairs,
            "ilps": self.ilps,
            **({"baseline": self.baseline} if self.baseline else {}),
        }


def _search_once(world: World, inference: InferenceLike, allocator: str) -> tuple[float, Any, Solver]:
    robot_tree = RoboticPlanningTree(world, registry.create("allocator", allocator))
    solver = Solver(world, inference, robot_tree)
    tree = ResourcePlanningTree(world, repair=solver.repair)
    t0 = time.perf_counter()
    plan = tree.search()
    elapsed = time.perf_counter() - t0 - solver.timings["inference"]
    return elapsed, plan, solver


def run_point(
    sweep: str,
    size: int,
    repeat: int = 3,
    allocator: str = "ortools",
    baseline: str | None = None,
    inference_factory: Callable[[World], InferenceLike] | None = None,
    memory: bool = True,
) -> Point:
    world = BUILDERS[sweep](size)
    fleet_of(world)  # build the fleet arrays outside the timed region
    inner = inference_factory(world) if inference_factory else make_inference(world)
    inference = CachedInference(world, inner)
    _search_once(world, inference, allocator)  # warm-up: Spot translations, inference cache
    seconds, plan, solver = [], None, None
    for _ in range(max(1, repeat)):
        gc.collect()
        elapsed, plan, solver = _search_once(world, inference, allocator)
        seconds.append(elapsed)
    point = Point(sweep, size, seconds, PAPER[sweep].get(size))
    if plan is not None and solver is not None:
        point.satisfied = plan.satisfied
        point.repairs = len(plan.repairs)
        point.ilps = solver.robot_tree.stats.ilp_solved
    if memory:
        tracemalloc.start()
        _search_once(world, inference, allocator)
        point.peak_bytes = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    point.maxrss_bytes = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    if baseline == "monolithic":
        point.baseline = monolithic(world)
    return point


def monolithic(world: World, time_limit_s: float = 120.0) -> dict[str, float]:
    """One global ILP: a unit flow through the product (env automaton x task states) to acceptance,
    with a robot-allocation block at every task node whose region is broken.

    Variables: y_e per product edge, z_t per broken task node, x[i, t] per robot and task node.
    ``x[i, t] <= z_t``, capability cover ``sum_i x[i,t] cap_ij >= need_tj z_t``, objective
    ``c_v sum y + sum x[i,t] time_i(t)``. It is the prefix only (the decomposition also does
    n_s suffix cycles), so it understates the monolithic cost.
    """
    env = world.environment
    aut = ltl.translate(env.ltl, sorted(env.propositions))
    fleet = fleet_of(world)
    state = world.initial_state()
    started = time.perf_counter()
    solver = pywraplp.Solver.CreateSolver("SCIP")
    solver.SetTimeLimit(int(time_limit_s * 1000))
    # Product nodes (s, q); edges follow the automaton under one-proposition letters.
    edges: list[tuple[tuple[int, int], tuple[int, int]]] = []
    nodes = {(aut.initial, 0)}
    frontier = [(aut.initial, 0)]
    while frontier:
        s, q = frontier.pop()
        for letter in range(len(aut.alphabet) + 1):
            for succ in aut.successors[s][letter]:
                edges.append(((s, q), (succ, letter)))
                if (succ, letter) not in nodes:
                    nodes.add((succ, letter))
                    frontier.append((succ, letter))
    y = {e: solver.BoolVar(f"y{k}") for k, e in enumerate(edges)}
    to_sink = {n: solver.BoolVar(f"t{k}") for k, n in enumerate(sorted(nodes)) if n[0] in aut.accepting and n[1] != 0}
    inflow: dict[tuple[int, int], list[Any]] = {n: [] for n in nodes}
    outflow: dict[tuple[int, int], list[Any]] = {n: [] for n in nodes}
    for (a, b), var in y.items():
        outflow[a].append(var)
        inflow[b].append(var)
    for n, var in to_sink.items():
        outflow[n].append(var)
    root = (aut.initial, 0)
    for n in nodes:
        balance = solver.Sum(outflow[n]) - solver.Sum(inflow[n])
        solver.Add(balance == (1 if n == root else 0))
    solver.Add(solver.Sum(list(to_sink.values())) == 1)
    objective = solver.Objective()
    for var in y.values():
        objective.SetCoefficient(var, env.verification_cost)
    variables = len(y) + len(to_sink)
    for s, q in sorted(nodes):
        if q == 0:
            continue
        region = world.region_of_proposition[aut.alphabet[q - 1]]
        issue = describe(world, state, region)
        if issue is None:
            continue
        need = issue.required(world)
        times = fleet.travel_times(world.region(region).center)
        z = solver.Sum(inflow[(s, q)])
        x = [solver.BoolVar(f"x{s}_{q}_{i}") for i in range(len(fleet))]
        variables += len(x)
        for i, var in enumerate(x):
            objective.SetCoefficient(var, float(times[i]))
        for capability, amount in need.items():
            col = fleet.column(capability)
            solver.Add(solver.Sum([float(col[i]) * x[i] for i in np.flatnonzero(col > 0)]) >= amount * z)
    objective.SetMinimization()
    build = time.perf_counter() - started
    status = solver.Solve()
    return {
        "seconds": time.perf_counter() - started,
        "build_seconds": build,
        "variables": float(variables),
        "optimal": float(status == pywraplp.Solver.OPTIMAL),
    }


def default_points(sweep: str) -> list[int]:
    return sorted(PAPER[sweep])


def run(
    sweeps: Sequence[str],
    repeat: int = 3,
    points: Sequence[int] | None = None,
    allocator: str = "ortools",
    baseline: str | None = None,
    progress: Callable[[Point], None] | None = None,
    starting: Callable[[str], None] | None = None,
) -> list[Point]:
    out = []
    for sweep in sweeps:
        sizes = [p for p in default_points(sweep) if points is None or p in points] if points else default_points(sweep)
        for size in sizes:
            if starting is not None:
                starting(f"{sweep} {size}: warm-up and {repeat} timed run(s)")
            point = run_point(sweep, size, repeat=repeat, allocator=allocator, baseline=baseline)
            out.append(point)
            if progress is not None:
                progress(point)
    return out


def table(points: Sequence[Point]) -> str:
    lines = [
        f"{'sweep':<12}{'size':>7}{'median s':>12}{'paper s':>11}{'speedup':>10}{'peak MiB':>10}{'rss MiB':>9}  ok"
    ]
    for p in points:
        ratio = f"{p.ratio:,.0f}x" if p.ratio else "-"
        paper = f"{p.paper:.3f}" if p.paper else "-"
        line = (
            f"{p.sweep:<12}{p.size:>7}{p.median:>12.5f}{paper:>11}{ratio:>10}"
            f"{p.peak_bytes / 2**20:>10.1f}{p.maxrss_bytes / 2**20:>9.0f}  {'yes' if p.satisfied else 'NO'}"
        )
        if p.baseline:
            line += f"   monolithic {p.baseline['seconds']:.3f} s ({p.baseline['variables']:.0f} vars)"
        lines.append(line)
    return "\n".join(lines)
