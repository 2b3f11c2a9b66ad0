"""Issues: what is wrong at one region, in amounts (equation (7)) and in words.

An ``Issue`` is what the Environment Module hands the Inference Module when a region
breaks its thresholds: each broken resource as a deficit (bring this much) or a
surplus (take this much away), the readings and thresholds involved, and the
capability amounts the fleet must cover.
"""

from __future__ import annotations

from collections.abc import Mapping

import msgspec

from mrta.core.world import World

State = Mapping[str, Mapping[str, float]]


class Issue(msgspec.Struct, frozen=True, kw_only=True):
    region: str
    # resource -> amount to bring (threshold > 0 broken) ...
    deficits: dict[str, float] = {}
    # ... or to take away (threshold < 0 broken); both positive, |r - |R|| of (7).
    surpluses: dict[str, float] = {}
    readings: dict[str, float] = {}
    thresholds: dict[str, float] = {}

    @property
    def broken(self) -> dict[str, float]:
        """Resource -> amount to move, as in ``mrta solve --json`` (``broken``)."""
        return {**self.deficits, **self.surpluses}

    @property
    def resources(self) -> list[str]:
        return sorted(self.broken)

    def signature(self) -> str:
        """The abstract signature (region, resource kinds and directions, not amounts).

        The task library keys verified formulas by it: the same kind of trouble at the
        same region is repaired by the same formula, whatever the amounts.
        """
        kinds = [f"+{r}" for r in sorted(self.deficits)] + [f"-{r}" for r in sorted(self.surpluses)]
        return f"{self.region}:{','.join(kinds)}"

    def required(self, world: World) -> dict[str, float]:
        """Capability -> summed amount the allocated robots must cover."""
        need: dict[str, float] = {}
        for resource, amount in self.broken.items():
            capability = world.capability_for(resource)
            need[capability] = need.get(capability, 0.0) + amount
        return need

    def text(self, world: World) -> str:
        """The issue in plain words, filled from a fixed template (the paper's "current issue").

        "The water in the Instrument Room (p1) is insufficient: 3 L of at least 8 L."
        "The instruments in the Analytical Chemistry Laboratory (p4) are insufficient: 2 pcs of at least 4 pcs."
        """
        region = world.region(self.region)
        place = f"the {region.name} ({region.id})" if region.name else region.id
        sentences = []
        for resource in self.resources:
            unit = world.resource_by_name[resource].unit
            amount = self.readings.get(resource, 0.0)
            threshold = self.thresholds[resource]
            u = f" {unit}" if unit else ""
            verb = "are" if is_plural(resource) else "is"
            if resource in self.deficits:
                sentences.append(
                    f"The {resource} in {place} {verb} insufficient: {amount:g}{u} of at least {threshold:g}{u}."
                )
            else:
                sentences.append(
                    f"The {resource} in {place} {verb} excessive: {amount:g}{u} where at most {-threshold:g}{u} "
                    "is allowed."
                )
        return " ".join(sentences)


def is_plural(noun: str) -> bool:
    """A resource name read as an English plural ("instruments", "parcels"; not "glass", "gas").

    Resource names are site-chosen nouns; the suffix rule covers the usual ones and keeps
    mass nouns (water, reagent) and -ss/-us/-is words singular.
    """
    word = noun.strip().lower().split()[-1] if noun.strip() else ""
    return word.endswith("s") and not word.endswith(("ss", "us", "is", "gas"))


def describe(world: World, state: State, region_id: str) -> Issue | None:
    """The issue at ``region_id`` under ``state``, or ``None`` when it meets its thresholds."""
    region = world.region(region_id)
    held = state.get(region_id, {})
    broken = region.violations(held)
    if not broken:
        return None
    return Issue(
        region=region_id,
        deficits={r: a for r, a in broken.items() if a > 0},
        surpluses={r: -a for r, a in broken.items() if a < 0},
        readings={r: float(held.get(r, 0.0)) for r in broken},
        thresholds={r: region.thresholds[r] for r in broken},
    )
