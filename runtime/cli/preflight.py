"""Plugin names of a launch, checked before any process starts (``mrta run``, ``mrta launch``).

Without it an unknown ``--allocator`` or ``--prompt-set`` shows only once the whole site
is up, as a process that exits 2 among dozens of log lines. Each process's own argument
parser reads its ``args`` (so defaults count too), and every plugin it names must be
installed: an ``InputError`` (exit 2) lists the ones that are. Robot classes need no
check: an unregistered class is simulated with the generic robot type by design
(``mrta.plugins.robots``).
"""

from __future__ import annotations

import argparse
import importlib

from mrta.core import registry
from mrta.core.errors import InputError
from mrta.core.inference import AUTO
from mrta.runtime.launchfile import LaunchFile

# Process kind -> (its module, (option dest, plugin kind)...).
PLUGIN_OPTIONS = {
    "infer": ("mrta.runtime.processes.infer", (("backend", "backend"), ("prompt_set", "prompt_set"))),
    "allocate": ("mrta.runtime.processes.allocate", (("allocator", "allocator"),)),
}
# Names that are not plugins but choose one: ``auto`` picks the prompt set by the model's template.
CHOOSERS = {"prompt_set": {AUTO}}


def check_plugin_names(launch: LaunchFile) -> None:
    for spec in launch.process:
        if spec.kind not in PLUGIN_OPTIONS:
            continue
        module, options = PLUGIN_OPTIONS[spec.kind]
        parser = argparse.ArgumentParser(add_help=False, exit_on_error=False)
        importlib.import_module(module).add_arguments(parser)
        try:
            args, _ = parser.parse_known_args(spec.args)
        except argparse.ArgumentError as exc:
            raise InputError(f"{launch.source or 'launch file'}: process {spec.id!r}: {exc}") from None
        for dest, kind in options:
            name = getattr(args, dest)
            installed = registry.registry(kind)
            if name not in installed and name not in CHOOSERS.get(kind, set()):
                flag = "--" + dest.replace("_", "-")
                raise InputError(
                    f"{flag} {name!r} (process {spec.id!r}): no such {kind.replace('_', ' ')}; "
                    f"installed: {', '.join(sorted([*installed, *CHOOSERS.get(kind, ())]))} (see `mrta plugins`)"
                )
