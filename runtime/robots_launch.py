"""A launch with ``executor = "external"``: the sim process as executor, one process per robot.

``mrta run --engine external`` and launch files with ``executor = "external"`` come here
(``mrta.runtime.launchfile``). Idempotent: a robot the launch already lists keeps its
entry (its own command, restart policy…), and ``--engine external`` is given once, so
the supervisor reading the same launch again finds nothing to add.
"""

from __future__ import annotations

import msgspec

from mrta.core.errors import InputError
from mrta.runtime.launchfile import LaunchFile, ProcessSpec, override_args


def with_robots(launch: LaunchFile) -> LaunchFile:
    """``launch`` with its sim processes on the external engine and a process for every robot of its world."""
    from mrta.core.fleet import fleet_of
    from mrta.core.loader import load_world

    settings = launch.launch
    if not settings.world:
        raise InputError(f'{launch.source or "launch file"}: executor = "external" needs [launch] world (its robots)')
    world = load_world(settings.world)
    launch = override_args(launch, "sim", "--engine", "external")
    listed = {spec.id: spec for spec in launch.process}
    added: list[ProcessSpec] = []
    for rid in fleet_of(world).ids:
        spec = listed.get(rid)
        if spec is not None:
            if spec.kind != "robot":
                raise InputError(
                    f"{launch.source or 'launch file'}: robot {rid!r} has the id of process {rid!r} "
                    f"(kind {spec.kind or 'command'}); a robot's process id is its robot id: rename the process"
                )
            continue
        # Not required: the site goes on without a robot (its tasks are reallocated).
        if settings.robot_command:
            added.append(ProcessSpec(id=rid, kind="robot", command=list(settings.robot_command), required=False))
        else:
            sim_speedup = _sim_speedup(launch)
            args = ["--speedup", sim_speedup] if sim_speedup else []
            added.append(ProcessSpec(id=rid, kind="robot", args=args, required=False))
    return msgspec.structs.replace(launch, process=[*launch.process, *added])


def _sim_speedup(launch: LaunchFile) -> str:
    """The sim's ``--speedup``: simulated robots drive as fast as the executor's clock runs."""
    for spec in launch.process:
        if spec.kind == "sim" and "--speedup" in spec.args:
            i = spec.args.index("--speedup")
            if i + 1 < len(spec.args):
                return spec.args[i + 1]
    return ""
