"""The built-in plugins of mrta.

They are registered exactly like third-party plugins (which use the ``mrta``
entry-point group): each module below implements hooks from ``mrta.core.hookspecs``.
"""

DEFAULT_PLUGINS: list[str] = [
    "mrta.plugins.robots.basic",
    "mrta.plugins.allocators.ortools_allocator",
    "mrta.plugins.allocators.greedy",
]
