"""The inference benchmark of Table IV, on the chemical laboratory (``mrta bench inference``).

Scenarios come in the paper's four kinds: single/multi resource × single/multi region
(SS, SM, MS, MM). Each is a random set of broken thresholds on the lab rooms; a
multi-region scenario repairs its regions one after the other, each on the state the
previous repair left. A method succeeds on a scenario when, for every region, the
formal verifier accepts its formula and executing the formula's shortest accepted visit
sequence with the offline model (``logistics.apply``) restores the region.

Methods: ``symbolic`` (the Inference Module with the symbolic backend, regeneration on),
or any backend given by name (``run(backend="transformers", backend_config=…)``, with
``max_regenerations`` 0 for the paper's "w/o regeneration" row); ``rule_based`` (the
paper's rule-based baseline: a fixed template ``F(supplier & F region)`` per broken
resource, conjoined, with no verification loop); and ``heuristic`` (the paper's heuristic
optimisation baseline, which "constructs the visiting sequence based on task priorities
and precedence constraints": broken resources by priority — the largest shortfall first
— each served by suppliers in order of what they can spare until the shortfall is
covered, every source before the region and every acceptor after it, as one nested-``F``
sequence; it knows suppliers and acceptors but not converters, and is not verified).
"""

from __future__ import annotations

import random
import statistics
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec

from mrta.core import logistics
from mrta.core.inference import Inference
from mrta.core.issue import Issue, State, describe
from mrta.core.verify import alphabet, shortest_visits, verify
from mrta.core.world import EPSILON, World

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

    return load_world(Path(__file__).resolve().parents[2] / "examples" / "chemlab" / "world.toml")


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
    # The paper's laboratory rooms; at another site, the regions its environment LTL watches.
    rooms = [r for r in LAB_ROOMS if r in world.region_by_id and _options(world, r)] or [
        r for r in world.proposition_of_region if _options(world, r)
    ]
    if not rooms:
        raise ValueError(f"site {world.site.name!r} has no region the benchmark can break and repair")
    regions = rng.sample(rooms, rng.randint(2, min(3, len(rooms))) if multi_region and len(rooms) > 1 else 1)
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


def heuristic(world: World, state: State, issue: Issue) -> tuple[str | None, int]:
    """The visiting sequence by priority and precedence: sources by what they spare, the region, acceptors."""
    before: list[str] = []
    for resource, short in sorted(issue.deficits.items(), key=lambda item: (-item[1], item[0])):
        suppliers = sorted(
            (s for s in world.suppliers_of(resource) if s.region != issue.region),
            key=lambda s: (-world.spare(s, state), s.region),
        )
        covered = 0.0
        for s in suppliers:
            if covered >= short - EPSILON:
                break
            before.append(s.region)
            covered += world.spare(s, state)
    after = [
        world.acceptors_of(resource)[0].region
        for resource in sorted(issue.surpluses)
        if world.acceptors_of(resource) and world.acceptors_of(resource)[0].region != issue.region
    ]
    visits = [*dict.fromkeys(before), issue.region, *dict.fromkeys(after)]
    return _sequence(visits), 0


def _sequence(visits: Sequence[str]) -> str:
    """``F(a & F(b & F c))``: the visits in this order."""
    text = f"F {visits[-1]}"
    for region in reversed(visits[:-1]):
        text = f"F({region} & {text})"
    return text


def with_backend(name: str, backend: Any, max_regenerations: int = 3) -> Method:
    """The Inference Module with one backend object (a local model loads once for every scenario)."""

    def method(world: World, state: State, issue: Issue) -> tuple[str | None, int]:
        result = Inference(world, backend=backend, backend_name=name, max_regenerations=max_regenerations).infer(
            state, issue.region
        )
        return result.formula, result.regenerations

    return method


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
        visits = shortest_visits(_with_rules(site, state, issue, formula), props) if accepted and formula else None
        if visits is None:
            ok = False
            break
        outcome = logistics.apply(site, state, issue, visits)
        state = outcome.state
        if logistics.remaining_problems(site, state, region):
            ok = False
            break
    return {"ok": ok, "seconds": seconds, "regenerations": regenerations, "formulas": formulas}


def _with_rules(world: World, state: State, issue: Issue, formula: str) -> str:
    """What the robots execute: the formula ∧ the site rules that bind its regions."""
    from mrta.core import ltl
    from mrta.core.verify import executed

    text = str(ltl.parse(formula))
    return str(executed(text, logistics.binding(logistics.site_rules(world, state, issue), ltl.propositions(text))))


