"""Every hook has a test, built-ins are ordinary plugins, and the registry explains its errors."""

from __future__ import annotations

import ast
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest

from mrta.core import hookspecs, registry
from mrta.core.errors import InputError
from mrta.core.hookspecs import hookimpl

from .conftest import ROOT

HOOKS = sorted(registry.KINDS.items(), key=lambda item: item[1])  # (kind, hook)


def _hook_tests() -> dict[str, set[str]]:
    """``test_hook_<name>`` functions anywhere in tests/ -> the hook implementations they define."""
    found: dict[str, set[str]] = {}
    for path in sorted((ROOT / "tests").glob("test_*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.FunctionDef) and node.name.startswith("test_hook_"):
                found[node.name] = {
                    inner.name
                    for inner in ast.walk(node)
                    if isinstance(inner, ast.FunctionDef)
                    and any(ast.unparse(d) == "hookimpl" for d in inner.decorator_list)
                }
    return found


def test_every_hook_has_a_test():
    """Datasette's rule: a hook without a test is a hook nobody can rely on.

    Each hook ``h`` needs a test named ``test_hook_<h>`` (in any test module) that plugs in
    a plugin implementing ``h`` itself, so adding a hook without its test fails here.
    """
    hooks = hookspecs.hook_names()
    assert sorted(hooks) == sorted(registry.KINDS.values())
    tests = _hook_tests()
    for hook in hooks:
        assert f"test_hook_{hook}" in tests, f"no test_hook_{hook} in tests/"
        assert hook in tests[f"test_hook_{hook}"], f"test_hook_{hook} does not implement {hook}"


@contextmanager
def _plugged(plugin: object) -> Iterator[None]:
    """A third-party plugin registered for the duration of a test, as an entry point would be."""
    pm = registry.plugin_manager()
    pm.register(plugin, name="test-plugin")
    registry.registry.cache_clear()
    try:
        yield
    finally:
        pm.unregister(plugin)
        registry.registry.cache_clear()


def test_hook_register_backends(chemlab):
    from mrta.core.inference import Inference

    class Plugin:
        @hookimpl
        def register_backends(self, register):
            class Fixed:
                def generate(self, request):
                    return "F(p7 & F(p6 & F p1))" if request.issue.region == "p1" else "F p1"

            register("fixed", Fixed)

    with _plugged(Plugin()):
        result = Inference(chemlab, backend="fixed").infer(chemlab.initial_state(), "p1")
        assert result.ok and result.formula == "F(p7 & F(p6 & F p1))"
    assert "fixed" not in registry.registry("backend")


def test_hook_register_prompt_sets(chemlab):
    from mrta.core.inference import Inference

    prompts: list[str] = []

    class Plugin:
        @hookimpl
        def register_prompt_sets(self, register):
            class Short:
                def render(self, kind, world, state, issue, attempts, formula=None):
                    return f"{kind}: repair {issue.region}"

            register("short", Short())

        @hookimpl
        def register_backends(self, register):
            class Echo:
                def generate(self, request):
                    prompts.append(request.prompt)
                    return "F(p7 & F(p6 & F p1))"

            register("echo", Echo)

    with _plugged(Plugin()):
        Inference(chemlab, backend="echo", prompt_set="short").infer(chemlab.initial_state(), "p1")
    assert prompts and prompts[0] == "generation: repair p1"


def test_hook_register_allocators(chemlab):
    from mrta.core.allocation import AllocationProblem, result_for
    from mrta.core.fleet import fleet_of

    class Plugin:
        @hookimpl
        def register_allocators(self, register):
            class Everyone:
                name = "everyone"

                def solve(self, problem):
                    return result_for(problem, range(len(problem.times)), self.name)

            register("everyone", lambda **config: Everyone())

    fleet = fleet_of(chemlab)
    problem = AllocationProblem(fleet, "p1", np.ones(len(fleet)), {"carry_water": 1.0})
    with _plugged(Plugin()):
        result = registry.create("allocator", "everyone").solve(problem)
    assert result.solver == "everyone" and result.chosen == tuple(range(len(fleet)))


def test_hook_register_robot_types():
    from mrta.plugins.robots import robot_type
    from mrta.plugins.robots.types import RobotType

    class Plugin:
        @hookimpl
        def register_robot_types(self, register):
            register("test_crane", RobotType(name="test_crane", shape="box", radius=0.6))

    with _plugged(Plugin()):
        assert robot_type("test_crane").shape == "box"
    assert robot_type("test_crane").name != "test_crane"  # unknown again: the generic fallback


def test_unknown_names_list_what_is_installed():
    with pytest.raises(InputError, match=r"unknown backend 'gpt9'; installed: .*symbolic"):
        registry.lookup("backend", "gpt9")
    with pytest.raises(
        InputError, match=r"unknown allocator 'magic'; installed: cbc, greedy, highs, makespan, ortools"
    ):
        registry.create("allocator", "magic")


class _ClashingPlugin:
    @hookimpl
    def register_allocators(self, register):
        register("greedy", object)


def test_a_name_registered_twice_is_an_error():
    with _plugged(_ClashingPlugin()), pytest.raises(InputError, match="allocator 'greedy' is registered twice"):
        registry.registry("allocator")
    assert "greedy" in registry.registry("allocator")


@pytest.mark.parametrize(("kind", "hook"), HOOKS)
def test_each_hook_registers_builtins_as_ordinary_plugins(kind, hook):
    items = registry.registry(kind)
    assert items, f"no built-in plugin implements {hook}"
    for _name, (_thing, plugin) in items.items():
        assert plugin.startswith("mrta.plugins."), plugin
    module_names = {plugin for _thing, plugin in items.values()}
    from mrta.plugins import DEFAULT_PLUGINS

    assert module_names <= set(DEFAULT_PLUGINS)


def test_plugins_command_lists_every_kind(cli):
    result = cli("plugins")
    assert result.code == 0
    for kind in registry.KINDS:
        assert kind in result.out
    assert "mrta.plugins.allocators.ortools_allocator" in result.out


def test_docs_describe_every_hook():
    text = (ROOT / "docs" / "plugins.md").read_text()
    for hook in registry.KINDS.values():
        assert hook in text, f"docs/plugins.md does not show {hook}"
