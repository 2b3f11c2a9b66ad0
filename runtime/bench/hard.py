"""``mrta bench hard``: the hard instance families, timed cold and warm, beside the LP floor.

For each point (``mrta.runtime.bench.instances`` builds the world from a seed):

- **cold**: a fresh ``python -m mrta.runtime.bench.hard cold FAMILY SIZE`` process builds the
  world, translates with Spot, runs inference and the whole offline loop once and exits;
  the wall time of that process is what a user waits for. Its peak RSS is reported.
- **warm**: in this process, after one warm-up run (Spot translations and inference
  cached, as the paper's sweeps do), the tree search with fresh allocators and memos.
- **ilps**: the allocation problems actually solved in one run (memo hits excluded).
- **LP floor**: the same problems' LP relaxations, each built over the whole fleet and
  solved by HiGHS with nothing else: no exact allocator can be faster than reading its
  problem and solving the relaxation, so ``warm / floor`` says how close to it we are.

Every family is generated from a seed, and a branch and bound's time varies from one
instance of a family to the next far more than anything else: a point runs over
``seeds`` seeds and reports the distribution (median, p90, max) and the worst seed,
each seed beside its own LP floor.

``objectives`` compares the two allocation objectives on random plans (``compare_objectives``).
"""

from __future__ import annotations

import functools
import gc
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mrta.core import cover, registry
from mrta.core.allocation import AllocationProblem, AllocationResult, Allocator
from mrta.core.fleet import fleet_of
from mrta.core.resource_tree import ResourcePlanningTree
from mrta.core.robot_tree import RoboticPlanningTree
from mrta.core.solve import CachedInference, Solver, make_inference
from mrta.core.world import World
from mrta.runtime.bench import instances


def _regions_of(k: int, seed: int) -> World:
    return instances.regions_world(k, seed=seed)


# family -> size -> world builder from a seed. Sizes are robots, resource types or regions.
FAMILIES: dict[str, dict[int, Callable[[int], World]]] = {
    "fleet": {
        15_000: lambda seed: instances.fleet_world(15_000, types=5, broken=5, per_region=3, seed=seed),
        100_000: lambda seed: instances.fleet_world(100_000, types=5, broken=5, per_region=3, seed=seed),
    },
    "fleet10": {15_000: lambda seed: instances.fleet_world(15_000, types=10, broken=6, per_region=4, seed=seed)},
    "types": {10_000: lambda seed: instances.types_world(10_000, robots=300, seed=seed)},
    "regions": {k: functools.partial(_regions_of, k) for k in (10, 20, 50)},
}
SEEDS = 20  # seeds per point by default
DESCRIPTION = {
    "fleet": "robots, 5 real-valued types (1–3 per robot), 5 regions x 3 resources, needs 40–400",
    "fleet10": "robots, 10 types, 6 regions x 4 resources",
    "types": "resource types, 300 robots, values distinct per robot",
    "regions": "regions GF pi1 & … & GF piK, n_s = 2, every region broken",
}
TARGETS = {  # (family, size) -> (seconds, which time, which statistic over the seeds); issues 11 and 21
    ("fleet", 15_000): (2.0, "warm", "max"),  # and median <= 1 s
    ("fleet", 100_000): (5.0, "warm", "max"),
    ("fleet10", 15_000): (3.0, "warm", "max"),
    ("types", 10_000): (3.0, "cold", "max"),
    ("regions", 20): (1.0, "cold", "max"),
    ("regions", 50): (5.0, "cold", "max"),
}


@dataclass
class SeedRun:
    """One seed of a point: its times (each the median of ``repeat`` runs), its LP floor, what it solved."""

    seed: int
    cold_s: float | None = None
    warm_s: float | None = None
    floor_s: float | None = None
    ilps: int = 0
    satisfied: bool = False
    repairs: int = 0
    gaps: int = 0  # allocations not proven optimal (a time limit); 0 without one
    peak_rss_bytes: int = 0

    def as_dict(self) -> dict[str, Any]:
        return {
            "seed": self.seed,
            "cold_s": self.cold_s,
            "warm_s": self.warm_s,
            "lp_floor_s": self.floor_s,
            "ilps": self.ilps,
            "satisfied": self.satisfied,
            "repairs": self.repairs,
            "not_proven_optimal": self.gaps,
            "peak_rss_bytes": self.peak_rss_bytes,
        }


