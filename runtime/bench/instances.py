"""Hard instances for ``mrta bench``: seeded generators of sites a user would actually run.

The paper's sweeps (``mrta.runtime.bench.paper``) are tiny once reduced: one broken region with a
9-unit need, robots that collapse into 20 candidates, identical capability rows. These
families are not:

- ``fleet``: a heterogeneous real-valued fleet (each robot carries 1–3 of T capability
  types, values drawn as reals, so no two robots are alike), B broken regions each short
  of R resources by 40–400 units, ``GF`` over the broken regions, n_s = 2.
- ``types``: many resource types whose values are distinct per robot (every robot carries
  every type with its own real value), one region short of all of them.
- ``regions``: ``GF pi1 & … & GF piK`` with every region broken (short of water), n_s = 2.

Every generator is deterministic in its seed. Worlds are built as the dictionaries a
``world.toml`` would hold, so ``write_toml`` can put one on disk for the live processes.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np

from mrta.core.loader import world_from_dict
from mrta.core.world import World

DEPOT = "depot"


def _grid(count: int, spacing: float = 10.0) -> list[tuple[float, float]]:
    """``count`` region centres on a near-square grid, ``spacing`` apart (the depot stands apart)."""
    side = max(1, math.ceil(math.sqrt(count)))
    return [((i % side + 1) * spacing, (i // side + 1) * spacing) for i in range(count)]


def _site(count: int) -> tuple[list[tuple[float, float]], dict[str, float]]:
    centres = _grid(count)
    xs, ys = [c[0] for c in centres], [c[1] for c in centres]
    area = {"min": [0.0, 0.0], "max": [max(xs) + 10.0, max(ys) + 10.0]}
    return centres, {"x": area["max"][0], "y": area["max"][1]}


def fleet_raw(
    robots: int,
    types: int = 5,
    broken: int = 5,
    per_region: int = 3,
    seed: int = 0,
    regions: int | None = None,
    needs: tuple[float, float] = (40.0, 400.0),
) -> dict[str, Any]:
    """The ``fleet`` family as a world dictionary (see the module docstring)."""
    rng = np.random.default_rng(seed)
    names = [f"r{j + 1}" for j in range(types)]
    count = max(broken, regions or broken)
    centres, size = _site(count)
    # Each robot draws how many types it carries (1–3) and which; robots with the same set
    # of types form one seeded generated fleet, their values and positions drawn apart.
    subsets = [c for k in (1, 2, 3) for c in itertools.combinations(range(types), k) if k <= types]
    sizes = rng.integers(1, min(3, types) + 1, size=robots)
    counts: dict[tuple[int, ...], int] = {}
    for k in (1, 2, 3):
        of_size = [s for s in subsets if len(s) == k]
        n_k = int((sizes == k).sum())
        if not of_size or n_k == 0:
            continue
        picks = rng.integers(0, len(of_size), size=n_k)
        for idx, n in zip(*np.unique(picks, return_counts=True), strict=True):
            counts[of_size[int(idx)]] = int(n)
    spawn = {"min": [0.0, 0.0], "max": [size["x"], size["y"]]}
    fleets = [
        {
            "class": "carrier",
            "count": n,
            "seed": seed * 1000 + k,
            "id_prefix": "f" + "_".join(str(j + 1) for j in subset) + "_",
            "speed": [0.5, 1.5],
            "spawn": spawn,
            "capabilities": {f"carry_{names[j]}": [1.0, 10.0] for j in subset},
            "integer": False,
        }
        for k, (subset, n) in enumerate(sorted(counts.items()))
    ]
    resources: dict[str, dict[str, float]] = {}
    thresholds: dict[str, dict[str, float]] = {}
    for b in range(broken):
        short = sorted(rng.choice(types, size=min(per_region, types), replace=False).tolist())
        amounts = rng.uniform(needs[0], needs[1], size=len(short))
        thresholds[f"o{b + 1}"] = {names[j]: 500.0 for j in short}
        resources[f"o{b + 1}"] = {
            names[j]: round(500.0 - float(need), 3) for j, need in zip(short, amounts, strict=True)
        }
    regions_out = [
        {
            "id": f"o{i + 1}",
            "center": list(centres[i]),
            "resources": resources.get(f"o{i + 1}", {}),
            "thresholds": thresholds.get(f"o{i + 1}", {}),
        }
        for i in range(count)
    ]
    regions_out.append({"id": DEPOT, "center": [0.0, 0.0], "resources": {n: 1e9 for n in names}})
    watched = [f"o{b + 1}" for b in range(broken)]
    return {
        "site": {"name": f"hard-fleet-{robots}x{types}"},
        "environment": {
            "ltl": " & ".join(f"GF pi{i + 1}" for i in range(broken)),
            "propositions": {f"pi{i + 1}": r for i, r in enumerate(watched)},
            "suffix_cycles": 2,
        },
        "resources": [{"name": n, "unit": "kg"} for n in names],
        "regions": regions_out,
        "suppliers": [{"region": DEPOT, "resource": n} for n in names],
        "fleets": fleets,
    }


def fleet_world(
    robots: int,
    types: int = 5,
    broken: int = 5,
    per_region: int = 3,
    seed: int = 0,
    needs: tuple[float, float] = (40.0, 400.0),
) -> World:
    raw = fleet_raw(robots, types, broken, per_region, seed, needs=needs)
    return world_from_dict(raw, source=f"<hard fleet {robots}>")


def types_raw(types: int, robots: int = 300, seed: int = 0) -> dict[str, Any]:
    """The ``types`` family: every robot carries every type, its value its own (1–4, real)."""
    rng = np.random.default_rng(seed)
    names = [f"res{j + 1}" for j in range(types)]
    values = np.round(rng.uniform(1.0, 4.0, size=(robots, types)), 4).tolist()
    positions = np.round(rng.uniform(0.0, 30.0, size=(robots, 2)), 3).tolist()
    speeds = np.round(rng.uniform(0.8, 1.2, size=robots), 3).tolist()
    carry = [f"carry_{n}" for n in names]
    robots_out = [
        {
            "id": f"r{i + 1}",
            "class": "carrier",
            "position": positions[i],
            "speed": speeds[i],
            "capabilities": dict(zip(carry, values[i], strict=True)),
        }
        for i in range(robots)
    ]
    need = rng.uniform(3.0, 9.0, size=types)
    return {
        "site": {"name": f"hard-types-{types}x{robots}"},
        "environment": {"ltl": "GF pi1 & GF pi2", "propositions": {"pi1": "o1", "pi2": "o2"}, "suffix_cycles": 2},
        "resources": [{"name": n} for n in names],
        "regions": [
            {
                "id": "o1",
                "center": [10.0, 10.0],
                "resources": {n: 0.0 for n in names},
                "thresholds": {n: round(float(a), 3) for n, a in zip(names, need, strict=True)},
            },
            {"id": "o2", "center": [20.0, 20.0]},
            {"id": DEPOT, "center": [0.0, 0.0], "resources": {n: 1e6 for n in names}},
        ],
        "suppliers": [{"region": DEPOT, "resource": n} for n in names],
        "robots": robots_out,
    }


def types_world(types: int, robots: int = 300, seed: int = 0) -> World:
    return world_from_dict(types_raw(types, robots, seed), source=f"<hard types {types}x{robots}>")


def regions_raw(k: int, robots: int = 30, seed: int = 0) -> dict[str, Any]:
    """The ``regions`` family: K regions on a grid, each short of 3–9 L of water; 30 carriers."""
    rng = np.random.default_rng(seed)
    centres, size = _site(k)
    held = rng.uniform(0.0, 3.0, size=k)
    short = rng.integers(3, 10, size=k)
    regions_out = [
        {
            "id": f"o{i + 1}",
            "center": list(centres[i]),
            "resources": {"water": round(float(held[i]), 3)},
            "thresholds": {"water": round(float(held[i]) + float(short[i]), 3)},
        }
        for i in range(k)
    ]
    regions_out.append({"id": DEPOT, "center": [0.0, 0.0], "resources": {"water": 1e6}})
    robots_out = [
        {
            "id": f"r{i + 1}",
            "class": "carrier",
            "position": [round(float(x), 3), round(float(y), 3)],
            "speed": 1.0,
            "capabilities": {"carry_water": float(1 + i % 4)},
        }
        for i, (x, y) in enumerate(rng.uniform(0.0, 1.0, size=(robots, 2)) * [size["x"], size["y"]])
    ]
    return {
        "site": {"name": f"hard-regions-{k}"},
        "environment": {
            "ltl": " & ".join(f"GF pi{i + 1}" for i in range(k)),
            "propositions": {f"pi{i + 1}": f"o{i + 1}" for i in range(k)},
            "suffix_cycles": 2,
        },
        "resources": [{"name": "water", "unit": "L"}],
        "regions": regions_out,
        "suppliers": [{"region": DEPOT, "resource": "water"}],
        "robots": robots_out,
    }


def regions_world(k: int, robots: int = 30, seed: int = 0) -> World:
    return world_from_dict(regions_raw(k, robots, seed), source=f"<hard regions {k}>")


def latency_raw(regions: int = 10, robots: int = 3000, seed: int = 0) -> dict[str, Any]:
    """A large live site: ``regions`` watched regions (water and reagent), ``robots`` real-valued carriers.

    All regions start within their thresholds, so the live bench breaks one at a time.
    """
    raw = fleet_raw(robots, types=2, broken=regions, per_region=2, seed=seed)
    for region in raw["regions"]:
        if region["id"] != DEPOT:
            region["resources"] = dict(region["thresholds"])
    raw["site"] = {"name": f"hard-live-{regions}x{robots}"}
    return raw


# --- TOML output (the live processes load a site from disk) ----------------------------------
def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(float(value)) if isinstance(value, float) else str(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def _toml_key(key: str) -> str:
    return key if key.replace("_", "").replace("-", "").isalnum() else _toml_value(key)


def to_toml(raw: dict[str, Any]) -> str:
    """A world dictionary as ``world.toml`` text: top-level tables and arrays of tables."""
    lines: list[str] = []
    for key, value in raw.items():
        if isinstance(value, dict):
            lines.append(f"[{key}]")
            lines.extend(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items())
        elif isinstance(value, list):
            for item in value:
                lines.append(f"[[{key}]]")
                lines.extend(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in item.items())
        else:
            lines.insert(0, f"{_toml_key(key)} = {_toml_value(value)}")
        lines.append("")
    return "\n".join(lines)


def write_toml(raw: dict[str, Any], folder: str | Path, robot_table: bool = False) -> Path:
    """Write ``raw`` as ``folder/world.toml``; returns the file.

    ``robot_table``: its ``[[robots]]`` go to ``folder/robots.csv`` instead, named by a
    ``[[robot_tables]]`` entry (``mrta.core.robot_table``): far faster to load at 10^4+ robots or types.
    """
    from mrta.core.robot_table import write_csv

    path = Path(folder) / "world.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    if robot_table and raw.get("robots"):
        write_csv(raw["robots"], path.parent / "robots.csv")
        raw = {**{k: v for k, v in raw.items() if k != "robots"}, "robot_tables": [{"file": "robots.csv"}]}
    path.write_text(to_toml(raw), encoding="utf-8")
    return path
