"""The persistent task library (section III-D): verified formulas in SQLite.

Keyed by site name, ``Issue.signature()`` (region, resource kinds and directions, not
amounts) and the source — backend, model and prompt set (``ollama:llama3.1:default``) —
so a repeated kind of trouble costs no model call, and one backend's formula never
answers for another's. The inference loop still re-verifies a hit formally before
trusting it. A file written before sources were kept is migrated: its rows keep an
empty source, which no backend asks for. Default location
``~/.cache/mrta/tasks.sqlite``, overridden by ``MRTA_TASK_LIBRARY`` or ``--library PATH``.
Several processes may share one file: every write is its own short transaction.
"""

from __future__ import annotations

import os
import sqlite3
import threading
import time
from pathlib import Path
from types import TracebackType

from mrta.core.errors import InputError

ENV = "MRTA_TASK_LIBRARY"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS tasks (
    site      TEXT NOT NULL,
    signature TEXT NOT NULL,
    source    TEXT NOT NULL DEFAULT '',
    formula   TEXT NOT NULL,
    stored    REAL NOT NULL,
    hits      INTEGER NOT NULL DEFAULT 0,
    PRIMARY KEY (site, signature, source)
)
"""


def _migrate(db: sqlite3.Connection) -> None:
    """Give a library from before sources were kept the new key; its rows keep source ''."""
    columns = [row[1] for row in db.execute("PRAGMA table_info(tasks)")]
    if columns and "source" not in columns:
        db.execute("ALTER TABLE tasks RENAME TO tasks_unsourced")
        db.execute(_SCHEMA)
        db.execute(
            "INSERT INTO tasks (site, signature, source, formula, stored, hits) "
            "SELECT site, signature, '', formula, stored, hits FROM tasks_unsourced"
        )
        db.execute("DROP TABLE tasks_unsourced")


def default_path() -> Path:
    """``$MRTA_TASK_LIBRARY``, else ``~/.cache/mrta/tasks.sqlite``."""
    env = os.environ.get(ENV)
    return Path(env).expanduser() if env else Path.home() / ".cache" / "mrta" / "tasks.sqlite"


class SqliteTaskLibrary:
    """A ``mrta.core.inference.TaskLibrary`` in one SQLite file."""

    def __init__(self, path: str | Path | None = None) -> None:
        self.path = Path(path).expanduser() if path is not None else default_path()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            # The inference process calls from a worker thread; one lock serialises this connection.
            self._db = sqlite3.connect(self.path, timeout=5.0, check_same_thread=False)
            _migrate(self._db)
            self._db.execute(_SCHEMA)
            self._db.commit()
        except (OSError, sqlite3.Error) as exc:
            raise InputError(f"task library {str(self.path)!r} cannot be opened: {exc}; pass --library PATH") from None
        self._lock = threading.Lock()

    def lookup(self, site: str, signature: str, source: str = "") -> str | None:
        key = (site, signature, source)
        with self._lock:
            row = self._db.execute(
                "SELECT formula FROM tasks WHERE site = ? AND signature = ? AND source = ?", key
            ).fetchone()
            if row is None:
                return None
            self._db.execute("UPDATE tasks SET hits = hits + 1 WHERE site = ? AND signature = ? AND source = ?", key)
            self._db.commit()
            return str(row[0])

    def store(self, site: str, signature: str, formula: str, source: str = "") -> None:
        with self._lock:
            self._db.execute(
                "INSERT INTO tasks (site, signature, source, formula, stored) VALUES (?, ?, ?, ?, ?) "
                "ON CONFLICT (site, signature, source) DO UPDATE SET formula = excluded.formula, "
                "stored = excluded.stored",
                (site, signature, source, formula, time.time()),
            )
            self._db.commit()

    def entries(self, site: str | None = None) -> list[tuple[str, str, str, int]]:
        """(site, signature, formula, hits) rows, for ``mrta`` listings and tests."""
        query = "SELECT site, signature, formula, hits FROM tasks"
        args: tuple[str, ...] = ()
        if site is not None:
            query += " WHERE site = ?"
            args = (site,)
        with self._lock:
            return [(str(a), str(b), str(c), int(d)) for a, b, c, d in self._db.execute(query + " ORDER BY 1, 2", args)]

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def __enter__(self) -> SqliteTaskLibrary:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None, tb: TracebackType | None) -> None:
        self.close()
