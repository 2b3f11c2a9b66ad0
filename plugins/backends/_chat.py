"""What the chat backends share: the system message and config coercion.

``--backend-config KEY=VALUE`` hands every value over as a string; backends coerce the
ones they know and reject the rest with a message naming the key.
"""

from __future__ import annotations

import os
from typing import Any

from mrta.core.errors import InputError
from mrta.core.inference import GenerationRequest

SYSTEM = (
    "You write robot tasks as linear temporal logic formulas over region propositions, "
    "and you check them. Follow the output rules of each request exactly."
)


def messages(request: GenerationRequest) -> list[dict[str, str]]:
    return [{"role": "system", "content": SYSTEM}, {"role": "user", "content": request.prompt}]


def number(backend: str, key: str, value: Any, kind: type[float] | type[int] = float) -> float:
    try:
        return kind(value)
    except (TypeError, ValueError):
        raise InputError(f"backend {backend!r}: config {key}={value!r} is not a number") from None


def setting(value: Any, env: str, default: str | None = None) -> str | None:
    """A config value, else the environment variable ``env``, else ``default``."""
    if value not in (None, ""):
        return str(value)
    return os.environ.get(env) or default
