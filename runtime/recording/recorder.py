"""Recordings of the bus: every message of a site in one MCAP file that Foxglove opens, and back.

A recording (format ``mrta-recording/2``) is written through the Foxglove SDK
(``mrta.runtime.foxglove.feed``): one JSON channel per bus key (``/mrta/chemlab/resource/p1``)
with the message's JSON Schema (``mrta.ResourceReading``), plus ``/scene``
(``foxglove.SceneUpdate``), ``/levels/<region>`` and ``/log`` (``foxglove.Log``). Log times
are wall-clock nanoseconds. A metadata record ``mrta`` names the site and the world file
(relative to the working directory, or only its name: never an absolute path), and an
attachment ``world.json`` holds the world itself, so ``mrta report run.mcap`` draws
thresholds and walls on any machine.

Format 1 (``mrta-recording/1``: schemaless channels, message encoding ``msgpack``, the bus
payload unchanged) is still read.

* ``Recorder(bus, site, path, world)`` subscribes to ``mrta/<site>/**`` and writes what it
  hears; ``seed()`` adds what the site's queryables hold now (a recorder that starts after
  the processes still begins with their readings); ``mrta run --record run.mcap`` starts
  one on the run's router;
* ``read_recording(path)`` yields ``Recorded(key, payload, log_time)``, payloads as msgpack
  bus bytes whatever the format;
* ``replay(path, bus)`` publishes them again, paced like the original (or faster), with
  a progress bar on stderr;
* ``run_log_from_recording(path)`` turns the messages into a ``RunLog`` for ``mrta report``.

**A recording survives a kill.** The writer closes its chunk every ``CHUNK_SECONDS`` (as
well as at the SDK's size bound), so a ``mrta run --record`` killed by SIGKILL leaves a
file whose every chunk but the last is complete. Such a file has no summary or footer:
the readers then read it front to back with the mcap library's own reader for unindexed
files (``NonSeekingReader``) up to its last complete record, and ``damage(path)`` says how
much was lost (``mrta report`` and ``mrta replay`` print it).
"""

from __future__ import annotations

import bisect
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import msgspec
from mcap.reader import McapReader, NonSeekingReader, make_reader
from mcap.stream_reader import StreamReader

from mrta.core.errors import InputError
from mrta.core.world import World
from mrta.runtime import messages as m
from mrta.runtime.bus.base import Bus, Handle, Sample
from mrta.runtime.runlog import EventRecord, ObstacleInfo, RegionInfo, RobotInfo, RunLog, Segment, TaskRecord
from mrta.runtime.runlog import Sample as Sample_

FORMAT = "mrta-recording/2"
LEGACY_ENCODING = "msgpack"  # format 1
METADATA = "mrta"
WORLD_ATTACHMENT = "world.json"
CHUNK_SECONDS = 2.0  # a chunk is closed at least this often: a killed writer loses at most this much
MAGIC = b"\x89MCAP0\r\n"  # an MCAP file ends with it once its writer closed it


class RecordingError(InputError):
    """A recording cannot be read (missing, not MCAP, truncated)."""


@dataclass(frozen=True)
class Recorded:
    key: str
    payload: bytes  # msgpack, as on the bus
    log_time: int  # nanoseconds since the Unix epoch


def world_label(world: World | None) -> str:
    """How a recording names its world file: relative to the working directory, else its name."""
    if world is None or not world.source:
        return ""
    source = Path(world.source)
    if not source.is_absolute():
        return source.as_posix()
    try:
        return source.resolve().relative_to(Path.cwd().resolve()).as_posix()
    except ValueError:
        return source.name


