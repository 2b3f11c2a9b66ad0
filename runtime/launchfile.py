"""Launch files: which processes to start, how, and what to do when they stop.

    [launch]
    world = "examples/chemlab"      # default --world for every mrta process
    router = "tcp/127.0.0.1:0"      # start the site router here (port 0: a free one); "" for none
    connect = ""                    # or: use an existing router instead of starting one
    supervised = true               # processes run under `mrta supervise` (restarts + health)
    allow_remote = false            # true: the router may listen beyond loopback (a warning names it)

    [[process]]
    id = "infer"                    # unique; names the liveliness token and log prefix
    kind = "infer"                  # monitor | infer | allocate | sim | supervise ...
    # command = ["python", "my_sensor.py"]   # or any command instead of a kind
    args = ["--backend", "symbolic"]
    env = { MRTA_EXAMPLE = "1" }
    restart = "on-failure"          # never | on-failure | always
    max_restarts = 5
    backoff = 0.5                   # seconds before the first restart, doubled each time
    health_timeout = 10.0           # seconds to show a liveliness token / keep heartbeating
    required = true                 # if it gives up for good, the whole launch fails
    backend_config = { model = "llama3.1" }   # infer only: --backend-config KEY=VALUE (docs/llm.md)

Paths in ``world`` are relative to the launch file. In ``args`` and ``command``,
``{world}``, ``{connect}`` and ``{site}`` are replaced.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Literal

import msgspec

from mrta.core.errors import InputError

PROCESS_KINDS = ("monitor", "infer", "allocate", "sim", "supervise")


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
    except (tomllib.TOMLDecodeError, msgspec.DecodeError) as exc:
        raise InputError(f"{file}: not valid TOML: {exc}") from None
    try:
        launch = msgspec.convert(raw, LaunchFile)
    except msgspec.ValidationError as exc:
        raise InputError(f"{file}: {exc}") from None
    settings = launch.launch
    if world is not None:
        settings = msgspec.structs.replace(settings, world=str(world))
    elif settings.world and not Path(settings.world).is_absolute():
        settings = msgspec.structs.replace(settings, world=str((file.parent / settings.world).resolve()))
    launch = msgspec.structs.replace(launch, launch=settings, source=str(file))
    check(launch)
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


def check(launch: LaunchFile) -> None:
    src = launch.source or "launch file"
    seen: set[str] = set()
    for i, spec in enumerate(launch.process):
        where = f"{src}: process[{i}] ({spec.id})"
        if spec.id in seen:
            raise InputError(f"{where}: id {spec.id!r} is used twice; ids must be unique")
        seen.add(spec.id)
        if bool(spec.kind) == bool(spec.command):
            raise InputError(f'{where}: give exactly one of kind = "monitor"|… or command = [...]')
        if spec.kind and spec.kind not in PROCESS_KINDS:
            raise InputError(f"{where}: unknown kind {spec.kind!r}; one of {', '.join(PROCESS_KINDS)}")
        if spec.backend_config and spec.kind != "infer":
            raise InputError(f'{where}: backend_config applies only to kind = "infer" processes')
        if spec.max_restarts < 0 or spec.backoff < 0 or spec.health_timeout <= 0:
            raise InputError(f"{where}: max_restarts and backoff must be >= 0, health_timeout > 0")
    if launch.launch.router:
        from mrta.runtime.security.exposure import check_listen

        check_listen([launch.launch.router], launch.launch.allow_remote, f"{src}: [launch] router")
    if launch.launch.router and launch.launch.connect:
        raise InputError(f"{src}: [launch] gives both router and connect; a site has one router")
    if any(s.kind for s in launch.process) and not launch.launch.world:
        raise InputError(f"{src}: [launch] world is needed for mrta processes (or pass a world)")
