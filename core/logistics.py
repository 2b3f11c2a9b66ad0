"""Where resources come from and go to: the site's facts applied to one issue.

``plan`` decides, for an issue and the current resource state, which suppliers (and,
when they run short, converters) can cover each deficit, which acceptors can take each
surplus, and which ordering rules add visits. The symbolic planner turns a plan into a
formula and the verifier turns it into obligations.

``site_rules`` gives the site's ordering rules that bind a repair, as LTL safety
constraints the robotic planning tree enforces on every plan (robots execute formula ∧
site rules) and the verifier assumes when it checks the task's obligations.

``apply`` is the offline execution model: the fleet walks a sequence of visits, loading
at sources before the destination, unloading there, taking surplus away and dropping it
at acceptors after it. It returns the new state, so ``mrta solve`` can run the whole
loop without a bus.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

from mrta.core.issue import Issue, State
from mrta.core.world import EPSILON, Acceptor, Converter, Supplier, World


@dataclass(frozen=True)
class Source:
    region: str
    resource: str
    amount: float
    kind: Literal["supplier", "converter"]


@dataclass(frozen=True)
class Sink:
    region: str
    resource: str
    amount: float


@dataclass(frozen=True)
class Plan:
    issue: Issue
    sources: list[Source] = field(default_factory=list)
    sinks: list[Sink] = field(default_factory=list)
    # Regions an ordering rule requires before the regions in ``before`` (rule -> targets).
    prerequisites: list[tuple[str, list[str]]] = field(default_factory=list)
    # What the site cannot provide / absorb at all under this state.
    shortfall: dict[str, float] = field(default_factory=dict)
    overflow: dict[str, float] = field(default_factory=dict)

    @property
    def feasible(self) -> bool:
        return not self.shortfall and not self.overflow

    def visits(self) -> list[str]:
        """The natural visit order: rule regions, converters, suppliers, the region, acceptors."""
        order: list[str] = []

        def add(region: str) -> None:
            if region not in order:
                order.append(region)

        firsts = {first for first, _ in self.prerequisites}
        for first in firsts:
            add(first)
        for src in sorted(self.sources, key=lambda s: s.kind != "converter"):
            add(src.region)
        add(self.issue.region)
        for sink in self.sinks:
            add(sink.region)
        return order


@dataclass(frozen=True)
class SiteIndex:
    """Suppliers, converters and acceptors by resource.

    ``World.suppliers_of`` and friends scan the whole list; called once per resource
    they made ``plan``/``apply`` quadratic in the number of resource types (10^8 steps at
    10,000 types, the paper's largest sweep).
    """

    suppliers: dict[str, list[Supplier]]
    converters: dict[str, list[Converter]]
    acceptors: dict[str, list[Acceptor]]

    def suppliers_of(self, resource: str) -> list[Supplier]:
        return self.suppliers.get(resource, [])

    def converters_to(self, resource: str) -> list[Converter]:
        return self.converters.get(resource, [])

    def acceptors_of(self, resource: str) -> list[Acceptor]:
        return self.acceptors.get(resource, [])


def site_index(world: World) -> SiteIndex:
    """The world's ``SiteIndex``, built once per world object (like ``fleet_of``)."""
    cached = world.__dict__.get("_site_index")
    if cached is None:
        suppliers: dict[str, list[Supplier]] = {}
        converters: dict[str, list[Converter]] = {}
        acceptors: dict[str, list[Acceptor]] = {}
        for s in world.suppliers:
            suppliers.setdefault(s.resource, []).append(s)
        for c in world.converters:
            converters.setdefault(c.output, []).append(c)
        for a in world.acceptors:
            acceptors.setdefault(a.resource, []).append(a)
        cached = SiteIndex(suppliers, converters, acceptors)
        world.__dict__["_site_index"] = cached
    assert isinstance(cached, SiteIndex)
    return cached


def _distance(world: World, a: str, b: str) -> float:
    pa, pb = world.region(a).center, world.region(b).center
    return math.hypot(pa[0] - pb[0], pa[1] - pb[1])


def plan(world: World, state: State, issue: Issue) -> Plan:
    """Cover each deficit from the nearest suppliers, then converters; send surplus to acceptors."""
    dest = issue.region
    index = site_index(world)
    sources: list[Source] = []
    sinks: list[Sink] = []
    shortfall: dict[str, float] = {}
    overflow: dict[str, float] = {}
    for resource, need in sorted(issue.deficits.items()):
        remaining = need
        suppliers = sorted(
            (s for s in index.suppliers_of(resource) if s.region != dest),
            key=lambda s: (_distance(world, s.region, dest), s.region),
        )
        for s in suppliers:
            take = min(world.spare(s, state), remaining)
            if take > EPSILON:
                sources.append(Source(s.region, resource, take, "supplier"))
                remaining -= take
            if remaining <= EPSILON:
                break
        converters = sorted(
            (c for c in index.converters_to(resource) if c.region != dest),
            key=lambda c: (_distance(world, c.region, dest), c.region),
        )
        for c in converters:
            if remaining <= EPSILON:
                break
            take = min(world.convertible(c, state), remaining)
            if take > EPSILON:
                sources.append(Source(c.region, resource, take, "converter"))
                remaining -= take
        if remaining > EPSILON:
            shortfall[resource] = remaining
    for resource, extra in sorted(issue.surpluses.items()):
        remaining = extra
        acceptors = sorted(
            (a for a in index.acceptors_of(resource) if a.region != dest),
            key=lambda a: (_distance(world, a.region, dest), a.region),
        )
        for a in acceptors:
            put = min(world.room(a, state), remaining)
            if put > EPSILON:
                sinks.append(Sink(a.region, resource, put))
                remaining -= put
            if remaining <= EPSILON:
                break
        if remaining > EPSILON:
            overflow[resource] = remaining
    return Plan(
        issue=issue,
        sources=sources,
        sinks=sinks,
        prerequisites=prerequisites(world, issue, sources, sinks),
        shortfall=shortfall,
        overflow=overflow,
    )


# --- what can meet each need: the choices a task leaves to the planner ------------------

# Beyond this many candidate regions for one need, enumerating covering sets would be
# exponential; the verifier then asks for "some candidate" and the symbolic planner names
# the plan's nearest cover instead.
MAX_COVER_CANDIDATES = 10


@dataclass(frozen=True)
class Candidate:
    """A region that can give (supplier, converter) or take (acceptor) some of one resource now."""

    region: str
    role: str  # "supplier", "converter", "acceptor" or "supplier and converter"
    amount: float


def source_candidates(world: World, state: State, resource: str, dest: str) -> list[Candidate]:
    """Suppliers with spare and converters with input of ``resource``, one per region."""
    index = site_index(world)
    found = [
        Candidate(s.region, "supplier", world.spare(s, state))
        for s in index.suppliers_of(resource)
        if s.region != dest and world.spare(s, state) > EPSILON
    ]
    found += [
        Candidate(c.region, "converter", world.convertible(c, state))
        for c in index.converters_to(resource)
        if c.region != dest and world.convertible(c, state) > EPSILON
    ]
    return _merge_candidates(found)


def sink_candidates(world: World, state: State, resource: str, dest: str) -> list[Candidate]:
    """Acceptors of ``resource`` with room, one per region."""
    found = [
        Candidate(a.region, "acceptor", world.room(a, state))
        for a in site_index(world).acceptors_of(resource)
        if a.region != dest and world.room(a, state) > EPSILON
    ]
    return _merge_candidates(found)


def _merge_candidates(found: list[Candidate]) -> list[Candidate]:
    """One candidate per region (a region that both supplies and converts offers the sum)."""
    merged: dict[str, Candidate] = {}
    for c in found:
        old = merged.get(c.region)
        merged[c.region] = c if old is None else Candidate(c.region, f"{old.role} and {c.role}", old.amount + c.amount)
    return list(merged.values())


def minimal_covers(candidates: Sequence[Candidate], amount: float) -> list[tuple[Candidate, ...]]:
    """Minimal sets of candidates whose summed amount covers ``amount`` (smallest sets first)."""
    minimal: list[tuple[Candidate, ...]] = []
    for size in range(1, len(candidates) + 1):
        for combo in itertools.combinations(candidates, size):
            regions = {c.region for c in combo}
            if any({c.region for c in m} <= regions for m in minimal):
                continue
            if sum(c.amount for c in combo) >= amount - EPSILON:
                minimal.append(combo)
    return minimal


@dataclass(frozen=True)
class Need:
    """One need of a repair and the sets of regions any one of which meets it.

    ``before``: a deficit, met by visiting every region of one cover before the region;
    otherwise a surplus, met by visiting every region of one cover after it. ``exact``
    says the covers are every minimal covering set (False: too many candidates to
    enumerate, the covers are each candidate alone and only bound what must be visited).
    """

    resource: str
    amount: float
    before: bool
    candidates: tuple[Candidate, ...]
    covers: tuple[tuple[Candidate, ...], ...]
    exact: bool


def needs(world: World, state: State, issue: Issue) -> list[Need]:
    """Every deficit and surplus of ``issue`` with what can meet it now (resources in name order)."""
    out = []
    for before, amounts in ((True, issue.deficits), (False, issue.surpluses)):
        for resource, amount in sorted(amounts.items()):
            find = source_candidates if before else sink_candidates
            candidates = find(world, state, resource, issue.region)
            if not candidates:
                continue
            exact = len(candidates) <= MAX_COVER_CANDIDATES
            covers = minimal_covers(candidates, amount) if exact else [(c,) for c in candidates]
            if not covers:
                # Even all of them together fall short: ask for all (the plan's shortfall is reported apart).
                covers = [tuple(candidates)]
            out.append(Need(resource, amount, before, tuple(candidates), tuple(covers), exact))
    return out


def prerequisites(
    world: World, issue: Issue, sources: Sequence[Source], sinks: Sequence[Sink]
) -> list[tuple[str, list[str]]]:
    """Ordering rules that apply to this repair: (region to visit first, regions it must precede)."""
    visited = {issue.region} | {s.region for s in sources} | {s.region for s in sinks}
    out: list[tuple[str, list[str]]] = []
    for rule in world.rules:
        if rule.before_fetching is not None:
            targets = sorted({s.region for s in sources if s.resource == rule.before_fetching})
        else:
            targets = [rule.before_visiting] if rule.before_visiting in visited else []
        if targets:
            out.append((rule.visit, targets))
    return out


@dataclass(frozen=True)
class SiteRule:
    """An ordering rule that binds one repair: no visit to ``targets`` before a visit to ``visit``.

    ``!(t1 | t2) W v`` (weak until): a run that never goes to the targets is not bound,
    so a rule binds only the runs it speaks about.
    """

    visit: str
    targets: tuple[str, ...]
    doing: str  # "fetching water" / "entering p5 (Storeroom)"
    reason: str = ""

    @property
    def formula(self) -> str:
        guarded = self.targets[0] if len(self.targets) == 1 else f"({' | '.join(self.targets)})"
        return f"!{guarded} W {self.visit}"

    @property
    def regions(self) -> tuple[str, ...]:
        return (self.visit, *self.targets)

    def text(self, world: World) -> str:
        """ "visit p6 (Key Cabinet) before entering p5 (Storeroom): the storeroom is locked …"."""
        why = f": {self.reason}" if self.reason else ""
        return f"visit {_label(world, self.visit)} before {self.doing}{why}"


def _label(world: World, region_id: str) -> str:
    region = world.region_by_id.get(region_id)
    return f"{region_id} ({region.name})" if region is not None and region.name else region_id


def fetch_regions(world: World, state: State, resource: str, dest: str) -> list[str]:
    """Regions a repair at ``dest`` could fetch ``resource`` from now: suppliers with spare, converters with input."""
    index = site_index(world)
    found = [s.region for s in index.suppliers_of(resource) if s.region != dest and world.spare(s, state) > EPSILON]
    found += [
        c.region for c in index.converters_to(resource) if c.region != dest and world.convertible(c, state) > EPSILON
    ]
    return sorted(set(found))


def site_rules(world: World, state: State, issue: Issue) -> list[SiteRule]:
    """The site's ordering rules that bind a repair of ``issue`` (SPEC §4, check 3).

    "Visit v before fetching r" binds only a repair that has r to fetch, and only runs
    that visit a region this repair could fetch r from; "visit v before entering t" binds
    every run that enters t. Both are safety constraints of the site, not the formula's job.
    """
    out: list[SiteRule] = []
    for rule in world.rules:
        if rule.before_fetching is not None:
            if rule.before_fetching not in issue.deficits:
                continue
            targets = [t for t in fetch_regions(world, state, rule.before_fetching, issue.region) if t != rule.visit]
            doing = f"fetching {rule.before_fetching}"
        else:
            target = rule.before_visiting
            if target is None or target not in world.region_by_id or target == rule.visit:
                continue
            targets = [target]
            doing = f"entering {_label(world, target)}"
        if targets and rule.visit in world.region_by_id:
            out.append(SiteRule(rule.visit, tuple(targets), doing, rule.reason))
    return out


def binding(rules: Sequence[SiteRule], regions: Iterable[str]) -> list[SiteRule]:
    """The rules that bind runs over ``regions``: those naming a target there, closed under the regions they add.

    A plan that visits only ``regions`` never reaches the targets of the other rules, so
    they hold on it trivially; a rule that binds adds its own region, which may bring
    another rule in ("the key is in the shed, and the shed needs the badge").
    """
    alphabet = set(regions)
    chosen: list[SiteRule] = []
    changed = True
    while changed:
        changed = False
        for rule in rules:
            if rule not in chosen and alphabet & set(rule.targets):
                chosen.append(rule)
                alphabet.add(rule.visit)
                changed = True
    return [r for r in rules if r in chosen]


def rules_formula(rules: Sequence[SiteRule]) -> str | None:
    """The conjunction of the rules' LTL, or ``None`` when there are none."""
    return " & ".join(f"({r.formula})" for r in rules) if rules else None


@dataclass
class Outcome:
    """What executing a repair did: the new state and the amounts actually moved."""

    state: dict[str, dict[str, float]]
    delivered: dict[str, float] = field(default_factory=dict)
    removed: dict[str, float] = field(default_factory=dict)
    # Moves in order: (from region, to region, resource, amount); "fleet" is the robots' load.
    moves: list[tuple[str, str, str, float]] = field(default_factory=list)


def apply(world: World, state: State, issue: Issue, visits: Sequence[str]) -> Outcome:
    """Execute a repair offline along ``visits`` and return the new resource state.

    The fleet loads what is still needed at every source it passes, unloads at every
    visit to the destination, picks surplus up there and drops it at the acceptors it
    visits afterwards. Order matters: a source visited only after the last visit to the
    destination, or an acceptor only before the first, moves nothing — exactly what the
    verifier's obligations guard against. Visiting the destination twice (take the
    excess water away, then bring instruments: Table III S3) works.
    """
    new: dict[str, dict[str, float]] = {r: dict(v) for r, v in state.items()}
    dest = issue.region
    carried: dict[str, float] = {}
    outcome = Outcome(state=new)
    need = _planned_loads(world, state, issue, visits)  # (region, resource) -> still to load there
    left = dict(issue.surpluses)  # still to pick up at the destination
    excess: dict[str, float] = {}  # picked up, not yet dropped
    for region in visits:
        if region != dest:
            _load(world, new, region, need, carried, outcome)
            _unload(world, new, region, excess, outcome)
            continue
        held = new.setdefault(dest, {})
        for resource, amount in list(carried.items()):
            if amount > EPSILON:
                held[resource] = held.get(resource, 0.0) + amount
                outcome.delivered[resource] = outcome.delivered.get(resource, 0.0) + amount
                outcome.moves.append(("fleet", dest, resource, amount))
                carried[resource] = 0.0
        for resource, amount in left.items():
            take = min(amount, held.get(resource, 0.0))
            if take > EPSILON:
                held[resource] = held.get(resource, 0.0) - take
                excess[resource] = excess.get(resource, 0.0) + take
                left[resource] = amount - take
                outcome.moves.append((dest, "fleet", resource, take))
    for resource, total in issue.surpluses.items():
        # What the fleet still holds, or never picked up, was not removed.
        outcome.removed[resource] = total - left.get(resource, 0.0) - excess.get(resource, 0.0)
    return outcome


def _planned_loads(world: World, state: State, issue: Issue, visits: Sequence[str]) -> dict[tuple[str, str], float]:
    """How much of each deficit to load at which visited region.

    Suppliers come first and converters cover only what they cannot, whatever the visit
    order: recycling is the fallback (the paper's p6 -> p7 -> p1 takes the reservoir's
    water and recycles the rest), not a way to spare the reservoir.
    """
    index = site_index(world)
    visited = [r for r in dict.fromkeys(visits) if r != issue.region]
    loads: dict[tuple[str, str], float] = {}
    for resource, need in issue.deficits.items():
        remaining = need
        for s in index.suppliers_of(resource):
            if s.region in visited and remaining > EPSILON:
                take = min(world.spare(s, state), remaining)
                if take > EPSILON:
                    loads[(s.region, resource)] = loads.get((s.region, resource), 0.0) + take
                    remaining -= take
        for c in index.converters_to(resource):
            if c.region in visited and remaining > EPSILON:
                take = min(world.convertible(c, state), remaining)
                if take > EPSILON:
                    loads[(c.region, resource)] = loads.get((c.region, resource), 0.0) + take
                    remaining -= take
    return loads


def _load(
    world: World,
    state: dict[str, dict[str, float]],
    region: str,
    need: dict[tuple[str, str], float],
    carried: dict[str, float],
    outcome: Outcome,
) -> None:
    index = site_index(world)
    for (where, resource), planned in need.items():
        if where != region or planned <= EPSILON:
            continue
        take = 0.0
        for s in index.suppliers_of(resource):
            if s.region == region:
                take = min(world.spare(s, state), planned)
                state[region][resource] = state[region].get(resource, 0.0) - take
                break
        for c in index.converters_to(resource):
            if c.region == region and planned - take > EPSILON:
                extra = min(world.convertible(c, state), planned - take)
                state[region][c.input] = state[region].get(c.input, 0.0) - extra / c.ratio
                take += extra
                break
        if take > EPSILON:
            need[(where, resource)] = planned - take
            carried[resource] = carried.get(resource, 0.0) + take
            outcome.moves.append((region, "fleet", resource, take))


def _unload(
    world: World, state: dict[str, dict[str, float]], region: str, excess: dict[str, float], outcome: Outcome
) -> None:
    for resource, amount in excess.items():
        if amount <= EPSILON:
            continue
        for a in site_index(world).acceptors_of(resource):
            if a.region == region:
                put = min(world.room(a, state), amount)
                held = state.setdefault(region, {})
                held[resource] = held.get(resource, 0.0) + put
                excess[resource] = amount - put
                outcome.moves.append(("fleet", region, resource, put))
                break


def remaining_problems(world: World, state: Mapping[str, Mapping[str, float]], region: str) -> dict[str, float]:
    """Violations left at ``region`` after a repair (empty when it is restored)."""
    broken: dict[str, float] = world.region(region).violations(state.get(region, {}))
    return broken