class RecordingWriter:
    """Write bus messages into a Foxglove-readable MCAP file; safe to call from several threads."""

    def __init__(self, path: str | Path, site: str = "", world: World | None = None) -> None:
        import foxglove
        from foxglove.mcap import MCAPWriteOptions

        from mrta.runtime.foxglove.feed import SiteFeed

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.feed = SiteFeed(site, world)
        try:
            self._writer = foxglove.open_mcap(
                self.path, allow_overwrite=True, context=self.feed.context, writer_options=MCAPWriteOptions()
            )
        except Exception as exc:  # the SDK raises its own error types for an unwritable path
            raise RecordingError(f"{self.path}: cannot write: {exc}") from None
        self._writer.write_metadata(METADATA, {"site": site, "world": world_label(world), "format": FORMAT})
        if world is not None:
            now = time.time_ns()
            data = msgspec.json.encode(msgspec.structs.replace(world, source=""))
            self._writer.attach(
                log_time=now, create_time=now, name=WORLD_ATTACHMENT, media_type="application/json", data=data
            )
        self._lock = threading.Lock()
        self._closed = False
        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_every, name="recording-chunks", daemon=True)
        self._flusher.start()

    def _flush_every(self) -> None:
        # The SDK closes a chunk at its size bound only (1 MiB: minutes of a run); closing it
        # on time too means a killed run keeps all but its last ``CHUNK_SECONDS``.
        while not self._stop.wait(CHUNK_SECONDS):
            with self._lock:
                if self._closed:
                    return
                self._writer.flush()  # nothing written since the last one: nothing to close

    @property
    def count(self) -> int:
        """Bus messages written (malformed ones are left out: ``self.feed.dropped``)."""
        return self.feed.count

    def write(self, key: str, payload: bytes, log_time: int | None = None) -> None:
        self.feed.on_message(key, payload, log_time)

    def log_line(self, line: str, log_time: int | None = None) -> None:
        self.feed.log_line(line, log_time)

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._stop.set()
        self.feed.close()
        self._writer.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Recorder:
    """Record everything published under ``mrta/<site>/`` on ``bus`` into ``path``.

    The bus callback only appends to the file under a lock (no decoding, no bus calls),
    as the bus's threading rules require.
    """

    def __init__(self, bus: Bus, site: str, path: str | Path, world: World | None = None) -> None:
        self.writer = RecordingWriter(path, site=site, world=world)
        self._bus = bus
        self._site = site
        self._seen: set[bytes] = set()
        self._seen_lock = threading.Lock()
        self._handle: Handle | None = bus.subscribe(f"mrta/{site}/**", self._on_sample)

    def _on_sample(self, sample: Sample) -> None:
        self.writer.write(sample.key, sample.payload)
        with self._seen_lock:
            self._seen.add(sample.payload)

    def make_sure(self, key: str, payload: bytes, timeout: float = 1.0) -> None:
        """Wait until ``payload`` has been recorded, and record it if it never arrives.

        Other subscribers of the same session (the run's watcher) may hear a message before
        this one does: the message that ended a run must not be lost to that race.
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._seen_lock:
                if payload in self._seen:
                    return
            time.sleep(0.01)
        self.writer.write(key, payload)

    def seed(self, timeout: float = 1.0) -> int:
        """Record the readings, plans and robot states the site's queryables answer now; how many.

        Call it after subscribing: anything published since is heard live, anything before
        is in the answers (a reading heard twice draws the same picture).
        """
        return seed(self._bus, self._site, self.writer.write, timeout=timeout)

    @property
    def count(self) -> int:
        return self.writer.count

    def close(self) -> None:
        if self._handle is not None:
            self._handle.undeclare()
            self._handle = None
        self.writer.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def seed(bus: Bus, site: str, write: Callable[[str, bytes], Any], timeout: float = 1.0) -> int:
    """Hand ``write`` what the site's queryables hold now (readings, running plans, robot states)."""
    from mrta.runtime.keys import Keys

    keys = Keys(site)
    count = 0
    for selector in (keys.resource(), keys.plan(), keys.robot_state()):
        for sample in bus.query(selector, timeout=timeout):
            write(sample.key, sample.payload)
            count += 1
    return count


def _open(path: str | Path) -> IO[bytes]:
    try:
        return Path(path).open("rb")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read: {exc.strerror}") from None


def _unreadable(path: str | Path, exc: Exception) -> RecordingError:
    return RecordingError(f"{path}: not a readable MCAP recording ({exc})")


def cut_short(path: str | Path) -> bool:
    """Is this an MCAP file its writer never closed (killed: it starts as one, it has no end)?"""
    try:
        with Path(path).open("rb") as stream:
            if stream.read(len(MAGIC)) != MAGIC:
                return False  # not MCAP at all: the ordinary reader says so
            stream.seek(0, os.SEEK_END)
            if stream.tell() < 2 * len(MAGIC):
                return True
            stream.seek(-len(MAGIC), os.SEEK_END)
            return stream.read() != MAGIC
    except OSError:
        return False


def _reader(stream: IO[bytes], path: str | Path) -> McapReader:
    """The indexed reader for a closed file, the front-to-back one for a file cut short."""
    return NonSeekingReader(stream) if cut_short(path) else make_reader(stream)


