"""A process's state on local disk, so that its next life resumes where this one stopped.

Each process keeps one file, ``<state dir>/<site>/<process id>.journal``: a msgpack
snapshot of what it must not forget (the simulator's site state and running plans, the
monitor's outstanding violations, …), rewritten whole and atomically — written to a
temporary file beside it, then ``os.replace``d — so a process killed at any instant leaves
either the old snapshot or the new one, never half of one. Snapshots are written when the
state changed, at most every ``min_interval`` seconds, and at once (``save(force=True)``)
before a message whose effect must survive (the simulator saves a completed repair
before announcing it). There is no fsync: the journal survives the process, not the
machine losing power.

The state directory comes from ``--state-dir`` or ``MRTA_STATE_DIR``; a launcher (``mrta
run``, ``mrta launch``) sets the latter to a directory of its own, shared by every life of
its processes and removed when it stops, and a supervisor started alone makes one
(``default_state_dir``). Without a state directory the journal is off and a restarted
process recovers from the bus alone (the queryables of the others).

``new_epoch`` numbers a process's lives: larger in every later life (wall-clock
milliseconds, and above the journal's last), so messages ordered by (epoch, seq) from a
restarted process are never taken for older ones.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from pathlib import Path
from typing import TypeVar

import msgspec

from mrta.runtime import scratch

log = logging.getLogger("mrta.journal")

ENV = "MRTA_STATE_DIR"
T = TypeVar("T", bound=msgspec.Struct)


def new_epoch(previous: int = 0) -> int:
    """The epoch of a new process life: above ``previous`` and (normally) above every earlier life's."""
    return max(previous + 1, time.time_ns() // 1_000_000)


def default_state_dir(site: str) -> Path:
    """A fresh state directory for a supervisor started without one (and without a launcher)."""
    return scratch.make(f"mrta-state-{site}")


def state_dir_from(value: str | None) -> Path | None:
    """``--state-dir`` if given, else ``$MRTA_STATE_DIR``, else None (no journal)."""
    chosen = value or os.environ.get(ENV) or ""
    return Path(chosen) if chosen else None


class Journal:
    """One process's snapshot file (off when ``directory`` is None)."""

    def __init__(self, directory: Path | str | None, site: str, process_id: str, min_interval: float = 0.2) -> None:
        self.path = Path(directory) / site / f"{process_id}.journal" if directory else None
        self.min_interval = min_interval
        self.saves = 0
        self._dirty = False
        self._last_save = 0.0
        self._encoder = msgspec.msgpack.Encoder()

    @property
    def enabled(self) -> bool:
        return self.path is not None

    def load(self, kind: type[T]) -> T | None:
        """The last snapshot, or None (no journal, first life, or unreadable: set aside as ``.bad``)."""
        if self.path is None or not self.path.exists():
            return None
        try:
            return msgspec.msgpack.decode(self.path.read_bytes(), type=kind)
        except (OSError, msgspec.DecodeError, msgspec.ValidationError) as exc:
            log.warning("journal %s unreadable (%s); starting without it", self.path, exc)
            with contextlib.suppress(OSError):
                self.path.replace(self.path.with_suffix(".bad"))
            return None

    def touch(self) -> None:
        """The state changed: the next ``save`` writes it."""
        self._dirty = True

    def due(self, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        return self.enabled and self._dirty and now - self._last_save >= self.min_interval

    def save(self, state: msgspec.Struct, force: bool = False) -> bool:
        """Write ``state`` if it changed and the interval is over (or ``force``); True when written."""
        if self.path is None:
            return False
        now = time.monotonic()
        if not force and not self.due(now):
            return False
        data = self._encoder.encode(state)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f"{self.path.name}.{os.getpid()}.tmp")
        try:
            tmp.write_bytes(data)
            os.replace(tmp, self.path)
        except OSError as exc:
            log.warning("journal %s not written: %s", self.path, exc)
            return False
        self._dirty, self._last_save = False, now
        self.saves += 1
        return True


def add_state_argument(parser: object) -> None:
    """``--state-dir`` (every process): where its journal lives."""
    parser.add_argument(  # type: ignore[attr-defined]
        "--state-dir",
        metavar="DIR",
        default=None,
        help=f"keep this process's state in DIR so a restart resumes it (default ${ENV}; none: recover from the bus)",
    )
