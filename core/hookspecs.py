"""Every hook mrta calls, in one module.

Plugins implement these with ``@hookimpl`` and are found two ways: the built-in ones
listed in ``mrta.plugins.DEFAULT_PLUGINS`` and third-party ones installed with an entry
point in the group ``mrta`` (``[project.entry-points.mrta] myplugin = "my_pkg.plugin"``).
Built-ins are ordinary plugins: they use exactly these hooks.

Each hook receives a ``register`` callback (the style of Simon Willison's ``llm``):
call it once per thing the plugin provides, with a unique name. Names are what launch
files, ``--backend``/``--allocator`` flags and ``mrta plugins`` use.
"""

from __future__ import annotations

from collections.abc import Callable

import pluggy

PROJECT = "mrta"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec
def register_backends(register: Callable[..., None]) -> None:
    """Register LLM backends that generate robot LTL formulas.

    Call ``register(name, factory)``; ``factory(**config)`` returns an object with
    ``generate(request) -> str`` (see ``mrta.core.inference.Backend``). The built-in
    backends are ``symbolic`` (default, no network), ``openai``, ``ollama``,
    ``transformers`` and ``replay``.
    """


@hookspec
def register_prompt_sets(register: Callable[..., None]) -> None:
    """Register prompt sets: ``register(name, prompt_set)``.

    A prompt set renders the paper's prompts P1 (generation), P2 (verification) and P3
    (regeneration) from an inference request (see ``mrta.core.inference.PromptSet``).
    """


@hookspec
def register_allocators(register: Callable[..., None]) -> None:
    """Register allocation solvers for problem (8): ``register(name, factory)``.

    ``factory(**config)`` returns an object with ``solve(problem) -> AllocationResult``
    (see ``mrta.core.allocation.Allocator``). Built-ins: ``ortools`` (default) and ``greedy``.
    """


@hookspec
def register_robot_types(register: Callable[..., None]) -> None:
    """Register robot types for the simulator: ``register(name, robot_type)``.

    A robot type gives the body (shape, size, colour), default speed and capabilities
    of a robot class (see ``mrta.plugins.robots``).
    """


def hook_names() -> list[str]:
    """The names of every hook above (a test checks that each one has a test)."""
    return [name for name, value in globals().items() if name.startswith("register_") and callable(value)]