def _until_cut(records: Iterator[Any], path: str | Path) -> Iterator[Any]:
    """``records`` of a file cut short up to its last complete one (what follows is lost)."""
    truncated = cut_short(path)
    try:
        yield from records
    except Exception as exc:
        if not truncated:
            raise _unreadable(path, exc) from None


def damage(path: str | Path) -> str:
    """What a recording cut short lost (its writer killed), or "" for a file closed in order."""
    if not cut_short(path):
        return ""
    size = Path(path).stat().st_size
    good, chunks = 0, 0
    with _open(path) as stream:
        reader = StreamReader(stream, emit_chunks=True)
        try:
            for record in reader.records:
                good = stream.tell()
                chunks += type(record).__name__ == "Chunk"
        except Exception:
            pass
    lost = size - good
    return (
        f"{path}: the recording was cut short (its writer was killed?): read up to its last complete "
        f"record ({chunks} chunk(s)); the last {lost} of {size} bytes could not be read"
    )


def metadata(path: str | Path) -> dict[str, str]:
    """The ``mrta`` metadata record (site, world, format) of a recording, empty if it has none."""
    with _open(path) as stream:
        try:
            for record in _until_cut(_reader(stream, path).iter_metadata(), path):
                if record.name == METADATA:
                    return dict(record.metadata)
        except RecordingError:
            raise
        except Exception as exc:  # the mcap reader raises several unrelated types on bad files
            raise _unreadable(path, exc) from None
    return {}


def recorded_world(path: str | Path) -> World | None:
    """The world a recording carries (format 2), or the one its metadata names, if that file exists."""
    with _open(path) as stream:
        try:
            for attachment in _until_cut(_reader(stream, path).iter_attachments(), path):
                if attachment.name == WORLD_ATTACHMENT:
                    return msgspec.json.decode(attachment.data, type=World)
        except msgspec.MsgspecError as exc:
            raise RecordingError(f"{path}: its {WORLD_ATTACHMENT} is not a world: {exc}") from None
        except RecordingError:
            raise
        except Exception as exc:
            raise _unreadable(path, exc) from None
    named = metadata(path).get("world", "")
    if named and Path(named).is_file():  # format 1 stored the path (often an absolute one)
        from mrta.core.loader import load_world

        return load_world(named)
    return None


def _bus_key(channel: Any) -> str | None:
    """The bus key a channel carries, or None for the channels derived for Foxglove.

    Format 2 names it in the channel's metadata (the topic is the key with a leading ``/``);
    format 1 used the key as the topic, with message encoding msgpack.
    """
    from mrta.runtime.foxglove.feed import KEY_METADATA

    if channel.message_encoding == "json" and KEY_METADATA in channel.metadata:
        return str(channel.metadata[KEY_METADATA])
    if channel.message_encoding == LEGACY_ENCODING:
        return str(channel.topic)
    return None  # /scene, /levels/..., /log


def read_recording(path: str | Path) -> Iterator[Recorded]:
    """Every bus message in log-time order, as msgpack payloads (whatever the file's format)."""
    from mrta.runtime.foxglove.schema import from_json

    with _open(path) as stream:
        try:
            if cut_short(path):
                # Front to back up to the last complete chunk; then in log-time order, as below.
                read = list(_until_cut(NonSeekingReader(stream).iter_messages(log_time_order=False), path))
                messages: Iterator[Any] = iter(sorted(read, key=lambda item: item[2].log_time))
            else:
                messages = make_reader(stream).iter_messages(log_time_order=True)
            for _schema, channel, message in messages:
                key = _bus_key(channel)
                if key is None:
                    continue
                data = bytes(message.data)
                if channel.message_encoding == "json":
                    try:
                        data = m.encode(from_json(data))
                    except msgspec.MsgspecError:
                        continue  # written by someone else's tool: not a message of ours
                yield Recorded(key, data, int(message.log_time))
        except RecordingError:
            raise
        except Exception as exc:
            raise _unreadable(path, exc) from None


def count_messages(path: str | Path) -> int:
    """How many bus messages a recording holds (the derived Foxglove channels not counted)."""
    if cut_short(path):
        return sum(1 for _ in read_recording(path))  # no summary to count from
    with _open(path) as stream:
        try:
            summary = make_reader(stream).get_summary()
        except Exception as exc:
            raise _unreadable(path, exc) from None
    if summary is not None and summary.statistics is not None and summary.channels:
        counts = summary.statistics.channel_message_counts
        return sum(int(counts.get(cid, 0)) for cid, ch in summary.channels.items() if _bus_key(ch) is not None)
    return sum(1 for _ in read_recording(path))


