"""Every hook has a test, built-ins are ordinary plugins, and the registry explains its errors."""

from __future__ import annotations

import pytest

from mrta.core import hookspecs, registry
from mrta.core.errors import InputError
from mrta.core.hookspecs import hookimpl

from .conftest import ROOT

# Each hook is exercised through its registry kind by these tests (datasette's rule: a hook
# without a test is a hook nobody can rely on).
HOOK_TESTS = {
    "register_backends": "backend",
    "register_prompt_sets": "prompt_set",
    "register_allocators": "allocator",
    "register_robot_types": "robot_type",
}


def test_every_hook_has_a_test():
    assert sorted(hookspecs.hook_names()) == sorted(HOOK_TESTS)
    assert set(registry.KINDS.values()) == set(HOOK_TESTS)


@pytest.mark.parametrize(("hook", "kind"), sorted(HOOK_TESTS.items()))
def test_each_hook_registers_builtins_as_ordinary_plugins(hook, kind):
    items = registry.registry(kind)
    assert items, f"no built-in plugin implements {hook}"
    for _name, (_thing, plugin) in items.items():
        assert plugin.startswith("mrta.plugins."), plugin
    module_names = {plugin for _thing, plugin in items.values()}
    from mrta.plugins import DEFAULT_PLUGINS

    assert module_names <= set(DEFAULT_PLUGINS)


def test_builtin_defaults_exist():
    assert "symbolic" in registry.registry("backend")
    assert "default" in registry.registry("prompt_set")
    assert {"ortools", "greedy"} <= set(registry.registry("allocator"))


def test_unknown_names_list_what_is_installed():
    with pytest.raises(InputError, match=r"unknown backend 'gpt9'; installed: .*symbolic"):
        registry.lookup("backend", "gpt9")
    with pytest.raises(InputError, match=r"unknown allocator 'magic'; installed: greedy, makespan, ortools"):
        registry.create("allocator", "magic")


class _ClashingPlugin:
    @hookimpl
    def register_allocators(self, register):
        register("greedy", object)


def test_a_name_registered_twice_is_an_error():
    pm = registry.plugin_manager()
    plugin = _ClashingPlugin()
    pm.register(plugin, name="clash")
    registry.registry.cache_clear()
    try:
        with pytest.raises(InputError, match="allocator 'greedy' is registered twice"):
            registry.registry("allocator")
    finally:
        pm.unregister(plugin)
        registry.registry.cache_clear()
    assert "greedy" in registry.registry("allocator")


def test_plugins_command_lists_every_kind(cli):
    result = cli("plugins")
    assert result.code == 0
    for kind in HOOK_TESTS.values():
        assert kind in result.out
    assert "mrta.plugins.allocators.ortools_allocator" in result.out


def test_docs_describe_every_hook():
    text = (ROOT / "docs" / "plugins.md").read_text()
    for hook in HOOK_TESTS:
        assert hook in text, f"docs/plugins.md does not show {hook}"
