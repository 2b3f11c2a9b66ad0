"""An independent check of a solve report (``mrta solve --check``).

The planner's own searches (the two trees, the verifier's inclusions) are what is being
checked, so nothing here reuses them: each repair's visit sequence is turned into a
finite word — one region at a time, then the fleet rests with no proposition true
forever — and Spot is asked whether the repair's formula accepts it. The site's ordering
rules are checked on the same sequence, read directly from the world file, and the
allocation, the final readings and the environment's verdict from the report's numbers.

The input is the JSON document of ``mrta solve --json`` (``mrta.core.solve.report_json``),
so the check also runs on a report saved earlier or produced elsewhere.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import spot

from mrta.core.world import World

TOLERANCE = 1e-9


def visits_satisfy(formula: str, visits: Sequence[str], props: set[str]) -> bool:
    """Does the word ``visits; cycle{rest}`` (at most one proposition per letter) satisfy ``formula``?"""
    names = sorted(props | set(visits))

    def letter(region: str | None) -> str:
        return " & ".join(p if p == region else f"!{p}" for p in names) or "1"

    prefix = "; ".join(letter(v) for v in visits)
    word = spot.parse_word((prefix + "; " if prefix else "") + "cycle{" + letter(None) + "}")
    automaton = spot.translate(spot.formula(formula))
    return bool(automaton.intersects(word.as_automaton()))


def rule_violations(
    world: World, visits: Sequence[str], moves: Sequence[Mapping[str, Any]], region: str | None = None
) -> list[str]:
    """The site's ordering rules that ``visits`` breaks.

    Each rule is the weak until ``!(targets) W v`` of docs/semantics.md, read from the
    first visit: no target may be visited before the first visit of v. It binds only the
    runs it speaks about: "visit v before entering t" binds a sequence that enters t (the
    target), "visit v before fetching r" one that takes r out of a region (a move of r from
    it; the targets are the regions r was taken from, and every visit to them counts, also
    one that loaded nothing: fuelfarm → office → fuelfarm → drill breaks "the office before
    fetching fuel").
    """
    problems = []
    for rule in world.rules:
        first_v = visits.index(rule.visit) if rule.visit in visits else None
        if rule.before_visiting is not None and rule.before_visiting in visits:
            entry = visits.index(rule.before_visiting)
            if first_v is None or first_v > entry:
                problems.append(f"enters {rule.before_visiting} without visiting {rule.visit} first")
        if rule.before_fetching is not None:
            # Taking a surplus away from the repaired ``region`` is not fetching it.
            sources = {
                str(mv["from"])
                for mv in moves
                if mv.get("resource") == rule.before_fetching and mv.get("from") != region
            }
            fetch_visits = [i for i, v in enumerate(visits) if v in sources]
            if fetch_visits and (first_v is None or first_v > min(fetch_visits)):
                problems.append(f"fetches {rule.before_fetching} without visiting {rule.visit} first")
    return problems


def check_report(world: World, doc: Mapping[str, Any]) -> list[str]:
    """Every way ``doc`` (a ``mrta solve --json`` document for ``world``) is wrong; empty when it holds."""
    failures: list[str] = []
    regions = {region.id for region in world.regions}
    repairs: Sequence[Mapping[str, Any]] = doc.get("repairs") or []
    for i, repair in enumerate(repairs, 1):
        where = f"repair {i} at {repair.get('region')}"
        formula = str(repair.get("formula") or "")
        visits = [str(v) for v in repair.get("visits") or []]
        try:
            props = {str(ap) for ap in spot.atomic_prop_collect(spot.formula(formula))}
        except SyntaxError:
            failures.append(f"{where}: formula {formula!r} does not parse")
            continue
        unknown = sorted((props | set(visits)) - regions)
        if unknown:
            failures.append(f"{where}: names regions this site does not have: {', '.join(unknown)}")
        if repair.get("region") not in visits:
            failures.append(f"{where}: the visits {visits} never reach the broken region")
        if not visits_satisfy(formula, visits, props):
            failures.append(f"{where}: the visits {' -> '.join(visits) or '(none)'} do not satisfy {formula}")
        for problem in rule_violations(world, visits, repair.get("moves") or [], repair.get("region")):
            failures.append(f"{where}: {problem} (site rule)")
        allocation: Sequence[Mapping[str, Any]] = repair.get("allocation") or []
        if not allocation:
            failures.append(f"{where}: no robots allocated")
        for capability, need in (repair.get("required") or {}).items():
            have = sum(float((a.get("capabilities") or {}).get(capability, 0.0)) for a in allocation)
            if have + TOLERANCE < float(need):
                failures.append(f"{where}: {capability} allocated {have:g} < required {float(need):g}")
    final: Mapping[str, Mapping[str, float]] = doc.get("final") or {}
    # The environment LTL requires the regions its verified run inspects (docs/semantics.md,
    # "Verified"); with no verified run, every watched region.
    inspected = {str(n.get("region")) for n in doc.get("path") or [] if n.get("region")}
    required = inspected if doc.get("satisfied") else set(world.proposition_of_region)
    for region_id in (r for r in world.proposition_of_region if r in required):
        for resource, threshold in world.region(region_id).thresholds.items():
            amount = final.get(region_id, {}).get(resource)
            if threshold > 0 and (amount is None or amount < threshold - TOLERANCE):
                failures.append(f"{region_id}.{resource} ends at {amount}, below its threshold {threshold:g}")
            if threshold < 0 and (amount is None or amount > -threshold + TOLERANCE):
                failures.append(f"{region_id}.{resource} ends at {amount}, above its limit {-threshold:g}")
    if not doc.get("satisfied"):
        failures.append("the environment LTL is not verified (satisfied is false)")
    return failures