def quantile(xs: Sequence[float], q: float) -> float:
    """The ``q`` quantile by linear interpolation between order statistics (numpy's default)."""
    return float(np.quantile(np.asarray(xs, dtype=np.float64), q))


@dataclass
class HardPoint:
    family: str
    size: int
    seeds: list[SeedRun] = field(default_factory=list)

    def _of(self, what: str) -> list[float]:
        return [v for r in self.seeds if (v := getattr(r, what)) is not None]

    def stats(self, what: str) -> dict[str, Any] | None:
        """Median, p90 and max of ``what`` (``cold_s``, ``warm_s``, ``floor_s``) over the seeds, and the worst seed."""
        runs = [r for r in self.seeds if getattr(r, what) is not None]
        if not runs:
            return None
        xs = [float(getattr(r, what)) for r in runs]
        worst = max(runs, key=lambda r: float(getattr(r, what)))
        return {
            "median_s": statistics.median(xs),
            "p90_s": quantile(xs, 0.9),
            "max_s": max(xs),
            "worst_seed": worst.seed,
            "worst_seed_lp_floor_s": worst.floor_s,
        }

    @property
    def cold(self) -> float | None:
        xs = self._of("cold_s")
        return statistics.median(xs) if xs else None

    @property
    def warm(self) -> float | None:
        xs = self._of("warm_s")
        return statistics.median(xs) if xs else None

    @property
    def floor(self) -> float | None:
        xs = self._of("floor_s")
        return statistics.median(xs) if xs else None

    @property
    def peak_rss_bytes(self) -> int:
        return max((r.peak_rss_bytes for r in self.seeds), default=0)

    @property
    def satisfied(self) -> bool:
        return bool(self.seeds) and all(r.satisfied for r in self.seeds)

    @property
    def ilps(self) -> int:
        return max((r.ilps for r in self.seeds), default=0)

    def as_dict(self) -> dict[str, Any]:
        target = TARGETS.get((self.family, self.size))
        ratios = [r.warm_s / r.floor_s for r in self.seeds if r.warm_s and r.floor_s]
        return {
            "family": self.family,
            "size": self.size,
            "seeds": len(self.seeds),
            "cold_median_s": self.cold,
            "warm_median_s": self.warm,
            "lp_floor_s": self.floor,
            "cold": self.stats("cold_s"),
            "warm": self.stats("warm_s"),
            "warm_over_floor": statistics.median(ratios) if ratios else None,
            "warm_over_floor_max": max(ratios) if ratios else None,
            "ilps": self.ilps,
            "peak_rss_bytes": self.peak_rss_bytes,
            "satisfied": self.satisfied,
            "repairs": max((r.repairs for r in self.seeds), default=0),
            "not_proven_optimal": sum(r.gaps for r in self.seeds),
            "per_seed": [r.as_dict() for r in self.seeds],
            "target": {"seconds": target[0], "on": target[1], "statistic": target[2]} if target else None,
        }


class Recording:
    """An allocator that records the problems it is asked (for the LP floor) and counts solves."""

    def __init__(self, inner: Allocator) -> None:
        self.inner = inner
        self.name = inner.name
        self.problems: list[AllocationProblem] = []
        self.results: list[AllocationResult] = []

    def solve(self, problem: AllocationProblem) -> AllocationResult:
        self.problems.append(problem)
        result = self.inner.solve(problem)
        self.results.append(result)
        return result

    def team_bounds(self, problem: AllocationProblem) -> Any:
        """The inner allocator's ``team_bounds`` (an LP, not an ILP: not recorded), when it has one."""
        ask = getattr(self.inner, "team_bounds", None)
        return ask(problem) if ask is not None else None


