"""The world model: a site described in TOML, loaded into msgspec Structs.

A site has task regions holding resources with thresholds, the resources and the robot
capability that moves each, what the site can do with resources (suppliers, acceptors,
converters, ordering rules), a robot fleet, and the environment LTL. ``load_world``
reads and validates a file; every problem is a ``WorldError`` naming the file, the
table/field and what to do.

Threshold sign convention (equation (1) of the paper): a threshold ``x > 0`` means
"at least x", ``x < 0`` means "at most |x|", ``0`` (or absent) means no requirement.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Collection, Mapping

import msgspec

from mrta.core.errors import BadValueError

# Tolerance for comparing resource amounts: readings are floats and repairs add and
# subtract them, so exact comparison would flag 7.999999999 as a shortage of 8.
EPSILON = 1e-9

# The largest magnitude a number of a site may have: amounts, thresholds, capabilities,
# coordinates, speeds, whether read from a site file, the command line, a sensor or the
# bus. Real sites stay many orders of magnitude below it; a value beyond it is a typo or a
# broken sensor, and letting it in would make every sum and comparison meaningless.
MAX_MAGNITUDE = 1e9


def value_problem(value: float, *, non_negative: bool = False) -> str | None:
    """Why ``value`` may not enter mrta, or ``None`` when it may.

    Refused: NaN, ±inf, anything with ``|value| > MAX_MAGNITUDE``, and, with
    ``non_negative`` (amounts held, capabilities), anything below 0 — beyond ``EPSILON``,
    so that a repair's arithmetic (``8 - 3 - 5`` in floats) never loses a message.
    """
    if isinstance(value, bool) or not isinstance(value, int | float):
        return f"{value!r} is not a number"
    if math.isnan(value):
        return "nan is not a number; give a finite value"
    if math.isinf(value):
        return f"{value} is not finite; give a finite value"
    if abs(value) > MAX_MAGNITUDE:
        return f"{value:g} is beyond the bound of {MAX_MAGNITUDE:g} in magnitude (a typo or a broken sensor?)"
    if non_negative and value < -EPSILON:
        return f"{value:g} is negative; an amount is 0 or more"
    return None


def all_good(values: Collection[float], *, non_negative: bool = False) -> bool:
    """True when no number of ``values`` has a ``value_problem``; fast (C loops), for large tables.

    A NaN or ±inf makes the sum NaN or infinite; with none present, ``min`` and ``max`` are
    exact. False also for anything that is not a plain collection of numbers: the caller
    then looks at the values one by one to say which is wrong.
    """
    if not values:
        return True
    try:
        total, low, high = sum(values), min(values), max(values)
    except TypeError:
        return False
    if isinstance(total, bool) or not isinstance(total, int | float) or not math.isfinite(total):
        return False
    return low >= -MAX_MAGNITUDE and high <= MAX_MAGNITUDE and (not non_negative or low >= -EPSILON)


def check_value(value: float, what: str, *, non_negative: bool = False) -> float:
    """``value`` as a float, or ``BadValueError("<what>: <why>")``."""
    problem = value_problem(value, non_negative=non_negative)
    if problem is not None:
        raise BadValueError(f"{what}: {problem}")
    return float(value)


class _Base(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Common options: immutable, keyword-only, unknown TOML keys are errors."""


class Site(_Base, frozen=True, kw_only=True):
    name: str
    title: str = ""
    # Region the fleet returns to when inference gives up (the fail-safe).
    standby: str | None = None
    # Seconds the allocation process may take per plan before it answers with the best
    # plan found and its gap (then proves it in the background); None: its default.
    plan_deadline: float | None = None


class Environment(_Base, frozen=True, kw_only=True):
    """The environment LTL and what its propositions mean."""

    ltl: str
    # Environment proposition -> region id (``pi1 = "p1"``).
    propositions: dict[str, str]
    # n_s: how many accepting cycles the resource planning tree verifies.
    suffix_cycles: int = 2
    # c_v: the cost of one verification/exploration step.
    verification_cost: float = 1.0