class ProgressBar:
    """A plain text bar on stderr, redrawn at most ten times a second."""

    def __init__(self, total: int, stream: IO[str] | None = None, width: int = 30, label: str = "replay") -> None:
        self.total = max(1, total)
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.label = label
        self._last = 0.0

    def update(self, done: int, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last < 0.1:
            return
        self._last = now
        filled = int(self.width * done / self.total)
        bar = "#" * filled + "-" * (self.width - filled)
        self.stream.write(f"\r{self.label} [{bar}] {done}/{self.total} ({100 * done // self.total}%)")
        self.stream.flush()

    def finish(self, done: int) -> None:
        self.update(done, force=True)
        self.stream.write("\n")
        self.stream.flush()


def replay(
    path: str | Path,
    publish: Bus | Callable[[str, bytes], None],
    speed: float = 1.0,
    progress: bool = True,
    stream: IO[str] | None = None,
) -> int:
    """Publish every recorded message again, in order; returns how many.

    ``speed`` 1.0 keeps the recorded pacing, 10 plays ten times faster, 0 as fast as
    possible. ``publish`` is a bus or any ``(key, payload)`` callable.
    """
    send: Callable[[str, bytes], None] = publish.publish if isinstance(publish, Bus) else publish
    total = count_messages(path) if progress else 0
    bar = ProgressBar(total, stream) if progress else None
    first: int | None = None
    started = time.monotonic()
    done = 0
    for rec in read_recording(path):
        if first is None:
            first = rec.log_time
        if speed > 0:
            due = (rec.log_time - first) / 1e9 / speed
            wait = due - (time.monotonic() - started)
            if wait > 0:
                time.sleep(wait)
        send(rec.key, rec.payload)
        done += 1
        if bar:
            bar.update(done)
    if bar:
        bar.finish(done)
    return done


def run_log_from_recording(path: str | Path, world: Any = None) -> RunLog:
    """A ``RunLog`` rebuilt from the messages (readings, robot states, progress, failures).

    ``world`` (a ``World``) supplies thresholds, centres and walls; without it the world
    recording carries (or, for format 1, the file its metadata names, when it still exists) is used.
    """
    meta = metadata(path)
    if world is None:
        world = recorded_world(path)
    return build_run_log(read_recording(path), world=world, site=meta.get("site", ""))


class SimClock:
    """Simulated time for a recording's wall-clock log times.

    MCAP log times are wall time, but the pictures' axes are simulated time. The
    simulator's messages carry ``sim_time`` (robot states, progress); each one pins a wall
    time to a simulated time, and the others (readings, plans, failures) are placed by
    linear interpolation between those pins, extrapolated at the run's average speed-up
    before the first and after the last. Pins that would go back in time (a snapshot
    answered late, a restarted simulator starting again at 0) are left out, so the axis
    never runs backwards. A recording without any ``sim_time`` keeps wall time since its
    first message.
    """

    def __init__(self, pins: list[tuple[int, float]]) -> None:
        self._wall: list[float] = []
        self._sim: list[float] = []
        for wall_ns, sim in sorted(pins):
            wall = wall_ns / 1e9
            if self._sim and sim < self._sim[-1]:
                continue
            if self._wall and wall == self._wall[-1]:
                self._sim[-1] = sim  # several messages of one instant: the latest says most
                continue
            self._wall.append(wall)
            self._sim.append(sim)
        self.simulated = bool(self._sim) and self._sim[-1] > 0.0
        span = self._wall[-1] - self._wall[0] if self._wall else 0.0
        self._rate = (self._sim[-1] - self._sim[0]) / span if span > 0 and self._sim[-1] > self._sim[0] else 1.0

    @classmethod
    def of(cls, messages: list[tuple[int, m.Message]]) -> SimClock:
        pins = [(t, msg.sim_time) for t, msg in messages if isinstance(msg, m.RobotState | m.ExecutionProgress)]
        return cls(pins)

    def __call__(self, wall_ns: int, first_ns: int) -> float:
        """Seconds of simulated time at ``wall_ns`` (wall seconds since ``first_ns`` without pins)."""
        if not self.simulated:
            return (wall_ns - first_ns) / 1e9
        wall = wall_ns / 1e9
        if wall <= self._wall[0]:
            return max(0.0, self._sim[0] - (self._wall[0] - wall) * self._rate)
        if wall >= self._wall[-1]:
            return self._sim[-1] + (wall - self._wall[-1]) * self._rate
        i = bisect.bisect_right(self._wall, wall)
        w0, w1, s0, s1 = self._wall[i - 1], self._wall[i], self._sim[i - 1], self._sim[i]
        return s0 + (s1 - s0) * (wall - w0) / (w1 - w0)


def build_run_log(records: Iterator[Recorded] | list[Recorded], world: Any = None, site: str = "") -> RunLog:
    """The run log of recorded messages, on the simulated time axis (see ``SimClock``)."""
    decoder = m.Decoder()
    messages = [(rec.log_time, msg) for rec in records if (msg := decoder.decode(rec.payload, rec.key)) is not None]
    clock = SimClock.of(messages)
    state: dict[str, dict[str, float]] = {}
    samples: list[Sample_] = []
    tracks: dict[str, list[tuple[float, float, float]]] = {}
    open_seg: dict[str, tuple[str, float, str]] = {}
    segments: list[Segment] = []
    tasks: dict[str, TaskRecord] = {}
    events: list[EventRecord] = []
    verification: m.VerificationState | None = None
    t = 0.0
    for log_time, msg in messages:
        t = clock(log_time, messages[0][0])
        if isinstance(msg, m.ResourceReading):
            if state.get(msg.region, {}).get(msg.resource) == msg.amount:
                continue
            state.setdefault(msg.region, {})[msg.resource] = msg.amount
            snapshot = {r: dict(v) for r, v in state.items()}
            if samples and abs(samples[-1].t - t) < 1e-3:
                samples[-1] = Sample_(t=samples[-1].t, readings=snapshot)
            else:
                samples.append(Sample_(t=t, readings=snapshot))
        elif isinstance(msg, m.RobotState):
            track = tracks.setdefault(msg.robot, [])
            if not track or (track[-1][1], track[-1][2]) != tuple(msg.position):
                track.append((t, float(msg.position[0]), float(msg.position[1])))
            status = {"working": "servicing", "moving": "moving", "standby": "moving", "failed": "failed"}.get(
                msg.status
            )
            current = open_seg.get(msg.robot)
            if current is None or current[0] != status:
                if current is not None:
                    segments.append(
                        Segment(robot=msg.robot, status=current[0], start=current[1], end=t, task=current[2])
                    )
                    del open_seg[msg.robot]
                if status is not None:
                    open_seg[msg.robot] = (status, t, msg.task_id)
        elif isinstance(msg, m.AllocationPlan):
            old = tasks.get(msg.task_id)
            tasks[msg.task_id] = TaskRecord(
                id=msg.task_id,
                region=msg.region,
                robots=list(msg.robots),
                visits=list(msg.task_visits or msg.visits),
                formula=msg.formula,
                status="running",
                started=old.started if old else t,
                label=old.label if old else issue_text(msg.issue, world),
            )
        elif isinstance(msg, m.ExecutionProgress):
            # A task ends at the simulator's own clock where it gives one: the time `mrta run`
            # and the simulator print, not wall time mapped onto simulated time (up to 2 s off).
            at = msg.sim_time if msg.sim_time > 0 else t
            task = tasks.get(msg.task_id) or TaskRecord(
                id=msg.task_id, region=msg.region, robots=list(msg.robots), visits=list(msg.remaining), started=t
            )
            if msg.status in ("completed", "aborted"):
                task = TaskRecord(
                    id=task.id,
                    region=task.region,
                    robots=task.robots,
                    visits=task.visits,
                    formula=task.formula,
                    status="finished" if msg.status == "completed" else "incomplete",
                    started=task.started,
                    ended=at,
                    delivered=dict(msg.delivered),
                    removed=dict(msg.removed),
                    label=task.label,
                )
            tasks[msg.task_id] = task
        elif isinstance(msg, m.VerificationState):
            verification = msg
        elif isinstance(msg, m.RobotFailure):
            events.append(EventRecord(t=t, kind="robot_failed", robot=msg.robot, task=msg.task_id, detail=msg.reason))
        elif isinstance(msg, m.FailSafe):
            # Inference gave up on the region: the report's verdict names it.
            events.append(EventRecord(t=t, kind="failsafe", region=msg.region, detail=msg.message))
        elif isinstance(msg, m.Disturbance):
            events.append(
                EventRecord(
                    t=t,
                    kind="disturbance",
                    region=msg.region,
                    resource=msg.resource,
                    amount=msg.amount,
                    detail=msg.mode,
                )
            )
    for robot, (status, start, task_id) in open_seg.items():
        segments.append(Segment(robot=robot, status=status, start=start, end=t, task=task_id))
    for seg in segments:
        if seg.status == "failed" and not any(e.kind == "robot_failed" and e.robot == seg.robot for e in events):
            events.append(EventRecord(t=seg.start, kind="robot_failed", robot=seg.robot, task=seg.task))
    log = RunLog(
        site=site,
        samples=samples,
        tracks=tracks,
        segments=segments,
        tasks=list(tasks.values()),
        events=sorted(events, key=lambda e: e.t),
    )
    log = _with_world(log, world, state, tracks)
    if verification is not None:
        log = msgspec.structs.replace(log, verification=verification_doc(verification, world, log.tasks))
    return log


def issue_text(issue: m.IssueData, world: Any = None) -> str:
    """What a repair is for, in an operator's words: "p1 Instrument Room: 5 L water short"."""
    units = {r.name: r.unit for r in world.resources} if world is not None else {}
    region = world.region_by_id.get(issue.region) if world is not None else None
    where = f"{issue.region} {region.name}".strip() if region is not None else issue.region
    parts = [f"{a:g} {units.get(r, '')} {r} short".replace("  ", " ") for r, a in issue.deficits.items()]
    parts += [f"{a:g} {units.get(r, '')} {r} too much".replace("  ", " ") for r, a in issue.surpluses.items()]
    return f"{where}: {', '.join(parts)}" if parts else f"repair {where}"


def verification_doc(state: Any, world: Any, tasks: list[TaskRecord]) -> dict[str, object]:
    """The monitor's last ``VerificationState`` as the solver-report subset the report draws.

    The message names the path's regions only; with the world, the resource planning tree
    is run again over the same readings — it is deterministic, so this is the monitor's
    own path, now with automaton states and stages. Regions repaired during the run get
    the thick border.
    """
    nodes: list[dict[str, object]] = [{"state": "", "region": r, "stage": ""} for r in state.path]
    formula = ""
    if world is not None:
        from mrta.core.resource_tree import ResourcePlanningTree, assume_restored

        formula = world.environment.ltl
        plan = ResourcePlanningTree(world, repair=assume_restored(world)).search(state.readings)
        if [n.region for n in plan.path if n.region is not None] == list(state.path):
            nodes = [{"state": n.state, "region": n.region, "stage": n.stage} for n in plan.path]
    return {
        "formula": formula,
        "satisfied": bool(state.verified),
        "suffix_cycles": state.suffix_cycles,
        "path": nodes,
        "repairs": [{"region": r} for r in dict.fromkeys(t.region for t in tasks)],
        "violated": list(state.violated),
        "pending": list(state.pending),
        "reasons": [f"{r}: a repair still under way" for r in state.pending]
        + [f"{r}: breaks its thresholds" for r in state.violated if r not in state.pending],
        "source": "monitor (VerificationState)",
    }


def _with_world(log: RunLog, world: Any, state: dict[str, dict[str, float]], tracks: dict[str, Any]) -> RunLog:
    if world is None:
        regions = [RegionInfo(id=r, center=(0.0, float(i))) for i, r in enumerate(sorted(state))]
        robots = [RobotInfo(id=r) for r in sorted(tracks)]
        return msgspec.structs.replace(log, regions=regions, robots=robots)
    from mrta.core.fleet import fleet_of

    fleet = fleet_of(world)
    return msgspec.structs.replace(
        log,
        site=log.site or world.site.name,
        title=world.site.title,
        units={r.name: r.unit for r in world.resources},
        regions=[
            RegionInfo(id=r.id, name=r.name, center=r.center, thresholds=dict(r.thresholds)) for r in world.regions
        ],
        robots=[RobotInfo(id=rid, robot_class=c) for rid, c in zip(fleet.ids, fleet.classes, strict=True)],
        obstacles=[ObstacleInfo(min=o.min, max=o.max, name=o.name) for o in getattr(world, "obstacles", [])],
    )