def _search(world: World, inference: CachedInference, allocator: str) -> tuple[float, Any, Recording]:
    recorder = Recording(registry.create("allocator", allocator))
    solver = Solver(world, inference, RoboticPlanningTree(world, recorder))
    tree = ResourcePlanningTree(world, repair=solver.repair)
    t0 = time.perf_counter()
    plan = tree.search()
    return time.perf_counter() - t0 - solver.timings["inference"], plan, recorder


def lp_floor(problems: Sequence[AllocationProblem]) -> float:
    """Seconds to build and solve, with HiGHS, the LP relaxation of each problem over the whole fleet."""
    total = 0.0
    for problem in problems:
        fleet = problem.fleet
        column = {name: j for j, name in enumerate(fleet.capability_names)}
        names = [c for c, a in problem.required.items() if a > 0 and c in column]
        if not names:
            continue
        t0 = time.perf_counter()
        values = fleet.capabilities[:, [column[c] for c in names]]
        needs = np.array([problem.required[c] for c in names])
        cover.lp_relaxation(values, needs, problem.times)
        total += time.perf_counter() - t0
    return total


def cold_run(family: str, size: int, allocator: str = "ortools", seed: int = 0) -> float:
    """Wall time of a fresh process that builds the point's world and solves it once; fills nothing else."""
    t0 = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-m", "mrta.runtime.bench.hard", "cold", family, str(size), allocator, str(seed)],
        capture_output=True,
        text=True,
        check=False,
        env={**os.environ, "PYTHONWARNINGS": "ignore"},
    )
    elapsed = time.perf_counter() - t0
    if out.returncode != 0:
        raise RuntimeError(f"cold run of {family} {size} failed: {out.stderr.strip().splitlines()[-1:]}")
    doc = json.loads(out.stdout.strip().splitlines()[-1])
    _last_cold.update(doc)
    return elapsed


_last_cold: dict[str, Any] = {}


def run_point(
    family: str,
    size: int,
    repeat: int = 1,
    allocator: str = "ortools",
    cold: bool = True,
    say: Callable[[str], None] | None = None,
    seeds: Sequence[int] = (0,),
) -> HardPoint:
    """The point over ``seeds``; per seed ``repeat`` cold and warm runs (their medians) and its LP floor."""
    point = HardPoint(family, size)
    for seed in seeds:
        run = run_seed(family, size, seed, repeat, allocator, cold, say)
        point.seeds.append(run)
        if say is not None:  # each seed as it ends: a long bench never keeps everything for the end
            say(
                f"{family} {size} seed {seed}: cold {_s(run.cold_s)} s, warm {_s(run.warm_s)} s, "
                f"LP floor {_s(run.floor_s)} s, {run.ilps} ILPs, {'satisfied' if run.satisfied else 'NOT satisfied'}"
            )
    return point


def run_seed(
    family: str,
    size: int,
    seed: int,
    repeat: int = 1,
    allocator: str = "ortools",
    cold: bool = True,
    say: Callable[[str], None] | None = None,
) -> SeedRun:
    say = say or (lambda _: None)
    run = SeedRun(seed)
    if cold:
        times = []
        for k in range(repeat):
            say(f"{family} {size} seed {seed}: cold process {k + 1}/{repeat}")
            times.append(cold_run(family, size, allocator, seed))
            run.peak_rss_bytes = max(run.peak_rss_bytes, int(_last_cold.get("maxrss_bytes", 0)))
        run.cold_s = statistics.median(times)
    say(f"{family} {size} seed {seed}: building the world, warm-up run")
    world = FAMILIES[family][size](seed)
    fleet_of(world)
    inference = CachedInference(world, make_inference(world))
    _search(world, inference, allocator)
    warm: list[float] = []
    floors: list[float] = []
    for k in range(repeat):
        say(f"{family} {size} seed {seed}: warm run {k + 1}/{repeat}")
        gc.collect()
        elapsed, plan, recorder = _search(world, inference, allocator)
        warm.append(elapsed)
        run.satisfied = bool(plan.satisfied)
        run.repairs = len(plan.repairs)
        run.ilps = int(getattr(recorder.inner, "solved", len(recorder.problems)))
        run.gaps = sum(1 for r in recorder.results if r.gap > 0)
        if k == 0 or floors[0] < 2.0:  # a slow floor (HiGHS on 10^5 columns) is taken once
            floors.append(lp_floor(_distinct(recorder.problems)))
    run.warm_s, run.floor_s = statistics.median(warm), statistics.median(floors)
    if not cold:
        run.peak_rss_bytes = peak_rss()  # of this bench process (no cold run to ask)
    return run


