"""What ``mrta world check`` finds beyond the schema: a site that loads but cannot work.

Errors (exit 2, each naming file, table and field): an environment LTL with no accepting
run over the site's letters (one region inspected at a time: ``GF pi1 & GF pi3 & G pi2``
has none), and a threshold of a watched region on a resource no robot can carry (its
repair could never be allocated). Warnings: a watched threshold no supplier, converter or
acceptor can ever restore, or that all of them together cannot restore from today's
readings.
"""

from __future__ import annotations

from mrta.core import logistics, ltl
from mrta.core.errors import WorldError
from mrta.core.fleet import fleet_of
from mrta.core.verdict import has_accepting_run
from mrta.core.world import EPSILON, World


def _where(world: World, region: str, resource: str) -> str:
    index = next(i for i, r in enumerate(world.regions) if r.id == region)
    return f"regions[{index}] ({region}).thresholds.{resource}"


def errors(world: World) -> list[WorldError]:
    """What makes the site unable to work at all, one ``WorldError`` per problem."""
    out: list[WorldError] = []
    env = world.environment
    if not has_accepting_run(ltl.translate(env.ltl, sorted(env.propositions))):
        out.append(
            WorldError(
                world.source,
                "environment.ltl",
                f"{env.ltl} has no accepting run over the site's letters: one region is inspected at a time, "
                "so no readings can ever satisfy it; drop or weaken a conjunct (G pi_k leaves no step for another "
                "region)",
            )
        )
    have = fleet_of(world).totals()
    for region in world.proposition_of_region:
        for resource, threshold in world.region(region).thresholds.items():
            capability = world.capability_for(resource)
            if threshold and have.get(capability, 0.0) <= EPSILON:
                out.append(
                    WorldError(
                        world.source,
                        _where(world, region, resource),
                        f"no robot can carry {resource} (no robot has {capability}), so a repair of this "
                        f"threshold could never be allocated; add a robot with {capability} or drop the threshold",
                    )
                )
    return out


def warnings(world: World) -> list[str]:
    """Watched thresholds that no supplier (converter, acceptor) can restore, now or ever."""
    out: list[str] = []
    state = world.initial_state()
    units = {r.name: r.unit for r in world.resources}
    for region in world.proposition_of_region:
        held = state.get(region, {})
        for resource, threshold in world.region(region).thresholds.items():
            if not threshold:
                continue
            unit = f" {units[resource]}" if units.get(resource) else ""
            where = f"{world.source}: {_where(world, region, resource)}"
            amount = held.get(resource, 0.0)
            if threshold > 0:
                found = logistics.source_candidates(world, state, resource, region)
                givers = [s.region for s in world.suppliers if s.resource == resource and s.region != region]
                givers += [c.region for c in world.converters if c.output == resource and c.region != region]
                if not givers:
                    out.append(
                        f"{where}: no supplier or converter of {resource}: a shortage here can never be repaired"
                    )
                elif amount + sum(c.amount for c in found) < threshold - EPSILON:
                    out.append(
                        f"{where}: {region} holds {amount:g}{unit} of at least {threshold:g}{unit}, and all suppliers "
                        f"and converters of {resource} together can give only {sum(c.amount for c in found):g}{unit} now"
                    )
            else:
                room = logistics.sink_candidates(world, state, resource, region)
                if not any(a.resource == resource and a.region != region for a in world.acceptors):
                    out.append(f"{where}: no acceptor of {resource}: an excess here can never be taken away")
                elif amount - sum(c.amount for c in room) > -threshold + EPSILON:
                    out.append(
                        f"{where}: {region} holds {amount:g}{unit} of at most {-threshold:g}{unit}, and all acceptors "
                        f"of {resource} together can take only {sum(c.amount for c in room):g}{unit} now"
                    )
    return out


__all__ = ["errors", "warnings"]
