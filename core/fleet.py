"""The robot fleet as arrays, so allocation scales to tens of thousands of robots.

A ``World`` lists robots one by one and describes generated fleets by a seed; ``Fleet``
turns both into NumPy arrays once (positions, speeds, a capability matrix) because the
robotic planning tree computes travel times and capability sums over every robot.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mrta.core.world import FleetSpec, World

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Fleet:
    ids: tuple[str, ...]
    classes: tuple[str, ...]
    positions: FloatArray  # (n, 2)
    speeds: FloatArray  # (n,)
    capability_names: tuple[str, ...]
    capabilities: FloatArray  # (n, m), column j is capability_names[j]

    def __len__(self) -> int:
        return len(self.ids)

    @functools.cached_property
    def column_of(self) -> dict[str, int]:
        """Capability name -> column (one dict: ``names.index`` per lookup is quadratic at 10^4 types)."""
        return {name: j for j, name in enumerate(self.capability_names)}

    def column(self, capability: str) -> FloatArray:
        """Each robot's value of ``capability`` (zeros when no robot has it)."""
        j = self.column_of.get(capability)
        return np.zeros(len(self.ids)) if j is None else self.capabilities[:, j]

    def totals(self) -> dict[str, float]:
        """Summed value of every capability over the whole fleet."""
        return {
            name: float(total) for name, total in zip(self.capability_names, self.capabilities.sum(axis=0), strict=True)
        }

    def travel_times(self, target: tuple[float, float], positions: FloatArray | None = None) -> FloatArray:
        """Time for each robot to reach ``target`` from ``positions`` (default: where it stands)."""
        start = self.positions if positions is None else positions
        return np.hypot(start[:, 0] - target[0], start[:, 1] - target[1]) / self.speeds

    def capabilities_of(self, index: int) -> dict[str, float]:
        row = self.capabilities[index]
        return {name: float(v) for name, v in zip(self.capability_names, row, strict=True) if v}

    @classmethod
    def from_world(cls, world: World) -> Fleet:
        names: list[str] = sorted(
            {c for r in world.robots for c in r.capabilities} | {c for f in world.fleets for c in f.capabilities}
        )
        column = {name: j for j, name in enumerate(names)}
        ids: list[str] = [r.id for r in world.robots]
        classes: list[str] = [r.robot_class for r in world.robots]
        positions = [np.array([r.position for r in world.robots], dtype=float).reshape(-1, 2)]
        speeds = [np.array([r.speed for r in world.robots], dtype=float)]
        caps = np.zeros((len(world.robots), len(names)))
        for i, robot in enumerate(world.robots):
            for name, value in robot.capabilities.items():
                caps[i, column[name]] = value
        matrices = [caps]
        for spec in world.fleets:
            fids, fpos, fspeed, fcaps = _generate(spec, column)
            ids.extend(fids)
            classes.extend([spec.robot_class] * spec.count)
            positions.append(fpos)
            speeds.append(fspeed)
            matrices.append(fcaps)
        return cls(
            ids=tuple(ids),
            classes=tuple(classes),
            positions=np.concatenate(positions),
            speeds=np.concatenate(speeds),
            capability_names=tuple(names),
            capabilities=np.concatenate(matrices),
        )


def _generate(spec: FleetSpec, column: dict[str, int]) -> tuple[list[str], FloatArray, FloatArray, FloatArray]:
    """Draw one seeded fleet; the same seed always gives the same robots (``column``: name -> index)."""
    rng = np.random.default_rng(spec.seed)
    n = spec.count
    low, high = np.array(spec.spawn.min, dtype=float), np.array(spec.spawn.max, dtype=float)
    positions = rng.uniform(low, high, size=(n, 2))
    speeds = rng.uniform(spec.speed[0], spec.speed[1], size=n)
    caps = np.zeros((n, len(column)))
    for name, (lo, hi) in spec.capabilities.items():
        j = column[name]
        if spec.integer:
            caps[:, j] = rng.integers(int(round(lo)), int(round(hi)) + 1, size=n)
        else:
            caps[:, j] = rng.uniform(lo, hi, size=n)
    width = len(str(n))
    ids = [f"{spec.prefix}{i + 1:0{width}d}" for i in range(n)]
    return ids, positions, speeds, caps


def fleet_of(world: World) -> Fleet:
    """The world's fleet, built once per world object."""
    cached: Fleet | None = world.__dict__.get("_fleet")
    if cached is None:
        cached = Fleet.from_world(world)
        world.__dict__["_fleet"] = cached
    return cached
