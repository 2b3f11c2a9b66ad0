"""Foxglove follows each robot: a recording carries site → robot transforms and poses with heading."""

from __future__ import annotations

import math

import pytest

from mrta.runtime import messages as m
from mrta.runtime.foxglove_tf import POSES_TOPIC, TF_TOPIC
from mrta.runtime.recording import Recorder
from tests.foxglove_client import decode, read_mcap


def test_a_recording_has_a_frame_per_robot_with_its_heading(chemlab, tmp_path):
    from mrta.runtime.bus.memory import MemoryBus, MemoryHub

    hub = MemoryHub()
    bus, sender = MemoryBus(hub), MemoryBus(hub)
    path = tmp_path / "run.mcap"
    recorder = Recorder(bus, "chemlab", path, world=chemlab)
    key = "mrta/chemlab/robot/{}/state"
    for robot, (x, y), heading in (("r1", (1.0, 2.0), math.pi / 2), ("r2", (3.0, 4.0), None)):
        state = m.RobotState(robot=robot, position=(x, y), heading=heading)
        sender.publish(key.format(robot), m.encode(m.stamp(state, "sim")))
    sender.publish(
        key.format("r1"), m.encode(m.stamp(m.RobotState(robot="r1", position=(1.5, 2.0), heading=0.0), "sim"))
    )
    hub.flush()
    recorder.close()
    channels = read_mcap(path)
    # Foxglove's own schemas (protobuf, from the SDK): they decode, field for field.
    assert channels[TF_TOPIC]["schema"] == "foxglove.FrameTransforms"
    assert channels[POSES_TOPIC]["schema"] == "foxglove.PosesInFrame"
    tfs = [t for d in channels[TF_TOPIC]["messages"] for t in decode(channels[TF_TOPIC], d).transforms]
    assert [(t.parent_frame_id, t.child_frame_id) for t in tfs] == [("site", "r1"), ("site", "r2"), ("site", "r1")]
    first = tfs[0]
    assert (first.translation.x, first.translation.y) == (1.0, 2.0)
    # A quarter turn about z: the robot heads along the site's y axis.
    assert first.rotation.z == pytest.approx(math.sin(math.pi / 4)) and first.rotation.w == pytest.approx(
        math.cos(math.pi / 4)
    )
    assert tfs[1].rotation.w == pytest.approx(1.0)  # no heading known: the identity
    poses = decode(channels[POSES_TOPIC], channels[POSES_TOPIC]["messages"][-1])
    assert poses.frame_id == "site" and len(poses.poses) == 2
    assert poses.poses[0].position.x == pytest.approx(1.5) and poses.poses[0].orientation.w == pytest.approx(1.0)


def test_the_layout_shows_the_robots_poses(chemlab):
    from mrta.runtime.foxglove_layout import layout

    assert POSES_TOPIC in layout(chemlab).to_json()


@pytest.mark.parametrize("subprotocol", ["foxglove.sdk.v1", "foxglove.websocket.v1"])
def test_the_live_view_speaks_both_subprotocols_and_sends_robot_frames(chemlab, subprotocol):
    import asyncio

    from mrta.runtime.bus.memory import MemoryBus, MemoryHub
    from mrta.runtime.foxglove_server import LiveView
    from tests.foxglove_client import subscribe

    hub = MemoryHub()
    bus, publisher = MemoryBus(hub), MemoryBus(hub)
    with LiveView("chemlab", chemlab, port=0) as live:
        live.attach(bus)
        state = m.RobotState(robot="r3", position=(2.0, 1.0), heading=math.pi)
        publisher.publish("mrta/chemlab/robot/r3/state", m.encode(m.stamp(state, "sim")))
        hub.flush()
        channels, got = asyncio.run(
            subscribe(live.url, [TF_TOPIC, POSES_TOPIC], lambda g: bool(g[TF_TOPIC]), subprotocols=[subprotocol])
        )
    assert channels[""]["subprotocol"] == subprotocol
    assert channels[TF_TOPIC]["schemaName"] == "foxglove.FrameTransforms"
    transform = got[TF_TOPIC][-1].transforms[0]
    assert (transform.parent_frame_id, transform.child_frame_id) == ("site", "r3")
    assert transform.rotation.z == pytest.approx(1.0)  # half a turn about z
    bus.close()
    publisher.close()


def test_a_client_publishes_a_disturbance_as_the_sensor(chemlab):
    import asyncio
    import json

    from mrta.runtime.bus.memory import MemoryBus, MemoryHub
    from mrta.runtime.foxglove_server import DISTURBANCE_TOPIC, LiveView
    from mrta.runtime.sensor import Sensor
    from tests.foxglove_client import publish

    hub = MemoryHub()
    bus, sensor_bus, tap = MemoryBus(hub), MemoryBus(hub), MemoryBus(hub)
    heard: list[m.Message] = []
    tap.subscribe("mrta/chemlab/disturbance/*", lambda s: heard.append(m.Decoder().decode(s.payload)))
    good = json.dumps({"region": "p1", "resource": "water", "amount": 2.5, "mode": "set"}).encode()
    unknown = json.dumps({"region": "p99", "resource": "water", "amount": 1}).encode()
    nan = b'{"region": "p1", "resource": "water", "amount": NaN}'
    with LiveView("chemlab", chemlab, port=0) as live:
        live.attach(bus, sensor=Sensor("chemlab", bus=sensor_bus, name="foxglove"))
        info = asyncio.run(publish(live.url, DISTURBANCE_TOPIC, [good, unknown, nan], "foxglove.websocket.v1"))
        for _ in range(100):
            hub.flush()
            if live.published + live.refused >= 3:
                break
            import time

            time.sleep(0.05)
        published, refused = live.published, live.refused
    hub.flush()
    assert "clientPublish" in info["capabilities"]
    assert (published, refused) == (1, 2)
    assert [(d.region, d.resource, d.amount, d.source) for d in heard] == [("p1", "water", 2.5, "foxglove")]