def run(
    repeat: int = 10,
    seed: int = 0,
    world: World | None = None,
    backend: str | None = None,
    backend_config: Mapping[str, Any] | None = None,
    max_regenerations: int = 3,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """``repeat`` random scenarios of each kind; success rate and time per method (Table IV).

    ``backend`` names the backend whose row is measured (default ``symbolic``), beside the
    rule-based and heuristic baselines; it is created (and checked) once.
    """
    if repeat < 1:
        raise ValueError("repeat must be at least 1")
    if max_regenerations < 0:
        raise ValueError("max_regenerations must be 0 or more")
    site = world if world is not None else chemlab()
    rng = random.Random(seed)
    scenarios = [scenario(site, kind, rng) for kind in KINDS for _ in range(repeat)]
    measured: Method = symbolic
    name = "symbolic"
    if backend is not None and (backend != "symbolic" or backend_config or max_regenerations != 3):
        from mrta.core.inference import check_backend

        name = backend if max_regenerations else f"{backend} (w/o regeneration)"
        measured = with_backend(backend, check_backend(backend, backend_config), max_regenerations)
    methods: Mapping[str, Method] = {name: measured, "rule_based": rule_based, "heuristic": heuristic}
    report: dict[str, Any] = {
        "site": site.site.name,
        "repeat": repeat,
        "seed": seed,
        "backend": backend or "symbolic",
        "backend_config": dict(backend_config or {}),
        "max_regenerations": max_regenerations,
        "methods": {},
    }
    for name, method in methods.items():
        runs = []
        for i, sc in enumerate(scenarios, 1):
            runs.append((sc, attempt(site, sc, method)))
            if progress is not None:
                progress(f"{name}: scenario {i}/{len(scenarios)} ({sc.kind}) {'ok' if runs[-1][1]['ok'] else 'failed'}")
        row: dict[str, Any] = {
            "success_rate": sum(r["ok"] for _, r in runs) / len(runs),
            "time_s": statistics.fmean(r["seconds"] for _, r in runs),
            "regenerations": sum(r["regenerations"] for _, r in runs),
        }
        for kind in KINDS:
            mine = [r for sc, r in runs if sc.kind == kind]
            row[f"SR-{kind}"] = sum(r["ok"] for r in mine) / len(mine)
        report["methods"][name] = row
        report.setdefault("runs", {})[name] = [
            {"kind": sc.kind, "ok": r["ok"], "formulas": r["formulas"], "seconds": r["seconds"]} for sc, r in runs
        ]
    report["scenarios"] = [
        {"kind": sc.kind, "breakages": [msgspec.to_builtins(b) for b in sc.breakages]} for sc in scenarios
    ]
    return report


# --- the loop with model-like answers (``mrta bench inference``, per site) --------------------

SITES = ("chemlab", "warehouse", "greenhouse")
MAX_ORACLE_VISITS = 5


def example(site: str) -> World:
    """An example site from the source tree (``examples/<site>/world.toml``)."""
    from mrta.core.loader import load_world

    return load_world(Path(__file__).resolve().parents[2] / "examples" / site / "world.toml")


def repairs_every_run(world: World, state: State, issue: Issue, formula: str) -> bool:
    """Ground truth, independent of the verifier's obligations: does every finishing run repair the issue?

    Every visit word of up to ``MAX_ORACLE_VISITS`` visits over the formula's regions, the
    rule regions it brings in and the broken region, that formula ∧ site rules accepts
    (the runs the planner may execute), is executed with the offline model
    (``logistics.apply``); the formula is right when there is such a run and every one of
    them restores the region. Regions outside that alphabet could only add sources.
    """
    from mrta.core import ltl
    from mrta.core.errors import LTLError
    from mrta.core.verify import executed, resting_states

    try:
        text = str(ltl.parse(formula, known=set(alphabet(world))))
    except LTLError:
        return False
    rules = logistics.binding(logistics.site_rules(world, state, issue), [*ltl.propositions(text), issue.region])
    props = sorted({*ltl.propositions(text), issue.region, *(r for rule in rules for r in rule.regions)})
    aut = ltl.translate(executed(text, rules), props)
    rest = resting_states(aut)
    mutex_ok = True
    found = False
    stack: list[tuple[tuple[str, ...], frozenset[int]]] = [((), frozenset({aut.initial}))]

    def closure(states: frozenset[int]) -> frozenset[int]:
        # Idling (the void letter) between visits is free: the run may take it any number of times.
        seen = set(states)
        todo = list(states)
        while todo:
            for d in aut.successors[todo.pop()][ltl.VOID]:
                if d not in seen:
                    seen.add(d)
                    todo.append(d)
        return frozenset(seen)

    while stack and mutex_ok:
        word, states = stack.pop()
        states = closure(states)
        if states & rest:
            found = True
            if not _repaired(world, state, issue, word):
                return False
        if len(word) < MAX_ORACLE_VISITS:
            for region in props:
                nxt = frozenset(d for s in states for d in aut.successors[s][aut.letter_of(region)])
                if nxt:
                    stack.append(((*word, region), nxt))
    return found


def _repaired(world: World, state: State, issue: Issue, visits: Sequence[str]) -> bool:
    """The region is restored and every surplus was dropped at an acceptor (not left on the robots)."""
    outcome = logistics.apply(world, state, issue, visits)
    dropped = all(outcome.removed.get(r, 0.0) >= a - EPSILON for r, a in issue.surpluses.items())
    return dropped and not logistics.remaining_problems(world, outcome.state, issue.region)


def model_like(repeat: int = 5, seed: int = 0, sites: tuple[str, ...] = SITES) -> dict[str, Any]:
    """The Inference loop with the ``mimic`` backend at each site: how the verifier fares on model-like answers.

    Every broken watched region of a site's initial state is one task, ``repeat`` times with
    different seeds. Each answer is labelled right or wrong by ``repairs_every_run``;
    the report counts right answers accepted, wrong ones caught, regenerations per task,
    fail-safes, and whether the accepted formula's plan (formula ∧ site rules, Tree^A)
    repairs the region and keeps the rules.
    """
    from mrta.core import registry
    from mrta.core.robot_tree import RoboticPlanningTree

    if repeat < 1:
        raise ValueError("repeat must be at least 1")
    report: dict[str, Any] = {"repeat": repeat, "seed": seed, "sites": {}}
    for site in sites:
        world = example(site)
        state: State = world.initial_state()
        tree = RoboticPlanningTree(world, registry.create("allocator", "ortools"))
        row = dict.fromkeys(
            ("tasks", "right", "right_accepted", "wrong", "wrong_caught", "regenerations", "fail_safes", "plans_ok"), 0
        )
        styles: dict[str, int] = {}
        seconds = 0.0
        for region in world.proposition_of_region:
            issue = describe(world, state, region)
            if issue is None:
                continue
            for k in range(repeat):
                inference = Inference(world, backend="mimic", backend_config={"seed": seed * 1000 + k})
                t = time.perf_counter()
                result = inference.infer(state, region)
                seconds += time.perf_counter() - t
                row["tasks"] += 1
                row["regenerations"] += result.regenerations
                row["fail_safes"] += result.fail_safe is not None
                for a in result.attempts:
                    if a.formula is None:
                        continue
                    right = repairs_every_run(world, state, issue, a.formula)
                    row["right" if right else "wrong"] += 1
                    row["right_accepted" if right else "wrong_caught"] += a.ok if right else not a.ok
                    key = f"{'right' if right else 'wrong'}-{'accepted' if a.ok else 'rejected'}"
                    styles[key] = styles.get(key, 0) + 1
                if result.ok and result.formula is not None:
                    rules = logistics.site_rules(world, state, issue)
                    plan = tree.plan(result.formula, issue.required(world), rules=rules)
                    visits = plan.visits
                    kept = all(
                        g not in visits or (r.visit in visits and visits.index(r.visit) < visits.index(g))
                        for r in logistics.binding(rules, visits)
                        for g in r.targets
                    )
                    row["plans_ok"] += plan.feasible and kept and _repaired(world, state, issue, visits)
        out: dict[str, Any] = dict(row)
        out["regenerations_per_task"] = row["regenerations"] / row["tasks"] if row["tasks"] else 0.0
        out["time_s"] = seconds
        out["outcomes"] = styles
        report["sites"][site] = out
    return report


def model_like_text(result: dict[str, Any]) -> str:
    """One line per site: right answers accepted, wrong ones caught, NR per task, fail-safes, plans."""
    lines = [
        f"inference loop with model-like answers (backend mimic, {result['repeat']} seed(s) per task; "
        "right/wrong by executing every run)",
        f"{'site':<12}{'tasks':>6}{'right acc.':>12}{'wrong caught':>14}{'NR/task':>9}{'fail-safe':>11}"
        f"{'plans ok':>10}",
    ]
    for site, r in result["sites"].items():
        lines.append(
            f"{site:<12}{r['tasks']:>6}{r['right_accepted']:>7}/{r['right']:<4}{r['wrong_caught']:>9}/{r['wrong']:<4}"
            f"{r['regenerations_per_task']:>9.2f}{r['fail_safes']:>11}{r['plans_ok']:>6}/{r['tasks']:<3}"
        )
    return "\n".join(lines)
