"""The built-in plugins of mrta.

They are registered exactly like third-party plugins (which use the ``mrta``
entry-point group): each module below implements hooks from ``mrta.core.hookspecs``.
"""

DEFAULT_PLUGINS: list[str] = [
    "mrta.plugins.robots.basic",
    "mrta.plugins.allocators.ortools_allocator",
    "mrta.plugins.allocators.greedy",
    "mrta.plugins.backends.symbolic",
    "mrta.plugins.backends.openai",
    "mrta.plugins.backends.ollama",
    "mrta.plugins.backends.transformers",
    "mrta.plugins.backends.replay",
    "mrta.plugins.backends.mimic",
    "mrta.plugins.prompts.default",
    "mrta.plugins.prompts.few_shot",
]
