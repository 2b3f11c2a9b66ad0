"""The plugin module named by the ``mrta`` entry point: one ``@hookimpl`` per kind.

Each hook receives ``register`` and calls it once per thing it provides, with a name
unique across everything installed (``mrta plugins`` lists them).
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from mrta.core.allocation import AllocationProblem, AllocationResult, infeasible, result_for
from mrta.core.hookspecs import hookimpl
from mrta.core.inference import GenerationRequest

# Plugins log through the standard library; a process shows INFO lines with its own prefix.
log = logging.getLogger("mrta_hello")


class HelloBackend:
    """An "LLM" that always proposes the same shape: fetch from the first supplier, then go."""

    name = "hello"

    def __init__(self, **config: object) -> None:
        self.config = config

    def generate(self, request: GenerationRequest) -> str:
        # A real backend sends ``request.prompt`` to a model and returns its answer; this
        # one answers from the facts, like the built-in ``symbolic`` backend it defers to.
        from mrta.core import registry

        formula = str(registry.create("backend", "symbolic").generate(request))
        log.info("hello backend proposes %s for %s", formula, request.issue.region)
        return formula


class HelloPrompts:
    """A prompt set that reuses the default templates with a friendlier first line."""

    name = "hello"

    def render(
        self, kind: str, world: object, state: object, issue: object, attempts: object, formula: str | None = None
    ) -> str:
        # Look the default up when used, not at registration: the registry is being built then.
        from mrta.core import registry

        base = registry.lookup("prompt_set", "default")
        return "Hello! " + base.render(kind, world, state, issue, attempts, formula)


class NearestFirst:
    """A greedy allocator: take robots by travel time until every capability is covered."""

    name = "nearest-first"

    def solve(self, problem: AllocationProblem) -> AllocationResult:
        chosen: list[int] = []
        need = dict(problem.required)
        for i in problem.times.argsort():
            if all(v <= 1e-9 for v in need.values()):
                break
            gives = {c: float(problem.fleet.column(c)[i]) for c in need}
            if any(gives[c] > 0 and need[c] > 1e-9 for c in need):
                chosen.append(int(i))
                need = {c: need[c] - gives[c] for c in need}
        if any(v > 1e-9 for v in need.values()):
            return infeasible(problem, self.name)
        log.info("nearest-first allocates %d robot(s) to %s", len(chosen), problem.region)
        return result_for(problem, chosen, self.name)


@hookimpl
def register_backends(register: Callable[..., None]) -> None:
    register("hello", HelloBackend)


@hookimpl
def register_prompt_sets(register: Callable[..., None]) -> None:
    register("hello", HelloPrompts())


@hookimpl
def register_allocators(register: Callable[..., None]) -> None:
    register("nearest-first", NearestFirst)


@hookimpl
def register_robot_types(register: Callable[..., None]) -> None:
    from mrta.plugins.robots.types import RobotType

    register(
        "hello_bot",
        RobotType(
            name="hello_bot",
            shape="sphere",
            radius=0.3,
            height=0.6,
            colour=(1.0, 0.8, 0.0, 1.0),
            capabilities={"carry_water": 2.0},
        ),
    )
