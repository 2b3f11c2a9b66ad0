"""Finding plugins: the pluggy manager and the registries built from its hooks."""

from __future__ import annotations

import functools
import importlib
from collections.abc import Callable
from typing import Any

import pluggy

from mrta.core import hookspecs
from mrta.core.errors import InputError

KINDS = {
    "backend": "register_backends",
    "prompt_set": "register_prompt_sets",
    "allocator": "register_allocators",
    "robot_type": "register_robot_types",
}


@functools.cache
def plugin_manager() -> pluggy.PluginManager:
    """Built-in plugins plus everything installed under the ``mrta`` entry-point group."""
    from mrta.plugins import DEFAULT_PLUGINS

    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    for name in DEFAULT_PLUGINS:
        pm.register(importlib.import_module(name), name=name)
    pm.load_setuptools_entrypoints(hookspecs.PROJECT)
    return pm


@functools.cache
def registry(kind: str) -> dict[str, tuple[Any, str]]:
    """Name -> (what was registered, the plugin that registered it) for one kind."""
    found: dict[str, tuple[Any, str]] = {}
    pm = plugin_manager()
    hook = getattr(pm.hook, KINDS[kind])
    for impl in hook.get_hookimpls():

        def register(name: str, thing: Any, _plugin: str = impl.plugin_name) -> None:
            if name in found:
                raise InputError(f"{kind} {name!r} is registered twice (by {found[name][1]} and {_plugin})")
            found[name] = (thing, _plugin)

        impl.function(register=register)
    return found


def lookup(kind: str, name: str) -> Any:
    """The thing registered as ``name``, or an ``InputError`` listing what exists."""
    items = registry(kind)
    if name not in items:
        known = ", ".join(sorted(items)) or "(none installed)"
        raise InputError(f"unknown {kind.replace('_', ' ')} {name!r}; installed: {known} (see `mrta plugins`)")
    return items[name][0]


def create(kind: str, name: str, **config: Any) -> Any:
    """Build a backend or allocator from its registered factory."""
    factory: Callable[..., Any] = lookup(kind, name)
    return factory(**config)


def reset() -> None:
    """Forget cached plugins (tests that install a plugin package call this)."""
    plugin_manager.cache_clear()
    registry.cache_clear()
