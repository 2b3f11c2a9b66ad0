"""What "verified" means for the environment LTL, for ``mrta solve`` and ``mrta run`` alike.

The environment LTL speaks of inspections, one region at a time (``ltl``: letters ``{}``
and ``{pi_k}``): it is *verified* when the resource planning tree finds an accepting run
(the lasso with ``n_s`` suffix cycles) and every region that run inspects meets its
thresholds in the given readings — after the repairs offline (``mrta solve``: the final
readings of the chosen branch), without any pending repair live (the monitor: the current
readings). A watched region the verified run never inspects is not required by the
formula (``G(pi1 -> F pi2) & GF pi3`` holds without ever inspecting p1): it is reported
(``unrequired``), it does not decide the verdict. For a conjunction of ``GF`` every watched
region is on every run, so this is "every watched region within its thresholds".

Not verified always comes with reasons, each naming the region at fault where one is:
a repair that failed, a region broken on the run, or a formula with no accepting run over
the site's letters at all.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from mrta.core import ltl
from mrta.core.resource_tree import ResourcePlan
from mrta.core.world import World


@dataclass(frozen=True)
class EnvironmentVerdict:
    verified: bool
    reasons: tuple[str, ...] = ()
    inspected: tuple[str, ...] = ()  # regions the run inspects, in path order (empty: no run)
    # Watched regions that break their thresholds but that the verified run does not inspect.
    unrequired: dict[str, dict[str, float]] = field(default_factory=dict)


def has_accepting_run(aut: ltl.Automaton) -> bool:
    """Does some infinite word over the one-region-at-a-time letters reach an accepting cycle?"""
    reachable = _reach(aut, [aut.initial])
    return any(s in _reach(aut, _successors(aut, s)) for s in aut.accepting if s in reachable)


def _successors(aut: ltl.Automaton, s: int) -> list[int]:
    return [d for dsts in aut.successors[s] for d in dsts]


def _reach(aut: ltl.Automaton, starts: Sequence[int]) -> set[int]:
    seen = set(starts)
    todo = list(starts)
    while todo:
        for d in _successors(aut, todo.pop()):
            if d not in seen:
                seen.add(d)
                todo.append(d)
    return seen


def broken_text(world: World, region: str, broken: Mapping[str, float]) -> str:
    """ "p1 (Instrument Room) breaks its thresholds: water short by 5 L"."""
    units = {r.name: r.unit for r in world.resources}
    parts = [
        f"{res} {'short' if amount > 0 else 'over'} by {abs(amount):g}{' ' + units[res] if units.get(res) else ''}"
        for res, amount in broken.items()
    ]
    return f"{world.region(region).label} breaks its thresholds: {', '.join(parts)}"


def environment_verdict(
    world: World,
    plan: ResourcePlan,
    readings: Mapping[str, Mapping[str, float]],
    failures: Sequence[str] = (),
) -> EnvironmentVerdict:
    """Is ``world``'s environment LTL verified by ``plan`` over ``readings``? (See the module docstring.)

    ``failures`` are what the repairs reported (inference gave up, allocation failed):
    the reasons when no run was found.
    """
    watched = world.proposition_of_region

    def broken(region: str) -> dict[str, float]:
        found: dict[str, float] = world.region(region).violations(readings.get(region, {}))
        return found

    if not plan.satisfied:
        reasons = list(dict.fromkeys([*failures, *plan.failures]))
        env = world.environment
        if not has_accepting_run(ltl.translate(env.ltl, sorted(env.propositions))):
            reasons.append(
                f"the environment LTL {env.ltl} has no accepting run over the site's letters "
                "(one region is inspected at a time); no readings can satisfy it"
            )
        if not reasons:
            at_fault = [broken_text(world, r, broken(r)) for r in watched if broken(r)]
            reasons.append(
                "no run of the environment LTL inspects only regions that meet their thresholds or can be repaired"
                + (": " + "; ".join(at_fault) if at_fault else "")
            )
        return EnvironmentVerdict(False, tuple(reasons))
    inspected = tuple(dict.fromkeys(n.region for n in plan.path if n.region is not None))
    on_run = [broken_text(world, r, broken(r)) + " (the verified run inspects it)" for r in inspected if broken(r)]
    unrequired = {r: broken(r) for r in watched if r not in inspected and broken(r)}
    return EnvironmentVerdict(not on_run, tuple(on_run), inspected, unrequired)


__all__ = ["EnvironmentVerdict", "broken_text", "environment_verdict", "has_accepting_run"]
