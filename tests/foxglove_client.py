"""What Foxglove does with our data, done by a test: read MCAP channels, speak its WebSocket protocol.

Protobuf channels (``foxglove.SceneUpdate``, ``foxglove.Log``) are decoded from the schema
the channel carries (a FileDescriptorSet), as Foxglove does — never from a copy of the
.proto files; JSON channels are parsed and checked against their JSON Schema.
"""

from __future__ import annotations

import asyncio
import base64
import json
import struct
from collections.abc import Callable
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]  # what the Foxglove app offers


def protobuf_class(schema_name: str, schema_data: bytes) -> Any:
    files = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    for f in files.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def read_mcap(path) -> dict[str, Any]:
    """Channels by topic (encoding, schema name/encoding/data) and their messages in order."""
    from mcap.reader import make_reader

    out: dict[str, Any] = {}
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None
        for channel in summary.channels.values():
            schema = summary.schemas.get(channel.schema_id)
            out[channel.topic] = {
                "encoding": channel.message_encoding,
                "schema_id": channel.schema_id,
                "schema": schema.name if schema else None,
                "schema_encoding": schema.encoding if schema else None,
                "schema_data": bytes(schema.data) if schema else b"",
                "messages": [],
            }
        for _schema, channel, message in reader.iter_messages(log_time_order=True):
            out[channel.topic]["messages"].append(bytes(message.data))
    return out


def decode(channel: dict[str, Any], data: bytes) -> Any:
    if channel["encoding"] == "json":
        return json.loads(data)
    assert channel["encoding"] == "protobuf", channel["encoding"]
    return protobuf_class(channel["schema"], channel["schema_data"]).FromString(data)


def entities(scene_updates: list[Any]) -> dict[str, Any]:
    """The entities a viewer shows after these updates (later ones replace earlier by id)."""
    shown: dict[str, Any] = {}
    for update in scene_updates:
        for entity in update.entities:
            shown[entity.id] = entity
    return shown


async def subscribe(
    url: str,
    topics: list[str],
    done: Callable[[dict[str, list[Any]]], bool],
    timeout: float = 30.0,
    subprotocols: list[str] | None = None,
) -> tuple[dict[str, dict[str, Any]], dict[str, list[Any]]]:
    """Connect as Foxglove does, subscribe to ``topics`` once advertised, decode until ``done``.

    Returns the advertised channels by topic and the decoded messages by topic; the
    subprotocol the server chose is in ``channels[""]["subprotocol"]``.
    """
    import websockets

    channels: dict[str, dict[str, Any]] = {}
    got: dict[str, list[Any]] = {t: [] for t in topics}
    by_subscription: dict[int, str] = {}
    offered = subprotocols or SUBPROTOCOLS
    async with websockets.connect(url, subprotocols=offered, compression=None, max_size=None) as ws:
        channels[""] = {"subprotocol": ws.subprotocol}

        async def run() -> None:
            while True:
                frame = await ws.recv()
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg["op"] == "advertise":
                        wanted = []
                        for ch in msg["channels"]:
                            channels[ch["topic"]] = ch
                            if ch["topic"] in topics and ch["topic"] not in by_subscription.values():
                                sub_id = len(by_subscription) + 1
                                by_subscription[sub_id] = ch["topic"]
                                wanted.append({"id": sub_id, "channelId": ch["id"]})
                        if wanted:
                            await ws.send(json.dumps({"op": "subscribe", "subscriptions": wanted}))
                    continue
                opcode, sub_id, _stamp = struct.unpack_from("<BIQ", frame)
                if opcode != 1 or sub_id not in by_subscription:
                    continue
                topic = by_subscription[sub_id]
                ch = channels[topic]
                payload = frame[13:]
                if ch["encoding"] == "json":
                    got[topic].append(json.loads(payload))
                else:
                    data = base64.b64decode(ch["schema"])
                    got[topic].append(protobuf_class(ch["schemaName"], data).FromString(payload))
                if done(got):
                    return

        await asyncio.wait_for(run(), timeout)
    return channels, got


async def publish(url: str, topic: str, payloads: list[bytes], subprotocol: str = "foxglove.sdk.v1") -> dict[str, Any]:
    """Advertise a client channel on ``topic`` (JSON) and send ``payloads`` on it, as Foxglove's Publish panel does.

    Returns the server's ``serverInfo``.
    """
    import websockets

    async with websockets.connect(url, subprotocols=[subprotocol], compression=None, max_size=None) as ws:
        info: dict[str, Any] = {}
        while info.get("op") != "serverInfo":
            frame = await asyncio.wait_for(ws.recv(), 10)
            if isinstance(frame, str):
                info = json.loads(frame)
        channel = {"id": 1, "topic": topic, "encoding": "json", "schemaName": "mrta.Disturbance"}
        await ws.send(json.dumps({"op": "advertise", "channels": [channel]}))
        for payload in payloads:
            await ws.send(struct.pack("<BI", 1, 1) + payload)  # opcode 1: client message data
        await asyncio.sleep(0.3)  # let the server take them before the socket closes
    return info
