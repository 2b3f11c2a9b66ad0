"""mrta's public Python API: what ``import mrta`` gives.

    import mrta

    world = mrta.load_world("examples/chemlab")        # a site file, checked
    report = mrta.solve(world)                          # the whole loop of Alg. 1, offline
    result = mrta.infer(world, "p1")                    # a verified robot task for one region
    verdict = mrta.verify(world, "p1", "F(p6 & F(p7 & F p1))")

    with mrta.Sensor("chemlab", "tcp/127.0.0.1:7447") as s:   # readings onto a running site
        s.publish("p1", "water", 2.5)

    with mrta.Robot("chemlab", "r1", "tcp/127.0.0.1:7447") as robot:   # a robot of the site
        for leg in robot.legs():
            ...                                         # drive to leg.position, then
            robot.arrived(leg)

Everything here is a thin, documented door to the modules that do the work
(``mrta.core.*`` offline, ``mrta.runtime.*`` on the bus); docs/api.md has the examples,
and a test runs them. Names are imported when first used, so ``import mrta`` costs
nothing: the processes of a site import ``mrta.core``/``mrta.runtime`` directly.

The package is this folder (``runtime/api/``, mapped to ``mrta`` in pyproject.toml);
``mrta.core``, ``mrta.plugins`` and ``mrta.runtime`` are the three top-level folders.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mrta.core.inference import InferenceResult
    from mrta.core.issue import State
    from mrta.core.solve import SolveReport
    from mrta.core.verify import Verdict
    from mrta.core.world import World
    from mrta.runtime.robot import Leg, Robot
    from mrta.runtime.sensor import Sensor

__all__ = [
    "Leg",
    "Robot",
    "Sensor",
    "World",
    "__version__",
    "infer",
    "load_world",
    "solve",
    "verify",
]

# Name -> (module, attribute), imported on first access (PEP 562).
_LAZY = {
    "Sensor": ("mrta.runtime.sensor", "Sensor"),
    "Robot": ("mrta.runtime.robot", "Robot"),
    "Leg": ("mrta.runtime.robot", "Leg"),
    "World": ("mrta.core.world", "World"),
}


def __getattr__(name: str) -> Any:
    if name == "__version__":
        from importlib.metadata import PackageNotFoundError, version

        try:
            found = version("mrta")
        except PackageNotFoundError:  # a source tree that was never installed
            found = "0+unknown"
        globals()["__version__"] = found
        return found
    if name in _LAZY:
        import importlib

        module, attribute = _LAZY[name]
        value = getattr(importlib.import_module(module), attribute)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'mrta' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})


def load_world(path: str | Path) -> World:
    """Read and check a site: a TOML file, or a folder holding ``world.toml`` (docs/world.md).

    Raises ``mrta.core.errors.InputError`` naming the file, table and field at fault.
    """
    from mrta.core.loader import load_world as load

    return load(path)


def solve(
    world: World,
    *,
    backend: str = "symbolic",
    allocator: str = "ortools",
    prompt_set: str = "default",
    max_regenerations: int = 3,
    state: State | None = None,
) -> SolveReport:
    """Verify the site's environment LTL offline, inferring and allocating a repair for each broken region.

    What ``mrta solve`` runs (Alg. 1: the resource planning tree, inference, the robotic
    planning tree). ``state`` replaces the world's readings (region -> resource -> amount).
    ``report.satisfied`` says whether the environment LTL holds after the repairs,
    ``report.repairs`` lists them (``region``, ``formula``, ``plan``, ``moves``), and
    ``report.plan.final`` is the site's state at the end.
    """
    from mrta.core.solve import solve as run

    return run(
        world,
        backend=backend,
        allocator=allocator,
        prompt_set=prompt_set,
        max_regenerations=max_regenerations,
        state=state,
    )


def infer(
    world: World,
    region: str,
    *,
    state: State | None = None,
    backend: str = "symbolic",
    backend_config: Mapping[str, Any] | None = None,
    prompt_set: str = "default",
    max_regenerations: int = 3,
) -> InferenceResult:
    """A verified robot task (an LTL formula over regions) that repairs ``region``, as ``mrta infer`` finds it.

    Generation → formal verification → regeneration with the failures as negative
    examples, at most ``max_regenerations`` times, then the fail-safe. ``result.ok`` and
    ``result.formula`` give the task; ``result.attempts`` every try with its verdict;
    ``result.fail_safe`` what happens when none passed. Without a task library: every call
    asks the backend. A region that meets its thresholds gives an ``InputError``.
    """
    from mrta.core.errors import InputError
    from mrta.core.inference import Inference

    current = state if state is not None else world.initial_state()
    issue = _issue(world, region, current)
    if issue is None:
        raise InputError(f"{region} meets all its thresholds: nothing to infer")
    made = Inference(
        world,
        backend=backend,
        prompt_set=prompt_set,
        max_regenerations=max_regenerations,
        backend_config=backend_config,
    )
    return made.infer(current, region)


def verify(world: World, region: str, formula: str, *, state: State | None = None) -> Verdict:
    """Check a robot formula against the issue at ``region``, as ``mrta verify`` does (SPEC §4, checks 1–3).

    ``verdict.ok``; otherwise ``verdict.reasons`` say why and ``verdict.counterexample`` is a
    run of region ids that bypasses the repair. A region that meets its thresholds needs no
    repair: every formula is accepted.
    """
    from mrta.core.verify import Verdict
    from mrta.core.verify import verify as check

    current = state if state is not None else world.initial_state()
    issue = _issue(world, region, current)
    if issue is None:
        return Verdict(ok=True, reasons=[])
    return check(world, current, issue, formula)


def _issue(world: World, region: str, state: State) -> Any:
    from mrta.core.errors import InputError
    from mrta.core.issue import describe

    if region not in world.region_by_id:
        known = ", ".join(r.id for r in world.regions)
        raise InputError(f"region {region!r}: no such region in site {world.site.name!r}; known: {known}")
    return describe(world, state, region)