def _distinct(problems: Sequence[AllocationProblem]) -> list[AllocationProblem]:
    seen: set[tuple[Any, ...]] = set()
    out = []
    for p in problems:
        key = (p.region, tuple(sorted(p.required.items())), p.times.tobytes())
        if key not in seen:
            seen.add(key)
            out.append(p)
    return out


def points(family: str) -> list[int]:
    return sorted(FAMILIES[family])


def table(rows: Sequence[HardPoint]) -> str:
    """One line per point: cold and warm as median / p90 / max over the seeds, the worst seed beside its floor."""
    head = (
        f"{'family':<9}{'size':>8}{'seeds':>6}{'cold med/p90/max s':>22}{'warm med/p90/max s':>22}"
        f"{'worst seed (floor s)':>22}{'floor med s':>12}{'ILPs':>6}{'RSS MiB':>9}  ok  target"
    )
    lines = [head]
    for p in rows:
        target = TARGETS.get((p.family, p.size))
        cold, warm = p.stats("cold_s"), p.stats("warm_s")
        worst = f"{warm['worst_seed']} ({_s(warm['worst_seed_lp_floor_s'])})" if warm else "-"
        lines.append(
            f"{p.family:<9}{p.size:>8}{len(p.seeds):>6}{_triple(cold):>22}{_triple(warm):>22}{worst:>22}"
            f"{_s(p.floor):>12}{p.ilps:>6}{p.peak_rss_bytes / 2**20:>9.0f}  {'yes' if p.satisfied else 'NO ':<3} "
            + (f"{target[2]} <= {target[0]:g} s {target[1]}" if target else "")
        )
    return "\n".join(lines)


def _triple(stats: dict[str, Any] | None) -> str:
    if stats is None:
        return "-"
    return f"{stats['median_s']:.2f}/{stats['p90_s']:.2f}/{stats['max_s']:.2f}"


def _s(x: float | None) -> str:
    return f"{x:.3f}" if x is not None else "-"