class Resource(_Base, frozen=True, kw_only=True):
    name: str
    unit: str = ""
    # The robot capability that moves this resource; defaults to ``carry_<name>``.
    capability: str = ""

    @property
    def capability_name(self) -> str:
        return self.capability or f"carry_{self.name}"


class Region(_Base, frozen=True, kw_only=True, dict=True):
    """A task region o_i = (centre, resources held, thresholds)."""

    id: str
    name: str = ""
    center: tuple[float, float]
    resources: dict[str, float] = {}
    thresholds: dict[str, float] = {}

    @property
    def label(self) -> str:
        return f"{self.id} {self.name}".strip()

    def check_resource(self, amounts: Mapping[str, float] | None = None) -> bool:
        """CheckResource of equation (1): do ``amounts`` (default: held) meet every threshold?"""
        return not self.violations(amounts)

    def violations(self, amounts: Mapping[str, float] | None = None) -> dict[str, float]:
        """Broken resources -> amount to move, |r - |R|| (equation (7)).

        Positive for a deficit (bring this much), negative for a surplus (take this much away).
        """
        held = self.resources if amounts is None else amounts
        broken: dict[str, float] = {}
        for resource, threshold in self.thresholds.items():
            amount = held.get(resource, 0.0)
            if threshold > 0 and amount < threshold - EPSILON:
                broken[resource] = threshold - amount
            elif threshold < 0 and amount > -threshold + EPSILON:
                broken[resource] = -(amount + threshold)
        return broken

    def lower_bound(self, resource: str) -> float:
        threshold = self.thresholds.get(resource, 0.0)
        return threshold if threshold > 0 else 0.0

    def upper_bound(self, resource: str) -> float:
        threshold = self.thresholds.get(resource, 0.0)
        return -threshold if threshold < 0 else math.inf


class Supplier(_Base, frozen=True, kw_only=True):
    """A region that can give a resource away, keeping ``keep`` (and its own lower threshold)."""

    region: str
    resource: str
    keep: float = 0.0


class Acceptor(_Base, frozen=True, kw_only=True):
    """A region that takes surplus of a resource (a wastewater area), up to ``capacity``."""

    region: str
    resource: str
    capacity: float | None = None


class Converter(_Base, frozen=True, kw_only=True):
    """A region that turns ``input`` it holds into ``output`` at ``ratio`` (recycling)."""

    region: str
    input: str
    output: str
    ratio: float = 1.0


class OrderingRule(_Base, frozen=True, kw_only=True):
    """``visit`` must come before fetching a resource, or before visiting a region."""

    visit: str
    before_fetching: str | None = None
    before_visiting: str | None = None
    reason: str = ""


class Robot(_Base, frozen=True, kw_only=True):
    id: str
    robot_class: str = msgspec.field(name="class", default="robot")
    position: tuple[float, float]
    speed: float = 1.0
    # Capability name -> value; several per robot are allowed (Remark 5).
    capabilities: dict[str, float]


class Area(_Base, frozen=True, kw_only=True):
    min: tuple[float, float]
    max: tuple[float, float]


class FleetSpec(_Base, frozen=True, kw_only=True):
    """A fleet generated from a seed, for large scales."""

    robot_class: str = msgspec.field(name="class", default="robot")
    count: int
    seed: int = 0
    id_prefix: str = ""
    speed: tuple[float, float] = (1.0, 1.0)
    spawn: Area
    # Capability name -> (low, high), drawn uniformly.
    capabilities: dict[str, tuple[float, float]]
    # Draw whole numbers (crates, instruments) rather than reals.
    integer: bool = True

    @property
    def prefix(self) -> str:
        return self.id_prefix or self.robot_class


class Obstacle(_Base, frozen=True, kw_only=True):
    """An axis-aligned wall or obstacle on the floor plan (for the simulator's path planner)."""

    name: str = ""
    min: tuple[float, float]
    max: tuple[float, float]


