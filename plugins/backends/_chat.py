"""What the server backends share: the system message, config coercion, and one bounded call.

``--backend-config KEY=VALUE`` hands every value over as a string; backends coerce the
ones they know and reject the rest with a message naming the key.

``ServerOptions`` are the settings every server backend takes (docs/llm.md): the seconds
one attempt may take, answer length and stop sequences, requests in flight, retries of a
busy or refused request, constrained decoding, and chat or completion prompts. ``bounded``
makes one attempt of them:

- it waits for one of ``concurrency`` request slots, shared by every region of the
  process (a one-slot server then sees one request at a time, not four racing ones);
- it retries only what failed fast — the server refused the connection (down, or
  restarting) or answered HTTP 429/503 (busy) — after a short pause, within the attempt's
  seconds; a request that timed out is never retried, since on a one-slot server the
  retry would wait behind the abandoned request for nothing;
- everything, waiting for a slot included, ends by ``timeout`` seconds or the region's
  deadline, whichever comes first. One region's inference therefore takes at most
  (1 + N_m) × ``timeout`` seconds, and never more than its deadline.

The three ways a server can fail are told apart in the attempt's reason: refused
(``BackendDown``), busy (``BackendBusy``: 429/503, or every slot taken), and accepted
but silent past the timeout (``BackendTimeout``: a slow model or a busy server).
"""

from __future__ import annotations

import codecs
import json
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

from mrta.core import task_grammar
from mrta.core.errors import InputError
from mrta.core.inference import GenerationRequest
from mrta.core.verify import alphabet

SYSTEM = (
    "You write robot tasks as linear temporal logic formulas over region propositions, "
    "and you check them. Follow the output rules of each request exactly."
)

Failure = Literal["refused", "busy", "timeout"]
BACKOFF = 0.5  # seconds before the first retry of a busy or refused request, then doubling


class BackendDown(RuntimeError):
    """Nothing listens at the server's address (connection refused)."""


class BackendBusy(RuntimeError):
    """The server answered 429/503, or every request slot stayed taken."""


class BackendTimeout(RuntimeError):
    """The server accepted the request and did not answer in time."""


def chain(exc: BaseException) -> list[BaseException]:
    """An exception and its causes (the clients wrap the socket's error, e.g. in httpx or httpx2)."""
    seen: list[BaseException] = []
    current: BaseException | None = exc
    while current is not None and current not in seen:
        seen.append(current)
        current = current.__cause__ or current.__context__
    return seen


def refused(exc: BaseException) -> bool:
    """Nothing listens there: the connection itself was refused (or could not be made)."""
    return any(isinstance(e, ConnectionRefusedError) or type(e).__name__ == "ConnectError" for e in chain(exc))


def timed_out(exc: BaseException) -> bool:
    return any(isinstance(e, TimeoutError) or "Timeout" in type(e).__name__ for e in chain(exc))


def warn(text: str) -> None:
    """A preflight finding that is not an error (the server is up, only busy): said once, on stderr."""
    print(f"mrta: warning: {text}", file=sys.stderr, flush=True)


def messages(request: GenerationRequest) -> list[dict[str, str]]:
    return [{"role": "system", "content": SYSTEM}, {"role": "user", "content": request.prompt}]


def number(backend: str, key: str, value: Any, kind: type[float] | type[int] = float) -> float:
    try:
        return kind(value)
    except (TypeError, ValueError):
        raise InputError(f"backend {backend!r}: config {key}={value!r} is not a number") from None


def flag(backend: str, key: str, value: Any) -> bool:
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in ("1", "true", "yes", "on"):
        return True
    if text in ("0", "false", "no", "off", ""):
        return False
    raise InputError(f"backend {backend!r}: config {key}={value!r} is not true or false")


def setting(value: Any, env: str, default: str | None = None) -> str | None:
    """A config value, else the environment variable ``env``, else ``default``."""
    if value not in (None, ""):
        return str(value)
    return os.environ.get(env) or default


def stop_sequences(backend: str, value: Any) -> tuple[str, ...]:
    """``stop`` as given: a JSON list of strings, or one string; ``\\n`` escapes are read."""
    if value in (None, ""):
        return ()
    if isinstance(value, (list, tuple)):
        items = [str(v) for v in value]
    else:
        text = str(value)
        try:
            decoded = json.loads(text)
        except ValueError:
            decoded = text
        if isinstance(decoded, list):
            items = [str(v) for v in decoded]
        elif isinstance(decoded, str):
            items = [codecs.decode(decoded, "unicode_escape")]
        else:
            raise InputError(f"backend {backend!r}: config stop={value!r}: give a string or a JSON list of strings")
    return tuple(s for s in items if s)


CONSTRAINTS = {
    "openai": ("none", "grammar", "json"),
    "ollama": ("none", "json"),
}


