"""Launch files: which processes to start, how, and what to do when they stop.

    [launch]
    world = "examples/chemlab"      # default --world for every mrta process
    router = "tcp/127.0.0.1:0"      # start the site router here (port 0: a free one); "" for none
    connect = ""                    # or: use an existing router instead of starting one
    supervised = true               # processes run under `mrta supervise` (restarts + health)
    allow_remote = false            # true: the router may listen beyond loopback (a warning names it)
    grace = 3.0                     # seconds between SIGINT, SIGTERM and SIGKILL on shutdown
    connect_timeout = 10.0          # seconds to wait for the router before giving up (exit 1)
    executor = "sim"                # "external": robots are processes (one per robot of the world, see below)
    robot_command = []              # external: each robot's program (default: `mrta robot`, a simulated one)

    [[process]]
    id = "infer"                    # unique; names the liveliness token and log prefix
    kind = "infer"                  # monitor | infer | allocate | sim | supervise | robot
    # command = ["python", "my_sensor.py"]   # or any command instead of a kind (a robot: both)
    args = ["--backend", "symbolic"]
    env = { MRTA_EXAMPLE = "1" }
    restart = "on-failure"          # never | on-failure | always
    max_restarts = 5
    backoff = 0.5                   # seconds before the first restart, doubled each time
    health_timeout = 10.0           # seconds to show a liveliness token / keep heartbeating
    required = true                 # if it gives up for good, the whole launch fails
    backend_config = { model = "llama3.1" }   # infer only: --backend-config KEY=VALUE (docs/llm.md)

Paths in ``world`` are relative to the launch file. In ``args`` and ``command``,
``{world}``, ``{connect}``, ``{site}`` and ``{id}`` are replaced.

``executor = "external"`` (``mrta run --engine external``): the ``sim`` process runs
``--engine external`` (it hands legs to robot processes and accounts their effects) and
every robot of the world gets a process of its own, ``kind = "robot"`` with the robot's
id (its identity on the router), unless the file lists it already: ``mrta robot`` (a
simulated robot), or ``robot_command`` given ``{id}``, ``{site}``, ``{connect}``,
``{world}`` (``examples/robots/robot.py`` is one to copy). A ``kind = "robot"`` entry may
give a ``command``: the robot's own program, with the robot role's keys. A launch file names at least one
process; ``router`` and ``connect`` are endpoints ``tcp/HOST:PORT``; durations are finite
seconds (``backoff`` may be 0, the others must be positive).
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Literal

import msgspec

from mrta.core.errors import InputError
from mrta.core.loader import explain_validation
from mrta.core.world import value_problem
from mrta.runtime.bus.config import endpoint_problem

PROCESS_KINDS = ("monitor", "infer", "allocate", "sim", "supervise", "robot")


class ProcessSpec(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    id: str
    kind: str = ""
    command: list[str] = []
    args: list[str] = []
    env: dict[str, str] = {}
    restart: Literal["never", "on-failure", "always"] = "on-failure"
    max_restarts: int = 5
    backoff: float = 0.5
    health_timeout: float = 15.0
    required: bool = True
    # Backend options of an inference process, as --backend-config KEY=VALUE (docs/llm.md).
    backend_config: dict[str, str] = {}


class LaunchSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    world: str = ""
    router: str = "tcp/127.0.0.1:0"
    connect: str = ""
    supervised: bool = True
    # A router endpoint beyond loopback (e.g. "tcp/0.0.0.0:0") needs this explicit opt-in.
    allow_remote: bool = False
    # Seconds between SIGINT and SIGTERM, and between SIGTERM and SIGKILL, on shutdown.
    grace: float = 3.0
    # Seconds to wait for the router (started, or given by ``connect``) before giving up.
    connect_timeout: float = 10.0
    # "external": one process per robot, the sim process as their executor (see above).
    executor: Literal["sim", "external"] = "sim"
    robot_command: list[str] = []


class LaunchFile(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    launch: LaunchSettings = LaunchSettings()
    process: list[ProcessSpec] = []
    source: str = ""


def load_launch_file(path: str | Path, world: str | None = None) -> LaunchFile:
    """Read and check a launch file; ``world`` overrides its ``[launch] world``."""
    file = Path(path)
    try:
        text = file.read_text(encoding="utf-8")
        # JSON is accepted too: ``mrta run`` hands the supervisor a generated launch file.
        raw = msgspec.json.decode(text) if file.suffix == ".json" else tomllib.loads(text)
    except OSError as exc:
        raise InputError(f"{file}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{file}: not a text file (byte {exc.start} is not UTF-8); a launch file is TOML") from None
    except (tomllib.TOMLDecodeError, msgspec.DecodeError) as exc:
        raise InputError(f"{file}: not valid TOML: {exc}") from None
    try:
        launch = msgspec.convert(raw, LaunchFile)
    except msgspec.ValidationError as exc:
        where, what = explain_validation(str(exc))
        raise InputError(f"{file}: {where}: {what}") from None
    settings = launch.launch
    if world is not None:
        settings = msgspec.structs.replace(settings, world=str(world))
    elif settings.world and not Path(settings.world).is_absolute():
        settings = msgspec.structs.replace(settings, world=str((file.parent / settings.world).resolve()))
    launch = msgspec.structs.replace(launch, launch=settings, source=str(file))
    check(launch)
    if launch.launch.executor == "external":
        from mrta.runtime.robots_launch import with_robots

        launch = with_robots(launch)
    # ``backend_config = { model = "llama3.1" }`` is the launch-file form of --backend-config.
    procs = [
        msgspec.structs.replace(
            spec,
            args=[*spec.args, *(a for k, v in spec.backend_config.items() for a in ("--backend-config", f"{k}={v}"))],
            backend_config={},
        )
        for spec in launch.process
    ]
    return msgspec.structs.replace(launch, process=procs)


def default_launch_path() -> Path:
    """The packaged launch file behind ``mrta run``."""
    return Path(__file__).resolve().parent / "launch" / "default.toml"


def override_args(launch: LaunchFile, kind: str, flag: str, value: str) -> LaunchFile:
    """Set ``flag value`` in the args of every process of ``kind`` (``mrta run --backend …``)."""
    procs = []
    for spec in launch.process:
        if spec.kind == kind:
            args = list(spec.args)
            if flag in args:
                i = args.index(flag)
                args[i + 1 : i + 2] = [value]
            else:
                args += [flag, value]
            spec = msgspec.structs.replace(spec, args=args)
        procs.append(spec)
    return msgspec.structs.replace(launch, process=procs)


def add_args(launch: LaunchFile, kind: str, extra: list[str]) -> LaunchFile:
    """Append ``extra`` to the args of every process of ``kind`` (repeatable options such as --backend-config)."""
    procs = [
        msgspec.structs.replace(spec, args=[*spec.args, *extra]) if spec.kind == kind else spec
        for spec in launch.process
    ]
    return msgspec.structs.replace(launch, process=procs)


def write_json(launch: LaunchFile, path: Path) -> Path:
    raw = msgspec.to_builtins(launch)
    raw.pop("source", None)
    path.write_bytes(msgspec.json.encode(raw))
    return path


# Upper bounds that catch typos (a backoff of 1e6 s is a launch that never restarts).
MAX_RESTARTS = 1000
MAX_SECONDS = 24 * 3600.0


def check(launch: LaunchFile) -> None:
    src = launch.source or "launch file"
    seen: set[str] = set()
    for i, spec in enumerate(launch.process):
        where = f"{src}: process[{i}] ({spec.id})"
        if spec.id in seen:
            raise InputError(f"{where}: id {spec.id!r} is used twice; ids must be unique")
        seen.add(spec.id)
        if bool(spec.kind) == bool(spec.command) and not (spec.kind == "robot" and spec.command):
            raise InputError(f'{where}: give exactly one of kind = "monitor"|… or command = [...]')
        if spec.kind and spec.kind not in PROCESS_KINDS:
            raise InputError(f"{where}: unknown kind {spec.kind!r}; one of {', '.join(PROCESS_KINDS)}")
        if spec.backend_config and spec.kind != "infer":
            raise InputError(f'{where}: backend_config applies only to kind = "infer" processes')
        if not 0 <= spec.max_restarts <= MAX_RESTARTS:
            raise InputError(f"{where}: max_restarts = {spec.max_restarts} must be from 0 to {MAX_RESTARTS}")
        _check_seconds(f"{where}: backoff", spec.backoff, zero=True)
        _check_seconds(f"{where}: health_timeout", spec.health_timeout, zero=False)
    settings = launch.launch
    if settings.router and settings.connect:
        raise InputError(f"{src}: [launch] gives both router and connect; a site has one router")
    if not settings.router and not settings.connect:
        raise InputError(f'{src}: [launch] needs router = "tcp/127.0.0.1:0" (start one) or connect = "<endpoint>"')
    for key in ("router", "connect"):
        value = getattr(settings, key)
        problem = endpoint_problem(value) if value else None
        if problem is not None:
            raise InputError(f"{src}: [launch] {key} = {value!r}: {problem}")
    if settings.router:
        from mrta.runtime.security.exposure import check_listen

        check_listen([settings.router], settings.allow_remote, f"{src}: [launch] router")
    _check_seconds(f"{src}: [launch] grace", settings.grace, zero=False)
    _check_seconds(f"{src}: [launch] connect_timeout", settings.connect_timeout, zero=False)
    if not launch.process:
        raise InputError(
            f"{src}: no [[process]] tables; a launch file starts at least one process "
            '(add [[process]] with id = "monitor" and kind = "monitor", or use mrta router for a router alone)'
        )
    if any(s.kind for s in launch.process) and not launch.launch.world:
        raise InputError(f"{src}: [launch] world is needed for mrta processes (or pass a world)")


def _check_seconds(what: str, value: float, *, zero: bool) -> None:
    problem = value_problem(value, non_negative=True)
    if problem is None and not zero and value == 0:
        problem = "must be greater than 0"
    if problem is None and value > MAX_SECONDS:
        problem = f"{value:g} s is more than a day; give seconds"
    if problem is not None:
        raise InputError(f"{what} = {value!r}: {problem}")
