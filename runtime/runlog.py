"""The JSON run log: everything ``mrta report`` needs to draw a run.

The simulator writes one (``PyBulletSimulator.run_log()``), a recording converts to one
(``mrta.runtime.recording.recorder.run_log_from_recording``), and anyone can write one by hand:
the format is documented in docs/report.md. Fields added later get defaults, so old
logs keep loading (``format`` names the version).
"""

from __future__ import annotations

from pathlib import Path

import msgspec

from mrta.core.errors import InputError

FORMAT = "mrta-run/1"


class RunLogError(InputError):
    """A run log cannot be read: names the file and the field at fault."""


class _S(msgspec.Struct, kw_only=True, omit_defaults=False):
    pass


class RegionInfo(_S, kw_only=True):
    id: str
    name: str = ""
    center: tuple[float, float]
    thresholds: dict[str, float] = {}


class RobotInfo(_S, kw_only=True):
    id: str
    robot_class: str = "robot"
    colour: tuple[float, float, float, float] = (0.5, 0.5, 0.5, 1.0)
    radius: float = 0.25


class ObstacleInfo(_S, kw_only=True):
    min: tuple[float, float]
    max: tuple[float, float]
    name: str = ""


class Sample(_S, kw_only=True):
    """All readings at time ``t`` (one sample each time any amount changed)."""

    t: float
    readings: dict[str, dict[str, float]]


class Segment(_S, kw_only=True):
    """A robot doing one thing for a while: a bar of the Gantt chart."""

    robot: str
    status: str  # moving | servicing | waiting | failed
    start: float
    end: float
    task: str = ""
    region: str = ""


class TaskRecord(_S, kw_only=True):
    id: str
    region: str
    robots: list[str]
    visits: list[str]
    formula: str = ""
    status: str = "finished"  # running | finished | incomplete
    started: float = 0.0
    ended: float | None = None
    delivered: dict[str, float] = {}
    removed: dict[str, float] = {}
    remainder: dict[str, object] | None = None
    # Free text for the pictures ("Fig. 6(b): recycle via p6").
    label: str = ""


class EventRecord(_S, kw_only=True):
    t: float
    kind: str
    robot: str = ""
    region: str = ""
    task: str = ""
    resource: str = ""
    amount: float = 0.0
    detail: str = ""


class RunLog(_S, kw_only=True):
    format: str = FORMAT
    site: str = ""
    title: str = ""
    units: dict[str, str] = {}
    regions: list[RegionInfo] = []
    robots: list[RobotInfo] = []
    obstacles: list[ObstacleInfo] = []
    # Floor rectangle (xmin, ymin, xmax, ymax); derived from regions when absent.
    bounds: tuple[float, float, float, float] | None = None
    samples: list[Sample] = []
    # Robot id -> [[t, x, y], ...]
    tracks: dict[str, list[tuple[float, float, float]]] = {}
    segments: list[Segment] = []
    tasks: list[TaskRecord] = []
    events: list[EventRecord] = []
    # The solver report (``mrta solve --json``): its ``path`` and ``stages`` draw the tree.
    verification: dict[str, object] | None = None
    # Images to show on the HTML page as well (paths relative to the run log).
    snapshots: list[str] = []


def save(log: RunLog, path: str | Path) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(msgspec.json.format(msgspec.json.encode(log), indent=1))
    return out


def load(path: str | Path) -> RunLog:
    file = Path(path)
    try:
        data = file.read_bytes()
    except OSError as exc:
        raise RunLogError(f"{file}: cannot read: {exc.strerror}") from None
    try:
        log = msgspec.json.decode(data, type=RunLog)
    except msgspec.ValidationError as exc:
        raise RunLogError(f"{file}: not a run log ({FORMAT}): {exc}") from None
    except msgspec.DecodeError as exc:
        raise RunLogError(f"{file}: not valid JSON: {exc}") from None
    if not log.format.startswith("mrta-run/"):
        raise RunLogError(f"{file}: format {log.format!r} is not a run log; expected {FORMAT!r}")
    return log