@dataclass(frozen=True)
class ServerOptions:
    backend: str
    timeout: float
    max_tokens: int
    stop: tuple[str, ...]
    concurrency: int
    max_retries: int
    constrain: str
    completion: bool

    @classmethod
    def of(
        cls,
        backend: str,
        *,
        timeout: Any,
        max_tokens: Any,
        stop: Any,
        concurrency: Any,
        max_retries: Any,
        constrain: Any,
        completion: Any,
    ) -> ServerOptions:
        options = cls(
            backend=backend,
            timeout=number(backend, "timeout", timeout),
            max_tokens=int(number(backend, "max_tokens", max_tokens, int)),
            stop=stop_sequences(backend, stop),
            concurrency=int(number(backend, "concurrency", concurrency, int)),
            max_retries=int(number(backend, "max_retries", max_retries, int)),
            constrain=str(constrain or "none").strip().lower(),
            completion=flag(backend, "completion", completion),
        )
        if not options.timeout > 0:
            raise InputError(f"backend {backend!r}: config timeout={timeout!r} must be a positive number of seconds")
        for key, value, least in (
            ("max_tokens", options.max_tokens, 1),
            ("concurrency", options.concurrency, 1),
            ("max_retries", options.max_retries, 0),
        ):
            if value < least:
                raise InputError(f"backend {backend!r}: config {key}={value} must be {least} or more")
        allowed = CONSTRAINTS.get(backend, ("none",))
        if options.constrain not in allowed:
            raise InputError(
                f"backend {backend!r}: config constrain={constrain!r}: expected one of {', '.join(allowed)} "
                "(docs/llm.md, constrained decoding)"
            )
        return options

    def stops(self, request: GenerationRequest) -> list[str] | None:
        """The configured stop sequences, else those of the prompt (a completion prompt ends at its line)."""
        chosen = self.stop or request.stop
        return list(chosen) or None


def propositions(request: GenerationRequest) -> list[str]:
    """The site's propositions: the only names a constrained answer may use."""
    return list(alphabet(request.world))


def grammar(request: GenerationRequest) -> str:
    return task_grammar.gbnf(propositions(request))


def schema(request: GenerationRequest) -> dict[str, Any]:
    return task_grammar.json_schema(propositions(request))


def unwrap(answer: str) -> str:
    """The formula of a JSON answer (``{"formula": "…"}``, constrained decoding), else the answer."""
    try:
        doc = json.loads(answer)
    except ValueError:
        return answer
    if isinstance(doc, dict) and isinstance(doc.get("formula"), str):
        return str(doc["formula"])
    return answer


# --- one bounded call -------------------------------------------------------------------

_slots: dict[tuple[str, int], threading.BoundedSemaphore] = {}
_slots_lock = threading.Lock()


def slots(key: str, limit: int) -> threading.BoundedSemaphore:
    """The request slots of one server and model, shared by every backend object of the process."""
    with _slots_lock:
        found = _slots.get((key, limit))
        if found is None:
            found = _slots[(key, limit)] = threading.BoundedSemaphore(limit)
        return found


def seconds_for(request: GenerationRequest, timeout: float) -> float:
    """What one attempt may take: the timeout, or less when the region's deadline comes first."""
    if request.deadline is None:
        return timeout
    return max(0.0, min(timeout, request.deadline - time.monotonic()))


def bounded(
    options: ServerOptions,
    where: str,
    key: str,
    request: GenerationRequest,
    once: Callable[[float], str],
    classify: Callable[[Exception], Failure | None],
) -> str:
    """``once(seconds_left)`` within one attempt's seconds, one slot, and retries of fast failures only."""
    seconds = seconds_for(request, options.timeout)
    end = time.monotonic() + seconds
    if seconds <= 0:
        raise BackendTimeout("the region's inference deadline has passed: no request sent")
    slot = slots(key, options.concurrency)
    if not slot.acquire(timeout=seconds):
        raise BackendBusy(
            f"all {options.concurrency} request slot(s) for {where} stayed taken by other regions for "
            f"{seconds:g} s (config concurrency)"
        )
    try:
        tries, pause = 0, BACKOFF
        while True:
            left = end - time.monotonic()
            if left <= 0.05:
                raise BackendTimeout(f"no answer from {where} within {seconds:g} s")
            try:
                return once(left)
            except Exception as exc:
                kind = classify(exc)
                if kind is None:
                    raise
                if kind == "timeout":
                    raise BackendTimeout(
                        f"{where} accepted the request but did not answer within {left:.3g} s (a slow model or a "
                        "busy server; not retried: the retry would wait behind it); raise timeout or lower "
                        "max_tokens"
                    ) from None
                if tries < options.max_retries and end - time.monotonic() > pause:
                    time.sleep(pause)
                    tries, pause = tries + 1, pause * 2
                    continue
                detail = f"{type(exc).__name__}: {exc}"
                if kind == "busy":
                    raise BackendBusy(
                        f"{where} is busy ({detail}) after {tries + 1} tr{'y' if tries == 0 else 'ies'}"
                    ) from None
                raise BackendDown(
                    f"nothing answers at {where} (connection refused: {detail}); is the server running?"
                ) from None
    finally:
        slot.release()
