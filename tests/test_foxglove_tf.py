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
