"""Building the PyBullet scene from a site, and rendering it off-screen.

The floor is a plane; each region is a flat coloured zone at its centre (visual only,
robots drive over it); obstacles are static boxes; robots are simple bodies shaped by
their robot type. Rendering uses TinyRenderer so it works with no GPU and no display.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pybullet as p

from mrta.plugins.robots import RobotType
from mrta.runtime.pybullet_sim.floor import Bounds
from mrta.runtime.pybullet_sim.planner import Obstacle

# matplotlib's tab10, so zones in a snapshot match the regions in the report's pictures.
PALETTE: tuple[tuple[float, float, float], ...] = (
    (0.122, 0.467, 0.706),
    (1.000, 0.498, 0.055),
    (0.173, 0.627, 0.173),
    (0.839, 0.153, 0.157),
    (0.580, 0.404, 0.741),
    (0.549, 0.337, 0.294),
    (0.890, 0.467, 0.761),
    (0.498, 0.498, 0.498),
    (0.737, 0.741, 0.133),
    (0.090, 0.745, 0.812),
)
ZONE_THICKNESS = 0.01
FAILED_COLOUR = (0.15, 0.15, 0.15, 1.0)


def region_colour(index: int) -> tuple[float, float, float]:
    return PALETTE[index % len(PALETTE)]


def add_floor(client: int, bounds: Bounds) -> int:
    shape = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=client)
    half = ((bounds.xmax - bounds.xmin) / 2, (bounds.ymax - bounds.ymin) / 2, 0.005)
    visual = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=(0.93, 0.93, 0.9, 1), physicsClientId=client)
    cx, cy = bounds.centre
    body = p.createMultiBody(0, shape, visual, basePosition=(cx, cy, -0.005), physicsClientId=client)
    return int(body)


def add_zone(client: int, centre: tuple[float, float], half_size: float, colour: tuple[float, float, float]) -> int:
    # No collision shape: a zone is paint on the floor, robots drive across it.
    visual = p.createVisualShape(
        p.GEOM_BOX,
        halfExtents=(half_size, half_size, ZONE_THICKNESS / 2),
        rgbaColor=(*colour, 1.0),
        physicsClientId=client,
    )
    body = p.createMultiBody(
        0, -1, visual, basePosition=(centre[0], centre[1], ZONE_THICKNESS / 2), physicsClientId=client
    )
    return int(body)


def add_obstacle(client: int, ob: Obstacle) -> int:
    hx, hy = ob.half_extents
    half = (hx, hy, ob.height / 2)
    shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
    visual = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=(0.35, 0.33, 0.3, 1), physicsClientId=client)
    cx, cy = ob.centre
    return int(p.createMultiBody(0, shape, visual, basePosition=(cx, cy, ob.height / 2), physicsClientId=client))


def add_robot(client: int, kind: RobotType, position: tuple[float, float]) -> int:
    if kind.shape == "box":
        half = (kind.radius, kind.radius, kind.height / 2)
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
        visual = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=kind.colour, physicsClientId=client)
        z = kind.height / 2
    elif kind.shape == "sphere":
        shape = p.createCollisionShape(p.GEOM_SPHERE, radius=kind.radius, physicsClientId=client)
        visual = p.createVisualShape(p.GEOM_SPHERE, radius=kind.radius, rgbaColor=kind.colour, physicsClientId=client)
        z = kind.radius
    else:
        shape = p.createCollisionShape(p.GEOM_CYLINDER, radius=kind.radius, height=kind.height, physicsClientId=client)
        visual = p.createVisualShape(
            p.GEOM_CYLINDER, radius=kind.radius, length=kind.height, rgbaColor=kind.colour, physicsClientId=client
        )
        z = kind.height / 2
    body = int(
        p.createMultiBody(
            kind.mass, shape, visual, basePosition=(position[0], position[1], z + 0.002), physicsClientId=client
        )
    )
    # Frictionless on the floor: the planner sets velocities directly, and friction torque
    # would otherwise tip tall bodies over when they start or stop.
    p.changeDynamics(body, -1, lateralFriction=0.0, spinningFriction=0.0, rollingFriction=0.0, physicsClientId=client)
    return body


@dataclass(frozen=True)
class Camera:
    view: list[float]
    projection: list[float]
    width: int
    height: int

    def to_pixels(self, x: float, y: float, z: float = 0.0) -> tuple[float, float] | None:
        """Where a world point lands in the image (for drawing labels over a render)."""
        view = np.array(self.view).reshape(4, 4).T  # PyBullet matrices are column-major
        proj = np.array(self.projection).reshape(4, 4).T
        clip = proj @ view @ np.array([x, y, z, 1.0])
        if clip[3] <= 0:
            return None
        ndc = clip[:3] / clip[3]
        return ((ndc[0] + 1) / 2 * self.width, (1 - ndc[1]) / 2 * self.height)


def camera(bounds: Bounds, width: int, height: int, pitch: float = -65.0) -> Camera:
    cx, cy = bounds.centre
    fov = 45.0
    # Far enough back that the whole floor fits, whichever side is longer.
    span = max((bounds.xmax - bounds.xmin) / (width / height), bounds.ymax - bounds.ymin)
    distance = 0.62 * span / math.tan(math.radians(fov / 2)) + 1.0
    view = p.computeViewMatrixFromYawPitchRoll((cx, cy, 0.0), distance, yaw=0.0, pitch=pitch, roll=0.0, upAxisIndex=2)
    proj = p.computeProjectionMatrixFOV(fov, width / height, 0.1, distance * 3)
    return Camera(list(view), list(proj), width, height)


def render(client: int, cam: Camera) -> npt.NDArray[np.uint8]:
    _, _, rgba, _, _ = p.getCameraImage(
        cam.width,
        cam.height,
        viewMatrix=cam.view,
        projectionMatrix=cam.projection,
        renderer=p.ER_TINY_RENDERER,
        lightDirection=(0.4, -0.6, 1.0),
        shadow=0,
        physicsClientId=client,
    )
    image = np.asarray(rgba, dtype=np.uint8).reshape(cam.height, cam.width, 4)
    return image[:, :, :3].copy()


def save_png(image: npt.NDArray[np.uint8], path: Path, cam: Camera, labels: Sequence[tuple[str, float, float]]) -> Path:
    """Write the render as a PNG, with text labels at world points (TinyRenderer draws no text)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    dpi = 100
    fig = Figure(figsize=(cam.width / dpi, cam.height / dpi), dpi=dpi)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.imshow(image)
    ax.set_axis_off()
    for text, x, y in labels:
        at = cam.to_pixels(x, y, 0.05)
        if at is not None:
            ax.text(
                at[0],
                at[1],
                text,
                ha="center",
                va="center",
                fontsize=8,
                color="black",
                bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.75},
            )
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path
