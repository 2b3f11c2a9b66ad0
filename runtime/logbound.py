"""Bounded logs: a repeated warning is rate-limited, a value from the bus is cut short.

A site that misbehaves — a sensor naming a region that does not exist ten times a second,
a state folder on a full disk, a client sending a 200 kB region name — must not drown its
log. Two rules, one module:

* ``Limiter``: the first ``FIRST`` lines of one kind are logged as they come, then one line
  every ``EVERY`` seconds saying how many more of that kind there were meanwhile;
* ``short(value)``: a value taken from the bus is logged as at most ``SHORT`` characters,
  with how much was cut. ``install()`` (called by ``configure_logging``) also cuts every
  argument and message of every record, so a line a handler forgot to shorten is bounded too.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

FIRST = 3  # lines of one kind logged before the rest are counted
EVERY = 5.0  # seconds between the counts of one kind
SHORT = 120  # characters of a bus value in a log line
LONGEST = 2000  # characters of any argument of any record (``install``)


def short(value: object, limit: int = SHORT) -> str:
    """``value`` as text, cut to ``limit`` characters (saying how many more there were)."""
    text = value if isinstance(value, str) else repr(value)
    if len(text) <= limit:
        return text
    return f"{text[:limit]}…(+{len(text) - limit} chars)"


@dataclass
class _Kind:
    seen: int = 0
    held: int = 0  # lines not logged since the last count
    since: float = 0.0  # when the last line of this kind went out


class Limiter:
    """Rate-limited lines of one logger, per kind (any hashable key, e.g. ``"unknown-region"``)."""

    def __init__(
        self,
        logger: logging.Logger,
        first: int = FIRST,
        every: float = EVERY,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.logger = logger
        self.first = first
        self.every = every
        self.clock = clock
        self._kinds: dict[object, _Kind] = {}
        self._lock = threading.Lock()

    def warning(self, kind: object, msg: str, *args: Any) -> bool:
        return self.log(logging.WARNING, kind, msg, *args)

    def error(self, kind: object, msg: str, *args: Any) -> bool:
        return self.log(logging.ERROR, kind, msg, *args)

    def log(self, level: int, kind: object, msg: str, *args: Any) -> bool:
        """Log this line now, or count it for the next count of its kind; True when logged."""
        now = self.clock()
        with self._lock:
            k = self._kinds.setdefault(kind, _Kind())
            k.seen += 1
            if k.seen <= self.first:
                k.since = now
                held = 0
            elif now - k.since >= self.every:
                held, k.held, k.since = k.held, 0, now
            else:
                k.held += 1
                return False
        if held:
            self.logger.log(level, f"{msg} (and {held} more like it in {self.every:g} s)", *args)
        elif k.seen == self.first:
            self.logger.log(level, f"{msg} (more like it are counted, one line every {self.every:g} s)", *args)
        else:
            self.logger.log(level, msg, *args)
        return True

    def count(self, kind: object) -> int:
        """How many lines of ``kind`` there were, logged or not."""
        with self._lock:
            k = self._kinds.get(kind)
            return k.seen if k is not None else 0


class _Bounded(logging.Filter):
    """Cuts every argument and the message of a record: no log line is unbounded."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str) and len(record.msg) > LONGEST:
            record.msg = short(record.msg, LONGEST)
        if isinstance(record.args, tuple):
            record.args = tuple(_cut(a) for a in record.args)
        return True


def _cut(arg: object) -> object:
    # Only what can be long: text, and the containers a message from the bus arrives in.
    if not isinstance(arg, str | bytes | dict | list | tuple | set | frozenset):
        return arg
    text = arg if isinstance(arg, str) else str(arg)
    return short(text, LONGEST) if len(text) > LONGEST else arg


def install() -> None:
    """Bound every record the root logger's handlers write (``configure_logging`` calls this)."""
    for handler in logging.getLogger().handlers:
        if not any(isinstance(f, _Bounded) for f in handler.filters):
            handler.addFilter(_Bounded())
