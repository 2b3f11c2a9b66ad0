"""The exception hierarchy of mrta, in one place.

    MrtaError                 base of everything mrta raises on purpose
    ├── InputError            the user gave us something we cannot use (CLI exit code 2)
    │   ├── WorldError        a site file is malformed: names the file, the table/field, the fix
    │   ├── LTLError          a formula does not parse or names unknown propositions
    │   ├── OverrideError     a ``--set``/``--threshold`` argument is malformed or names nothing
    │   └── BadValueError     a number is NaN, infinite, negative where it must not be, or absurdly
    │                         large (also a ``ValueError``, for users of the Python API)
    ├── InferenceError        inference could not run at all (not "the formula was rejected")
    ├── AllocationError       an allocator plugin misbehaved (infeasibility is a result, not an error)
    └── BusError              the message bus could not be opened or used (CLI exit code 1)
        └── BusUnavailable    no router within the bounded wait (``mrta.runtime.bus.base``)

User mistakes are always an ``InputError``: the CLI prints its message and exits 2
without a traceback. A ``BusError`` is the environment's fault (no router, a port in use,
missing TLS files): one line, exit code 1. Anything else escaping is a bug in mrta.
"""

from __future__ import annotations


class MrtaError(Exception):
    """Base class of all errors raised deliberately by mrta."""


class InputError(MrtaError):
    """Bad input from the user: printed without a traceback, exit code 2."""


class WorldError(InputError):
    """A site description is invalid.

    ``file`` is the path of the TOML file, ``where`` the table/field path inside it
    (``regions[2].thresholds.water``), and the message says what to do about it.
    """

    def __init__(self, file: str, where: str, message: str) -> None:
        self.file = file
        self.where = where
        self.detail = message
        location = f"{file}: {where}" if where else file
        super().__init__(f"{location}: {message}")


class LTLError(InputError):
    """A formula does not parse, or names propositions the site does not define."""


class OverrideError(InputError):
    """A ``REGION.RESOURCE=VALUE`` override is malformed or names an unknown region/resource."""


class BadValueError(InputError, ValueError):
    """A number that must never enter mrta: NaN, ±inf, negative where amounts must be >= 0,
    or beyond ``mrta.core.world.MAX_MAGNITUDE``. The message names the value and its place."""


class InferenceError(MrtaError):
    """The inference loop could not run (misconfigured backend, unreadable prompt set...)."""


class AllocationError(MrtaError):
    """An allocator failed in a way that is not plain infeasibility."""


class BusError(MrtaError):
    """The message bus could not be opened or used."""
