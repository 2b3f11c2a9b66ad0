"""Each robot as a frame of its own in Foxglove: ``/tf`` and ``/robots``.

* ``/tf``     ``foxglove.FrameTransforms``: site → robot (child frame id: the robot's id),
  its position and heading (a yaw about z; 0 when the robot never said), one transform
  per robot state: the TF tree a 3D panel follows ("follow" a robot by its id);
* ``/robots`` ``foxglove.PosesInFrame`` in frame ``site``: every robot's pose, drawn as
  arrows pointing where each one heads.

A robot's pose comes from its ``RobotState`` (``position`` in ``frame``, ``heading`` in
radians): the simulator's, or a robot process's own report (``mrta.runtime.robot``).
"""

from __future__ import annotations

import math

from foxglove.messages import FrameTransform, FrameTransforms, Pose, PosesInFrame, Quaternion, Vector3

from mrta.runtime import messages as m
from mrta.runtime.foxglove.scene import FRAME, timestamp

TF_TOPIC = "/tf"
POSES_TOPIC = "/robots"


def yaw(heading: float | None) -> Quaternion:
    """The rotation of ``heading`` radians about z (none: the identity)."""
    half = (heading or 0.0) / 2
    return Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half))


class RobotFrames:
    """The latest pose of every robot, as transforms and poses."""

    def __init__(self) -> None:
        self.poses: dict[str, m.RobotState] = {}

    def apply(self, state: m.RobotState) -> bool:
        """Take a robot's state; True when its pose changed."""
        last = self.poses.get(state.robot)
        self.poses[state.robot] = state
        return last is None or (last.position, last.heading) != (state.position, state.heading)

    def transforms(self, stamp_ns: int, robots: list[str] | None = None) -> FrameTransforms:
        return FrameTransforms(
            transforms=[
                FrameTransform(
                    timestamp=timestamp(stamp_ns),
                    parent_frame_id=s.frame or FRAME,
                    child_frame_id=s.robot,
                    translation=Vector3(x=float(s.position[0]), y=float(s.position[1]), z=0.0),
                    rotation=yaw(s.heading),
                )
                for rid, s in self.poses.items()
                if robots is None or rid in robots
            ]
        )

    def all_poses(self, stamp_ns: int) -> PosesInFrame:
        return PosesInFrame(
            timestamp=timestamp(stamp_ns),
            frame_id=FRAME,
            poses=[
                Pose(
                    position=Vector3(x=float(s.position[0]), y=float(s.position[1]), z=0.0), orientation=yaw(s.heading)
                )
                for s in self.poses.values()
            ],
        )
