"""The ``replay`` backend: answers recorded in a file, returned in order (tests and demos).

The file (``--backend-config path=FILE``, or MRTA_REPLAY_FILE) is JSON — a list of
answers, or ``{"answers": [...]}`` — or JSON Lines, one answer per line. An answer is a
string or ``{"kind": "generation" | "regeneration" | "review", "answer": "..."}``; review
answers are served to ``review`` and everything else to ``generate``, each in file order.
``record(path, result)`` writes a session's answers in this format, so a
Generation–Verification–Regeneration run can be replayed exactly.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from mrta.core.errors import InputError
from mrta.core.hookspecs import hookimpl
from mrta.core.inference import Attempt, GenerationRequest, InferenceResult
from mrta.plugins.backends._chat import setting


class ReplayExhausted(RuntimeError):
    """The recording has no answer left: the loop records it as a failed attempt."""


def load_answers(path: Path) -> list[dict[str, str]]:
    try:
        text = path.read_text("utf-8")
    except OSError as exc:
        raise InputError(f"backend 'replay': cannot read {str(path)!r}: {exc.strerror}") from None
    try:
        doc: Any = json.loads(text) if text.strip() else []
    except json.JSONDecodeError:
        try:
            doc = [json.loads(line) for line in text.splitlines() if line.strip()]
        except json.JSONDecodeError as exc:
            raise InputError(f"backend 'replay': {str(path)!r} is neither JSON nor JSON Lines ({exc})") from None
    if isinstance(doc, dict):
        doc = doc.get("answers", [])
    if isinstance(doc, str):
        doc = [doc]
    if not isinstance(doc, list):
        raise InputError(f"backend 'replay': {str(path)!r} must hold a list of answers")
    answers = []
    for i, item in enumerate(doc):
        if isinstance(item, str):
            answers.append({"kind": "generation", "answer": item})
        elif isinstance(item, dict) and isinstance(item.get("answer"), str):
            answers.append({"kind": str(item.get("kind", "generation")), "answer": item["answer"]})
        else:
            raise InputError(f"backend 'replay': answer {i} in {str(path)!r} must be a string or {{\"answer\": ...}}")
    return answers


class ReplayBackend:
    def __init__(self, path: str | None = None, answers: Sequence[str] | None = None) -> None:
        if answers is not None:
            recorded = [{"kind": "generation", "answer": a} for a in answers]
            self.identity = "answers"
        else:
            where = setting(path, "MRTA_REPLAY_FILE")
            if where is None:
                raise InputError("backend 'replay' needs a recording: --backend-config path=FILE")
            recorded = load_answers(Path(where))
            # The task library keys formulas by it: one recording's answers never stand for another's.
            self.identity = str(Path(where).resolve())
        self._generate = [a["answer"] for a in recorded if a["kind"] != "review"]
        self._review = [a["answer"] for a in recorded if a["kind"] == "review"]
        self._lock = threading.Lock()
        self.calls = 0

    def _next(self, queue: list[str], what: str) -> str:
        with self._lock:
            self.calls += 1
            if not queue:
                raise ReplayExhausted(f"the recording has no {what} answer left")
            return queue.pop(0)

    def generate(self, request: GenerationRequest) -> str:
        return self._next(self._generate, "generation")

    def review(self, request: GenerationRequest) -> str:
        return self._next(self._review, "review")


def session_answers(attempts: Sequence[Attempt]) -> list[dict[str, str]]:
    """The model answers of a session in replay order (library and feedback entries had none)."""
    out = []
    for a in attempts:
        if a.phase in ("generation", "regeneration"):
            out.append({"kind": a.phase, "answer": a.raw})
            if a.review:
                out.append({"kind": "review", "answer": a.review})
    return out


def record(path: str | Path, result: InferenceResult) -> None:
    """Write ``result``'s answers as JSON Lines that ``ReplayBackend`` plays back."""
    lines = [json.dumps(item) for item in session_answers(result.attempts)]
    Path(path).write_text("\n".join(lines) + ("\n" if lines else ""), encoding="utf-8")


@hookimpl
def register_backends(register: Callable[..., None]) -> None:
    register("replay", ReplayBackend)
