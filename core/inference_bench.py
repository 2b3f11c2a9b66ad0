"""The inference benchmark of Table IV, on the chemical laboratory (``mrta bench inference``).

Scenarios come in the paper's four kinds: single/multi resource × single/multi region
(SS, SM, MS, MM). Each is a random set of broken thresholds on the lab rooms; a
multi-region scenario repairs its regions one after the other, each on the state the
previous repair left. A method succeeds on a scenario when, for every region, the
formal verifier accepts its formula and executing the formula's shortest accepted visit
sequence with the offline model (``logistics.apply``) restores the region.

Methods: ``symbolic`` (the Inference Module with the symbolic backend, regeneration on)
and ``rule_based`` (the paper's rule-based baseline: a fixed template
``F(supplier & F region)`` per broken resource, conjoined, with no verification loop).
"""

from __future__ import annotations

import random
import statistics
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec

from mrta.core import logistics
from mrta.core.inference import Inference
from mrta.core.issue import Issue, State, describe
from mrta.core.verify import alphabet, shortest_visits, verify
from mrta.core.world import World

KINDS = ("SS", "SM", "MS", "MM")
METHODS = ("symbolic", "rule_based")
# The regions a scenario may break: the paper's laboratory rooms.
LAB_ROOMS = ("p1", "p2", "p3", "p4", "p5")


@dataclass(frozen=True)
class Breakage:
    region: str
    resource: str
    direction: int  # +1 deficit, -1 surplus
    threshold: float
    reading: float


@dataclass(frozen=True)
class Scenario:
    kind: str
    breakages: tuple[Breakage, ...]

    @property
    def regions(self) -> list[str]:
        return list(dict.fromkeys(b.region for b in self.breakages))


def chemlab() -> World:
    """The example laboratory from the source tree (``examples/chemlab/world.toml``)."""
    from mrta.core.loader import load_world

    return load_world(Path(__file__).resolve().parent.parent / "examples" / "chemlab" / "world.toml")


def _options(world: World, region: str) -> list[tuple[str, int]]:
    """(resource, direction) breakages the site can repair at ``region``."""
    out = []
    for resource in sorted(world.resource_by_name):
        if any(s.region != region for s in world.suppliers_of(resource)) or any(
            c.region != region for c in world.converters_to(resource)
        ):
            out.append((resource, +1))
        if any(a.region != region for a in world.acceptors_of(resource)):
            out.append((resource, -1))
    return out


def scenario(world: World, kind: str, rng: random.Random) -> Scenario:
    """One random scenario of ``kind``: 1 or 2–3 regions, 1 or 2–3 broken resources each."""
    multi_region, multi_resource = kind[1] == "M", kind[0] == "M"
    rooms = [r for r in LAB_ROOMS if r in world.region_by_id and _options(world, r)]
    regions = rng.sample(rooms, rng.randint(2, min(3, len(rooms))) if multi_region else 1)
    breakages: list[Breakage] = []
    for region in regions:
        options = _options(world, region)
        resources = sorted({res for res, _ in options})
        count = rng.randint(2, min(3, len(resources))) if multi_resource and len(resources) > 1 else 1
        for resource in rng.sample(resources, count):
            direction = rng.choice([d for res, d in options if res == resource])
            need = float(rng.randint(1, 3))
            threshold = rng.choice([4.0, 5.0, 6.0, 8.0])
            reading = threshold - need if direction > 0 else threshold + need
            breakages.append(Breakage(region, resource, direction, threshold * direction, reading))
    return Scenario(kind, tuple(breakages))


def materialise(world: World, sc: Scenario) -> World:
    """``world`` with the scenario's regions holding its readings and only its thresholds."""
    regions = []
    for region in world.regions:
        mine = [b for b in sc.breakages if b.region == region.id]
        if mine:
            region = msgspec.structs.replace(
                region,
                resources={**region.resources, **{b.resource: b.reading for b in mine}},
                thresholds={b.resource: b.threshold for b in mine},
            )
        regions.append(region)
    return msgspec.structs.replace(world, regions=regions)


# --- methods: (world, state, issue) -> (formula or None, regenerations) -----------------

Method = Callable[[World, State, Issue], tuple[str | None, int]]


def symbolic(world: World, state: State, issue: Issue) -> tuple[str | None, int]:
    result = Inference(world, backend="symbolic").infer(state, issue.region)
    return result.formula, result.regenerations


def rule_based(world: World, state: State, issue: Issue) -> tuple[str | None, int]:
    """A fixed template per resource: fetch at its first listed supplier, then go to the region."""
    parts = []
    for resource in issue.resources:
        suppliers = world.suppliers_of(resource)
        parts.append(f"F({suppliers[0].region} & F {issue.region})" if suppliers else f"F {issue.region}")
    return " & ".join(parts), 0


def attempt(world: World, sc: Scenario, method: Method) -> dict[str, Any]:
    """Run one method on one scenario: every region in turn, on the state the last repair left."""
    site = materialise(world, sc)
    state: State = site.initial_state()
    props = alphabet(site)
    seconds, regenerations, formulas = 0.0, 0, []
    ok = True
    for region in sc.regions:
        issue = describe(site, state, region)
        if issue is None:
            continue  # an earlier repair fixed it on the way
        t = time.perf_counter()
        formula, nr = method(site, state, issue)
        accepted = formula is not None and verify(site, state, issue, formula).ok
        seconds += time.perf_counter() - t
        regenerations += nr
        formulas.append(formula)
        visits = shortest_visits(formula, props) if accepted and formula is not None else None
        if visits is None:
            ok = False
            break
        outcome = logistics.apply(site, state, issue, visits)
        state = outcome.state
        if logistics.remaining_problems(site, state, region):
            ok = False
            break
    return {"ok": ok, "seconds": seconds, "regenerations": regenerations, "formulas": formulas}


def run(repeat: int = 10, seed: int = 0, world: World | None = None) -> dict[str, Any]:
    """``repeat`` random scenarios of each kind; success rate and time per method (Table IV)."""
    if repeat < 1:
        raise ValueError("repeat must be at least 1")
    site = world if world is not None else chemlab()
    rng = random.Random(seed)
    scenarios = [scenario(site, kind, rng) for kind in KINDS for _ in range(repeat)]
    methods: Mapping[str, Method] = {"symbolic": symbolic, "rule_based": rule_based}
    report: dict[str, Any] = {"site": site.site.name, "repeat": repeat, "seed": seed, "methods": {}}
    for name, method in methods.items():
        runs = [(sc, attempt(site, sc, method)) for sc in scenarios]
        row: dict[str, Any] = {
            "success_rate": sum(r["ok"] for _, r in runs) / len(runs),
            "time_s": statistics.fmean(r["seconds"] for _, r in runs),
            "regenerations": sum(r["regenerations"] for _, r in runs),
        }
        for kind in KINDS:
            mine = [r for sc, r in runs if sc.kind == kind]
            row[f"SR-{kind}"] = sum(r["ok"] for r in mine) / len(mine)
        report["methods"][name] = row
    report["scenarios"] = [
        {"kind": sc.kind, "breakages": [msgspec.to_builtins(b) for b in sc.breakages]} for sc in scenarios
    ]
    return report