# --- the two objectives on random plans ----------------------------------------------------
def compare_objectives(plans: int = 300, seed: int = 0) -> dict[str, Any]:
    """How often, and by how much, the makespan objective's plan beats (8)'s on random plans.

    A random plan: 6–40 robots (real-valued capabilities and speeds) on a 20 x 20 floor,
    a need of 1–2 capabilities, a random visit sequence of 1–4 regions. Each objective
    picks a team; the plan's makespan is (10)–(11): the slowest robot's travel time to the
    first region plus the rest of the route at the slowest robot's speed. Reported: the
    share of plans the makespan team finishes sooner (and later), the makespan saved,
    and the summed travel time (8) it costs extra — once with the route known to the
    allocator (``route``: ``tail`` set) and once as the robotic planning tree allocates,
    at the first task node before the route is known (``first_hop``: no tail).
    """
    from mrta.core.fleet import Fleet

    rng = np.random.default_rng(seed)
    by_sum = registry.create("allocator", "ortools")
    by_makespan = registry.create("allocator", "ortools", objective="makespan")
    feasible = 0
    differ = {"route": 0, "first_hop": 0}
    worse = {"route": 0, "first_hop": 0}
    saved: dict[str, list[float]] = {"route": [], "first_hop": []}
    extra: dict[str, list[float]] = {"route": [], "first_hop": []}
    for k in range(plans):
        n = int(rng.integers(6, 41))
        names = ("carry_a", "carry_b")
        caps = rng.uniform(1.0, 5.0, size=(n, 2)) * (rng.random((n, 2)) < 0.6)
        fleet = Fleet(
            ids=tuple(f"r{i}" for i in range(n)),
            classes=("robot",) * n,
            positions=rng.uniform(0, 20, (n, 2)),
            speeds=rng.uniform(0.5, 1.5, n),
            capability_names=names,
            capabilities=caps,
        )
        stops = rng.uniform(0, 20, size=(int(rng.integers(1, 5)), 2))
        tail = float(np.hypot(*np.diff(stops, axis=0).T).sum()) if len(stops) > 1 else 0.0
        totals = caps.sum(axis=0)
        required = {c: float(t * rng.uniform(0.1, 0.5)) for c, t in zip(names, totals, strict=True) if t > 0}
        if rng.random() < 0.5 and len(required) > 1:
            required.pop(names[int(rng.integers(0, 2))])
        times = fleet.travel_times((float(stops[0, 0]), float(stops[0, 1])))
        problem = AllocationProblem(fleet, f"plan{k}", times, required, tail=tail)
        first_hop = AllocationProblem(fleet, f"plan{k}", times, required)
        a, b, c = by_sum.solve(problem), by_makespan.solve(problem), by_makespan.solve(first_hop)
        if not (a.feasible and b.feasible and c.feasible):
            continue
        feasible += 1
        ma = _plan_makespan(fleet, times, a.chosen, tail)
        for key, team in (("route", b), ("first_hop", c)):
            mb = _plan_makespan(fleet, times, team.chosen, tail)
            if mb < ma - 1e-9:
                differ[key] += 1
                saved[key].append((ma - mb) / ma)
                extra[key].append((team.objective - a.objective) / a.objective if a.objective > 0 else 0.0)
            elif mb > ma + 1e-9:
                worse[key] += 1
    out: dict[str, Any] = {"plans": feasible}
    for key in ("route", "first_hop"):
        out[key] = {
            "shorter": differ[key],
            "shorter_share": differ[key] / feasible if feasible else 0.0,
            "longer": worse[key],
            "makespan_saved_median": statistics.median(saved[key]) if saved[key] else 0.0,
            "makespan_saved_max": max(saved[key]) if saved[key] else 0.0,
            "summed_time_extra_median": statistics.median(extra[key]) if extra[key] else 0.0,
        }
    return out


def _plan_makespan(fleet: Any, times: Any, chosen: tuple[int, ...], tail: float) -> float:
    if not chosen:
        return 0.0
    idx = list(chosen)
    return float(times[idx].max() + tail / fleet.speeds[idx].min())


def peak_rss() -> int:
    """This process's peak resident set in bytes: VmHWM (Linux), else ru_maxrss.

    ``ru_maxrss`` of a child started by fork + exec also counts the parent's image it was
    forked from (a bench process holding a 10^5-robot world), VmHWM only its own.
    """
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _cold_main(family: str, size: int, allocator: str, seed: int = 0) -> int:
    from mrta.core.solve import solve

    world = FAMILIES[family][size](seed)
    report = solve(world, allocator=allocator)
    doc = {
        "satisfied": report.satisfied,
        "repairs": len(report.repairs),
        "total_s": report.timings["total"],
        "maxrss_bytes": peak_rss(),
    }
    print(json.dumps(doc))
    return 0


if __name__ == "__main__":
    if len(sys.argv) >= 4 and sys.argv[1] == "cold":
        allocator = sys.argv[4] if len(sys.argv) > 4 else "ortools"
        sys.exit(_cold_main(sys.argv[2], int(sys.argv[3]), allocator, int(sys.argv[5]) if len(sys.argv) > 5 else 0))
    print("usage: python -m mrta.runtime.bench.hard cold FAMILY SIZE [ALLOCATOR [SEED]]", file=sys.stderr)
    sys.exit(2)