class World(_Base, frozen=True, kw_only=True, dict=True):
    """A whole site. Build it with ``load_world`` (or ``World.from_dict``) to get it validated."""

    site: Site
    environment: Environment
    resources: list[Resource]
    regions: list[Region]
    suppliers: list[Supplier] = []
    acceptors: list[Acceptor] = []
    converters: list[Converter] = []
    rules: list[OrderingRule] = []
    robots: list[Robot] = []
    fleets: list[FleetSpec] = []
    obstacles: list[Obstacle] = []
    include: list[str] = []
    # Where this world came from, for messages; set by the loader.
    source: str = ""

    # --- lookups -----------------------------------------------------------------
    @functools.cached_property
    def region_by_id(self) -> dict[str, Region]:
        return {r.id: r for r in self.regions}

    @functools.cached_property
    def resource_by_name(self) -> dict[str, Resource]:
        return {r.name: r for r in self.resources}

    def region(self, region_id: str) -> Region:
        return self.region_by_id[region_id]

    @functools.cached_property
    def region_of_proposition(self) -> dict[str, str]:
        return dict(self.environment.propositions)

    @functools.cached_property
    def proposition_of_region(self) -> dict[str, str]:
        return {region: prop for prop, region in self.environment.propositions.items()}

    def capability_for(self, resource: str) -> str:
        return self.resource_by_name[resource].capability_name

    # Indexed once: a scan of every supplier per resource is quadratic at 10^4 resource types.
    @functools.cached_property
    def _suppliers_by_resource(self) -> dict[str, list[Supplier]]:
        out: dict[str, list[Supplier]] = {}
        for s in self.suppliers:
            out.setdefault(s.resource, []).append(s)
        return out

    @functools.cached_property
    def _acceptors_by_resource(self) -> dict[str, list[Acceptor]]:
        out: dict[str, list[Acceptor]] = {}
        for a in self.acceptors:
            out.setdefault(a.resource, []).append(a)
        return out

    def suppliers_of(self, resource: str) -> list[Supplier]:
        return list(self._suppliers_by_resource.get(resource, ()))

    def acceptors_of(self, resource: str) -> list[Acceptor]:
        return list(self._acceptors_by_resource.get(resource, ()))

    def converters_to(self, resource: str) -> list[Converter]:
        return [c for c in self.converters if c.output == resource]

    # --- resource state ------------------------------------------------------------
    def initial_state(self) -> dict[str, dict[str, float]]:
        """Region id -> resource -> amount, as read from the site file."""
        return {r.id: dict(r.resources) for r in self.regions}

    def spare(self, supplier: Supplier, state: Mapping[str, Mapping[str, float]]) -> float:
        """How much ``supplier`` can give now without breaking its own lower threshold."""
        region = self.region(supplier.region)
        amount = state.get(region.id, {}).get(supplier.resource, 0.0)
        keep = max(supplier.keep, region.lower_bound(supplier.resource))
        return max(0.0, amount - keep)

    def room(self, acceptor: Acceptor, state: Mapping[str, Mapping[str, float]]) -> float:
        """How much more ``acceptor`` can take without passing its capacity or upper threshold."""
        region = self.region(acceptor.region)
        amount = state.get(region.id, {}).get(acceptor.resource, 0.0)
        limit = region.upper_bound(acceptor.resource)
        if acceptor.capacity is not None:
            limit = min(limit, acceptor.capacity)
        return max(0.0, limit - amount)

    def convertible(self, converter: Converter, state: Mapping[str, Mapping[str, float]]) -> float:
        """How much ``output`` ``converter`` can produce from the input it holds now."""
        amount = state.get(converter.region, {}).get(converter.input, 0.0)
        return max(0.0, amount * converter.ratio)

    # --- robots -------------------------------------------------------------------
    @property
    def robot_count(self) -> int:
        return len(self.robots) + sum(f.count for f in self.fleets)

    @property
    def standby_region(self) -> Region | None:
        return self.region_by_id.get(self.site.standby) if self.site.standby else None
