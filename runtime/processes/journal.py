"""A process's state on local disk, so that its next life resumes where this one stopped.

Each process keeps one file, ``<state dir>/<site>/<process id>.journal``: a msgpack
snapshot of what it must not forget (the simulator's site state and running plans, the
monitor's outstanding violations, …), rewritten whole and atomically — written to a
temporary file beside it, fsync'd, then ``os.replace``d, and the folder fsync'd — so a
process killed at any instant, or a machine losing power, leaves either the old snapshot or
the new one, never half of one. Snapshots are written when the state changed, at most every
``min_interval`` seconds, and at once (``save(force=True)``) before a message whose effect
must survive (the simulator saves a completed repair before announcing it).

A state folder that cannot be used (read-only, no permission, full) is found at start
(``check_state_dir``: one line naming it, exit 1). One that fails later (the disk fills
up) never stops a handler: ``save`` logs the first failure and then a count now and then,
the process keeps its state in memory, tries again, and says it is ``degraded`` (its
heartbeat, ``mrta run``'s progress line) until a write succeeds.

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
import errno
import logging
import os
import time
from pathlib import Path
from typing import TypeVar

import msgspec

from mrta.runtime import scratch
from mrta.runtime.logbound import Limiter

log = logging.getLogger("mrta.journal")
limited = Limiter(log, first=1, every=30.0)

ENV = "MRTA_STATE_DIR"
PROBE = 64 * 1024  # bytes written at start to see that the state folder takes a journal
RETRY_FAILED = 2.0  # seconds between tries to write a journal whose last write failed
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


def check_state_dir(directory: Path | str) -> None:
    """Raise ``OSError`` (naming the folder) unless ``directory`` can take a journal now.

    Made if missing, then a probe file is written, fsync'd and removed: a read-only file
    system, a folder we may not write, or a full disk all show here, at start.
    """
    path = Path(directory)
    probe = path / f".mrta-probe-{os.getpid()}"
    try:
        path.mkdir(parents=True, exist_ok=True)
        _write_durably(probe, b"\0" * PROBE)
    except OSError as exc:
        with contextlib.suppress(OSError):
            probe.unlink()
        why = exc.strerror or str(exc)
        raise OSError(exc.errno or errno.EIO, f"the state folder ({ENV}) cannot be used: {why}", str(path)) from exc
    probe.unlink()


def _write_durably(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` and fsync it (the bytes are on disk when this returns)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view) :]
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    """fsync a folder, so a rename in it survives a power cut."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class Journal:
    """One process's snapshot file (off when ``directory`` is None)."""

    def __init__(self, directory: Path | str | None, site: str, process_id: str, min_interval: float = 0.2) -> None:
        self.path = Path(directory) / site / f"{process_id}.journal" if directory else None
        self.min_interval = min_interval
        self.saves = 0
        self.failures = 0  # writes that failed since the last one that succeeded
        self.error = ""  # why the last write failed ("" once one succeeds again)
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
        interval = RETRY_FAILED if self.failures else self.min_interval
        return self.enabled and self._dirty and now - self._last_save >= interval

    @property
    def degraded(self) -> str:
        """Why this process's state is in memory only ("" while the journal is written)."""
        if not self.error:
            return ""
        return f"journal not written ({self.error}; {self.failures} failed write(s)): state kept in memory"

    def save(self, state: msgspec.Struct, force: bool = False) -> bool:
        """Write ``state`` if it changed and the interval is over (or ``force``); True when written."""
        if self.path is None:
            return False
        now = time.monotonic()
        if not force and not self.due(now):
            return False
        data = self._encoder.encode(state)
        tmp = self.path.with_name(f"{self.path.name}.{os.getpid()}.tmp")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            _write_durably(tmp, data)
            os.replace(tmp, self.path)
            _fsync_dir(self.path.parent)
        except OSError as exc:
            # Never raised: the handler that saves goes on, with its state in memory.
            with contextlib.suppress(OSError):
                tmp.unlink()
            self.failures += 1
            self.error = exc.strerror or str(exc)
            self._last_save = now  # tried: the next try waits ``RETRY_FAILED``
            limited.warning(
                ("failed", self.path),
                "journal %s not written (%s); the state is kept in memory (%d failed write(s))",
                self.path,
                self.error,
                self.failures,
            )
            return False
        if self.failures:
            log.warning("journal %s written again after %d failed write(s)", self.path, self.failures)
        self.failures, self.error = 0, ""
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
