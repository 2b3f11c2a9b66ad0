"""Foxglove follows each robot: a recording carries site → robot transforms and poses with heading."""

from __future__ import annotations

import math

import pytest

from mrta.runtime import messages as m
from mrta.runtime.foxglove.tf import POSES_TOPIC, TF_TOPIC
from mrta.runtime.keys import Keys
from mrta.runtime.recording.recorder import Recorder
from tests.foxglove_client import decode, read_mcap


def _record(chemlab, path, states: list[m.RobotState]) -> None:
    from mrta.runtime.bus.memory import MemoryBus, MemoryHub

    hub = MemoryHub()
    bus, sender = MemoryBus(hub), MemoryBus(hub)
    recorder = Recorder(bus, "chemlab", path, world=chemlab)
    for state in states:
        sender.publish(f"mrta/chemlab/robot/{state.robot}/state", m.encode(m.stamp(state, "sim")))
    hub.flush()
    recorder.close()


STATES = [
    m.RobotState(robot="r1", position=(1.0, 2.0), heading=math.pi / 2),
    m.RobotState(robot="r2", position=(3.0, 4.0)),
    m.RobotState(robot="r1", position=(1.5, 2.0), heading=0.0),
]


def test_a_recording_has_a_frame_per_robot_with_its_heading(chemlab, tmp_path):
    path = tmp_path / "run.mcap"
    _record(chemlab, path, STATES)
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
    from mrta.runtime.foxglove.layout import layout

    assert POSES_TOPIC in layout(chemlab).to_json()


@pytest.mark.parametrize("subprotocol", ["foxglove.sdk.v1", "foxglove.websocket.v1"])
def test_the_live_view_speaks_both_subprotocols_and_sends_robot_frames(chemlab, subprotocol):
    import asyncio

    from mrta.runtime.bus.memory import MemoryBus, MemoryHub
    from mrta.runtime.foxglove.server import LiveView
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
    from mrta.runtime.foxglove.server import DISTURBANCE_TOPIC, LiveView
    from mrta.runtime.sensor import Sensor
    from tests.foxglove_client import publish

    hub = MemoryHub()
    bus, sensor_bus, tap = MemoryBus(hub), MemoryBus(hub), MemoryBus(hub)
    heard: list[m.Message] = []
    tap.subscribe(Keys("chemlab").disturbance(), lambda s: heard.append(m.Decoder().decode(s.payload)))
    good = json.dumps({"region": "p1", "resource": "water", "amount": 2.5, "mode": "set"}).encode()
    unknown = json.dumps({"region": "p99", "resource": "water", "amount": 1}).encode()
    nan = b'{"region": "p1", "resource": "water", "amount": NaN}'
    with LiveView("chemlab", chemlab, port=0) as live:
        # No executor on this bus to confirm receipt: the sensor does not wait for one.
        live.attach(bus, sensor=Sensor("chemlab", bus=sensor_bus, wait=0))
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
    assert [(d.region, d.resource, d.amount, d.source) for d in heard] == [("p1", "water", 2.5, "sensor")]


def _serve(argv: list[str]):
    """Start ``mrta foxglove ARGV`` and return (process, its ws:// url)."""
    import subprocess
    import sys

    proc = subprocess.Popen(
        [sys.executable, "-m", "mrta.runtime", "foxglove", "--listen", "127.0.0.1:0", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert "Foxglove live view on ws://" in line, line + proc.stdout.read()
    return proc, line.split(" on ", 1)[1].split()[0]


def test_mrta_foxglove_replays_a_recording_live(chemlab, tmp_path):
    import asyncio

    from tests.foxglove_client import subscribe

    path = tmp_path / "run.mcap"
    _record(chemlab, path, STATES)
    proc, url = _serve(["--replay", str(path), "--speed", "0"])
    try:
        _, got = asyncio.run(subscribe(url, [TF_TOPIC, "/scene"], lambda g: bool(g[TF_TOPIC] and g["/scene"])))
        assert {t.child_frame_id for t in got[TF_TOPIC][-1].transforms} == {"r1", "r2"}
    finally:
        proc.terminate()
        assert proc.wait(timeout=20) == 0


@pytest.mark.integration
def test_mrta_foxglove_connects_to_a_running_site(chemlab):
    import asyncio

    from mrta.runtime.bus.config import free_port
    from mrta.runtime.bus.zenoh_bus import Router, ZenohBus
    from tests.conftest import CHEMLAB
    from tests.foxglove_client import subscribe

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with Router([endpoint]), ZenohBus.open([endpoint], timeout=10) as sim:
        proc, url = _serve(["--connect", endpoint, "--world", str(CHEMLAB)])
        try:
            state = m.RobotState(robot="r4", position=(5.0, 5.0), heading=1.0)

            async def watch():
                async def keep_publishing():
                    while True:  # as a simulator does: the viewer may subscribe late
                        sim.publish("mrta/chemlab/robot/r4/state", m.encode(m.stamp(state, "sim")))
                        await asyncio.sleep(0.2)

                task = asyncio.create_task(keep_publishing())
                try:
                    return await subscribe(url, [TF_TOPIC], lambda g: bool(g[TF_TOPIC]))
                finally:
                    task.cancel()

            _, got = asyncio.run(watch())
            assert got[TF_TOPIC][-1].transforms[0].child_frame_id == "r4"
        finally:
            proc.terminate()
            assert proc.wait(timeout=20) == 0


@pytest.mark.slow
@pytest.mark.integration
def test_a_disturbance_published_from_foxglove_reaches_a_running_site_as_the_sensor():
    import asyncio
    import json
    import queue
    import signal
    import subprocess
    import sys
    import threading
    import time

    from mrta.runtime.foxglove.server import DISTURBANCE_TOPIC
    from tests.conftest import CHEMLAB
    from tests.foxglove_client import publish

    argv = [sys.executable, "-m", "mrta.runtime", "run", str(CHEMLAB), "--engine", "kinematic"]
    argv += ["--foxglove", "127.0.0.1:0", "--timeout", "120"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: queue.Queue[str] = queue.Queue()
    assert proc.stdout is not None
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout], daemon=True).start()  # type: ignore[union-attr]
    seen: list[str] = []

    def wait_for(needle: str, timeout: float = 60.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = lines.get(timeout=0.5)
            except queue.Empty:
                continue
            seen.append(line)
            if needle in line:
                return line
        raise AssertionError(f"no {needle!r} in:\n{''.join(seen[-60:])}")

    try:
        url = wait_for("Foxglove live view on ws://").split(" on ", 1)[1].split()[0]
        wait_for("task p5-")  # the site is at work
        wait_for("|  verified", timeout=90)
        payload = json.dumps({"region": "p5", "resource": "instruments", "amount": 0.5, "mode": "set"}).encode()
        asyncio.run(publish(url, DISTURBANCE_TOPIC, [payload], "foxglove.websocket.v1"))
        wait_for("disturbance at p5: instruments set 0.5")  # the simulator took it: the router let it in
        wait_for("task p5-")  # and the site repairs it
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
