"""Robots from a CSV table beside ``world.toml``: sites of 10^4–10^5 robots or capability types.

TOML is read by a pure-Python parser: a site of 300 robots x 10,000 capability types is
tens of MB of ``carry_res1234 = 2.5`` lines, and reading it took longer than solving it.
A table is read in C (the ``csv`` module, numbers converted by numpy at once):

    [[robot_tables]]
    file = "robots.csv"      # relative to the TOML file naming it
    class = "carrier"        # the class of rows without a ``class`` column (default "robot")

The first row names the columns: ``id``, ``x``, ``y`` (required), ``class`` and ``speed``
(optional; speed 1.0 when absent), and every other column is a capability (its value in
that robot, >= 0; 0 or empty: the robot does not carry it; a table without empty cells
is read by numpy's C reader, one with them cell by cell). Each row becomes one
``[[robots]]`` entry, so every check of the site applies to it as to a robot in TOML; a
cell that is not a number is named by file, row and column.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from mrta.core.errors import WorldError

REQUIRED = ("id", "x", "y")
OPTIONAL = ("class", "speed")


def write_csv(robots: list[dict[str, Any]], path: Path) -> Path:
    """Write ``[[robots]]`` entries as a robot table (the inverse of ``read_table``)."""
    capabilities = sorted({c for r in robots for c in r.get("capabilities", {})})
    with path.open("w", encoding="utf-8", newline="") as out:
        writer = csv.writer(out)
        writer.writerow(["id", "class", "x", "y", "speed", *capabilities])
        for r in robots:
            caps = r.get("capabilities", {})
            x, y = r["position"]
            writer.writerow(
                [r["id"], r.get("class", "robot"), repr(float(x)), repr(float(y)), repr(float(r.get("speed", 1.0)))]
                + [repr(float(caps.get(c, 0.0))) for c in capabilities]  # 0, not empty: the fast reader
            )
    return path


def read_tables(raw: dict[str, Any], file: Path) -> dict[str, Any]:
    """``raw`` with its ``robot_tables`` read into ``robots`` (the key removed)."""
    tables = raw.pop("robot_tables", None)
    if tables is None:
        return raw
    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise WorldError(str(file), "robot_tables", 'must be tables: [[robot_tables]] file = "robots.csv"')
    robots = list(raw.get("robots", []))
    for i, table in enumerate(tables):
        unknown = sorted(set(table) - {"file", "class"})
        if unknown:
            raise WorldError(str(file), f"robot_tables[{i}].{unknown[0]}", "unknown key; use file and class")
        name = table.get("file")
        if not isinstance(name, str) or not name:
            raise WorldError(str(file), f"robot_tables[{i}].file", 'required: the CSV file, e.g. "robots.csv"')
        default_class = table.get("class", "robot")
        if not isinstance(default_class, str):
            raise WorldError(str(file), f"robot_tables[{i}].class", "must be a string")
        robots.extend(read_table(file.parent / name, default_class))
    raw["robots"] = robots
    return raw


def read_table(path: Path, default_class: str = "robot") -> list[dict[str, Any]]:
    """The rows of one robot table as ``[[robots]]`` entries; ``WorldError`` names file, row and column."""
    src = str(path)
    try:
        with path.open(encoding="utf-8", newline="") as handle:
            header = [h.strip() for h in next(csv.reader(handle), [])]
    except FileNotFoundError:
        raise WorldError(src, "", "robot table not found; the path is relative to the TOML file naming it") from None
    except OSError as exc:
        raise WorldError(src, "", f"cannot read: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise WorldError(src, "", f"not a text file (byte {exc.start} is not UTF-8)") from None
    except csv.Error as exc:
        raise WorldError(src, "row 1", f"not a CSV table: {exc}") from None
    _check_header(src, header)
    col = {name: j for j, name in enumerate(header)}
    numeric = [j for j, name in enumerate(header) if name not in ("id", "class")]
    names = [col["id"], *([col["class"]] if "class" in col else [])]
    try:
        # numpy's C reader: a table of 300 x 10,000 cells in a fraction of the csv module's time.
        lines = path.read_text(encoding="utf-8").splitlines()[1:]
        numbers = np.loadtxt(lines, delimiter=",", usecols=numeric, ndmin=2)
        if numbers.shape[0] != len(lines):
            raise ValueError("blank lines")
        # The label columns only: split each line no further than the last of them (csv for a quoted one).
        last = max(names) + 1
        split = (line.split(",", last)[:last] if '"' not in line else next(csv.reader([line])) for line in lines)
        body = [[row[j].strip() for j in names] for row in split]
        ids, classes = 0, 1
    except ValueError:  # an empty or bad cell, a short row: read it cell by cell, to say where
        body = _rows(src, header)
        numbers = _numbers(src, header, body, numeric)
        ids, classes = col["id"], col.get("class", -1)
    place = {j: k for k, j in enumerate(numeric)}
    caps = [j for j in numeric if header[j] not in ("x", "y", "speed")]
    cap_names = [header[j] for j in caps]
    _check_cells(src, header, numbers, numeric, col)
    cap_values = numbers[:, [place[j] for j in caps]] if caps else np.zeros((len(body), 0))
    cap_values = np.where(np.isnan(cap_values), 0.0, cap_values)
    xs, ys = numbers[:, place[col["x"]]], numbers[:, place[col["y"]]]
    speeds = numbers[:, place[col["speed"]]] if "speed" in col else np.ones(len(body))
    out = []
    for r, row in enumerate(body):
        if not row[ids]:
            raise WorldError(src, f"row {r + 2}, column id", "empty; every robot needs an id")
        out.append(
            {
                "id": row[ids],
                "class": row[classes] if "class" in col else default_class,
                "position": [float(xs[r]), float(ys[r])],
                "speed": 1.0 if math.isnan(speeds[r]) else float(speeds[r]),
                "capabilities": {n: v for n, v in zip(cap_names, cap_values[r].tolist(), strict=True) if v > 0},
            }
        )
    return out


def _check_header(src: str, header: list[str]) -> None:
    if not header:
        raise WorldError(src, "row 1", "empty; the first row names the columns: id,x,y[,class,speed],capability...")
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise WorldError(src, "row 1", f"no column {missing[0]!r}; the first row names id, x, y and the capabilities")
    seen: set[str] = set()
    for j, name in enumerate(header):
        if not name:
            raise WorldError(src, f"row 1, column {j + 1}", "empty column name")
        if name in seen:
            raise WorldError(src, f"row 1, column {j + 1}", f"column {name!r} appears twice")
        seen.add(name)


def _rows(src: str, header: list[str]) -> list[list[str]]:
    """Every row after the header, stripped, each as long as the header."""
    with Path(src).open(encoding="utf-8", newline="") as handle:
        try:
            rows = list(csv.reader(handle))[1:]
        except csv.Error as exc:
            raise WorldError(src, "", f"not a CSV table: {exc}") from None
    for r, row in enumerate(rows):
        if len(row) != len(header):
            raise WorldError(src, f"row {r + 2}", f"{len(row)} cells, the header has {len(header)}")
    return [[c.strip() for c in row] for row in rows]


def _numbers(src: str, header: list[str], body: list[list[str]], numeric: list[int]) -> np.ndarray:
    """The numeric cells as floats (empty: NaN), converted at once in C; on a bad cell, find and name it."""
    if not body:
        return np.zeros((0, len(numeric)))
    cells = np.array(body, dtype=np.str_)[:, numeric]
    cells = np.where(np.char.strip(cells) == "", "nan", cells)
    try:
        return cells.astype(np.float64)
    except ValueError:
        pass
    for r, row in enumerate(cells.tolist()):
        for k, text in enumerate(row):
            try:
                float(text)
            except ValueError:
                raise WorldError(
                    src, f"row {r + 2}, column {header[numeric[k]]}", f"{text!r} is not a number"
                ) from None
    raise WorldError(src, "", "a cell is not a number")  # unreachable: numpy and float() agree


def _check_cells(src: str, header: list[str], numbers: np.ndarray, numeric: list[int], col: dict[str, int]) -> None:
    """Positions given, values finite, capabilities >= 0: what a TOML robot's schema would refuse."""
    for name in ("x", "y"):
        k = numeric.index(col[name])
        empty = np.flatnonzero(np.isnan(numbers[:, k]))
        if empty.size:
            raise WorldError(src, f"row {int(empty[0]) + 2}, column {name}", "empty; every robot needs a position")
    bad = np.isinf(numbers)  # empty cells are NaN: no capability, or the default speed
    if bad.any():
        r, k = (int(a[0]) for a in np.nonzero(bad))
        raise WorldError(src, f"row {r + 2}, column {header[numeric[k]]}", "must be a finite number")
    caps = [k for k, j in enumerate(numeric) if header[j] not in ("x", "y", "speed")]
    if caps:
        negative = np.nonzero(numbers[:, caps] < 0)
        if negative[0].size:
            r, k = int(negative[0][0]), caps[int(negative[1][0])]
            raise WorldError(src, f"row {r + 2}, column {header[numeric[k]]}", "a capability value must be >= 0")
