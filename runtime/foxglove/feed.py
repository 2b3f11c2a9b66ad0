"""Bus messages onto Foxglove channels: the one place that decides what Foxglove sees.

A ``SiteFeed`` owns a ``foxglove.Context`` and its channels; a sink attached to that
context (an MCAP file: ``mrta.runtime.recording.recorder``; a WebSocket server:
``mrta.runtime.foxglove.server``) receives everything logged on them.

Channels (topics):

* ``/mrta/<site>/...`` one per bus key (the key with a leading ``/``, as Foxglove names
  topics; the key itself in the channel's metadata ``mrta.key``): the message as JSON
  (msgspec's JSON form, its ``kind`` tag included), schema ``mrta.<Kind>`` derived from the
  Struct (``mrta.runtime.foxglove.schema``). ``mrta replay`` and ``mrta report`` read these back;
* ``/scene``           ``foxglove.SceneUpdate``: floor, walls, regions coloured by state,
  robots, their paths (``mrta.runtime.foxglove.scene``) — with a world only;
* ``/levels/<region>`` JSON, one number per resource plus ``thresholds`` and ``state``:
  a Plot panel draws ``/levels/p1.water`` directly — with a world only;
* ``/log``             ``foxglove.Log``: the processes' log lines (``[monitor] INFO ...``);
* ``/tf``, ``/robots``  ``foxglove.FrameTransforms`` site → each robot, and every robot's
  pose with its heading (``mrta.runtime.foxglove.tf``): robot names are frame ids.

A payload that does not decode is counted in ``dropped`` and left out: every channel
has a schema, and the bus rule (a malformed message never stops anyone) holds here too.
"""

from __future__ import annotations

import io
import re
import threading
import time
from collections.abc import Callable
from typing import IO, Any

import foxglove
import msgspec
from foxglove.channels import FrameTransformsChannel, LogChannel, PosesInFrameChannel, SceneUpdateChannel
from foxglove.messages import Log, LogLevel

from mrta.core.world import World
from mrta.runtime import messages as m
from mrta.runtime.foxglove.scene import SiteScene, timestamp
from mrta.runtime.foxglove.schema import json_schema, to_json
from mrta.runtime.foxglove.tf import POSES_TOPIC, TF_TOPIC, RobotFrames

KEY_METADATA = "mrta.key"  # on a bus channel: the bus key it carries
SCENE_TOPIC = "/scene"
LOG_TOPIC = "/log"
LEVELS_PREFIX = "/levels/"

# "[monitor] INFO mrta.monitor: text" -> process, level, text (the launcher's prefixing).
_LINE = re.compile(r"^\[(?P<name>[\w.\-]+)\]\s*(?:(?P<level>DEBUG|INFO|WARNING|ERROR|CRITICAL)\s+)?(?P<text>.*)$")
_LEVELS = {
    "DEBUG": LogLevel.Debug,
    "INFO": LogLevel.Info,
    "WARNING": LogLevel.Warning,
    "ERROR": LogLevel.Error,
    "CRITICAL": LogLevel.Fatal,
}


def parse_log_line(line: str) -> tuple[str, Any, str]:
    """(process, foxglove level, message) of one launcher output line."""
    match = _LINE.match(line.rstrip("\n"))
    if match is None:
        return "mrta", LogLevel.Info, line.rstrip("\n")
    level = _LEVELS.get(match["level"] or "", LogLevel.Info)
    text = match["text"]
    if match["level"] is None and ("Traceback" in text or "error" in text.lower()):
        level = LogLevel.Error
    return match["name"], level, text


class SiteFeed:
    """Log one site's bus messages, scene, levels and logs onto the channels of ``context``."""

    def __init__(self, site: str, world: World | None = None, context: foxglove.Context | None = None) -> None:
        self.site = site
        self.world = world
        self.context = context if context is not None else foxglove.Context()
        self.scene = SiteScene(world) if world is not None else None
        self._decoder = m.Decoder()
        self._lock = threading.Lock()
        self._bus: dict[str, tuple[str, foxglove.Channel]] = {}  # key -> (kind, channel)
        self._levels: dict[str, foxglove.Channel] = {}
        self._scene_channel = SceneUpdateChannel(SCENE_TOPIC, context=self.context) if self.scene else None
        self._log_channel = LogChannel(LOG_TOPIC, context=self.context)
        self.frames = RobotFrames()
        self._tf_channel = FrameTransformsChannel(TF_TOPIC, context=self.context)
        self._poses_channel = PosesInFrameChannel(POSES_TOPIC, context=self.context)
        self.count = 0  # bus messages logged
        self.dropped = 0  # payloads that did not decode, or a second kind on one key
        self._drawn = False
        self._closed = False

    # --- bus messages ------------------------------------------------------------------
    def on_message(self, key: str, payload: bytes, log_time: int | None = None) -> m.Message | None:
        """Log one bus sample; the decoded message, or None when it was dropped."""
        stamp = time.time_ns() if log_time is None else log_time
        msg = self._decoder.decode(payload, key)
        with self._lock:
            if self._closed:
                return msg
            if msg is None:
                self.dropped += 1
                return None
            kind = type(msg).__name__
            entry = self._bus.get(key)
            if entry is None:
                channel = foxglove.Channel(
                    "/" + key, schema=json_schema(kind), context=self.context, metadata={KEY_METADATA: key}
                )
                entry = self._bus[key] = (kind, channel)
            if entry[0] != kind:
                # One key carries one kind (mrta.runtime.keys); anything else is not ours to show.
                self.dropped += 1
                return None
            entry[1].log(to_json(msg), log_time=stamp)
            self.count += 1
            if isinstance(msg, m.RobotState) and self.frames.apply(msg):
                self._tf_channel.log(self.frames.transforms(stamp, [msg.robot]), log_time=stamp)
                self._poses_channel.log(self.frames.all_poses(stamp), log_time=stamp)
            if self.scene is not None:
                self._follow(msg, stamp)
        return msg

    def _follow(self, msg: m.Message, stamp: int) -> None:
        assert self.scene is not None and self._scene_channel is not None
        if not self._drawn:
            # The first message: the whole floor plan (as the world file has it), then changes only.
            self._drawn = True
            self._scene_channel.log(self.scene.update(None, stamp), log_time=stamp)
            for each in self.scene.world.regions:
                self._log_levels(each.id, stamp)
        changed = self.scene.apply(msg)
        if not changed:
            return
        self._scene_channel.log(self.scene.update(changed, stamp), log_time=stamp)
        for entity in changed:
            kind, _, region = entity.partition("/")
            if kind == "region" and region in self.scene.world.region_by_id:
                self._log_levels(region, stamp)

    def _log_levels(self, region: str, stamp: int) -> None:
        assert self.scene is not None
        channel = self._levels.get(region)
        if channel is None:
            channel = self._levels[region] = foxglove.Channel(
                LEVELS_PREFIX + region, schema=self.scene.level_schema(region), context=self.context
            )
        channel.log(msgspec.json.encode(self.scene.levels(region)), log_time=stamp)

    # --- the whole picture, for a sink that starts late ----------------------------
    def publish_state(self, log_time: int | None = None, sink_id: int | None = None) -> None:
        """The whole scene and every region's levels now (a viewer that just subscribed)."""
        stamp = time.time_ns() if log_time is None else log_time
        with self._lock:
            if self._closed or self.scene is None or self._scene_channel is None:
                return
            self._scene_channel.log(self.scene.update(None, stamp), log_time=stamp, sink_id=sink_id)
            if self.frames.poses:  # every robot's frame, for a viewer that starts late
                self._tf_channel.log(self.frames.transforms(stamp), log_time=stamp, sink_id=sink_id)
                self._poses_channel.log(self.frames.all_poses(stamp), log_time=stamp, sink_id=sink_id)
            for region in self.scene.world.regions:
                if region.id not in self._levels:
                    self._log_levels(region.id, stamp)
                else:
                    data = msgspec.json.encode(self.scene.levels(region.id))
                    self._levels[region.id].log(data, log_time=stamp, sink_id=sink_id)

    # --- logs --------------------------------------------------------------------------
    def log_line(self, line: str, log_time: int | None = None) -> None:
        stamp = time.time_ns() if log_time is None else log_time
        name, level, text = parse_log_line(line)
        with self._lock:
            if self._closed:
                return
            self._log_channel.log(Log(timestamp=timestamp(stamp), level=level, message=text, name=name), log_time=stamp)

    @property
    def topics(self) -> list[str]:
        with self._lock:
            out = ["/" + key for key in self._bus] + [LOG_TOPIC, TF_TOPIC, POSES_TOPIC]
            out += [LEVELS_PREFIX + r for r in self._levels]
        return out + ([SCENE_TOPIC] if self._scene_channel is not None else [])

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            channels: list[Any] = [c for _, c in self._bus.values()] + list(self._levels.values())
            channels += [self._log_channel, self._tf_channel, self._poses_channel]
            channels += [self._scene_channel] if self._scene_channel else []
        for channel in channels:
            channel.close()


class LogTee(io.TextIOBase):
    """An output stream that also hands each complete line to Foxglove log sinks.

    ``mrta run`` gives it to the launcher as its output: the processes' prefixed lines go
    to the terminal as before, and to ``/log`` of a recording or the live view. Lines
    written before a sink is attached (the router and processes start first) are kept,
    with their times, and handed over on ``attach``.
    """

    KEEP = 5000  # lines held for a sink that has not come yet

    def __init__(self, out: IO[str]) -> None:
        super().__init__()
        self.out = out
        self._sinks: list[Callable[[str, int], None]] = []
        self._early: list[tuple[str, int]] = []
        self._partial = ""
        self._lock = threading.Lock()

    def write(self, text: str) -> int:
        self.out.write(text)
        with self._lock:
            lines = (self._partial + text).split("\n")
            self._partial = lines.pop()
            stamp = time.time_ns()
            for line in lines:
                if not self._sinks and len(self._early) < self.KEEP:
                    self._early.append((line, stamp))
                for sink in self._sinks:
                    sink(line, stamp)
        return len(text)

    def flush(self) -> None:
        self.out.flush()

    def attach(self, sink: Callable[[str, int], None]) -> None:
        with self._lock:
            for line, stamp in self._early:
                sink(line, stamp)
            self._sinks.append(sink)

    def writable(self) -> bool:
        return True
