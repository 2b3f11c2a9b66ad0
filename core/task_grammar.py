"""The grammar of a robot task over a site's propositions, for constrained decoding.

A repair task is a finite sequence of visits (docs/llm.md): propositions joined by ``&``
and ``|``, nested ``F``, parentheses, and ``!`` on a proposition. A backend that can
constrain its decoding is handed this language so that a small model can only write a
formula over the site's own regions; the verifier still decides whether it is right.

The same language is written out in the forms the servers take: GBNF (llama.cpp's
``grammar`` field), Lark (llguidance, the ``transformers`` backend), and a JSON schema
whose ``formula`` string matches a regular expression (``response_format`` of
OpenAI-compatible servers, Ollama's ``format``). A regular expression cannot count
parentheses, so the JSON-schema form restricts the tokens only; Spot's parser and the
verifier catch an unbalanced answer like any other.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any


def _names(props: Sequence[str]) -> list[str]:
    # Longest first: "p10" must not be read as "p1" followed by "0".
    names = sorted(dict.fromkeys(props), key=lambda p: (-len(p), p))
    if not names:
        raise ValueError("a task grammar needs at least one proposition")
    for name in names:
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name):
            raise ValueError(f"proposition {name!r} cannot appear in a task grammar")
    return names


# The rules both syntaxes share, with ``{is}`` for GBNF's ``::=`` or Lark's ``:``.
_RULES = (
    'disj{is} conj (" | " conj)*',
    'conj{is} unary (" & " unary)*',
    'unary{is} "F " unary | "F(" disj ")" | "(" disj ")" | "!" prop | prop',
    "prop{is} {alternatives}",
)


def _grammar(root: str, props: Sequence[str], defines: str) -> str:
    alternatives = " | ".join(f'"{p}"' for p in _names(props))
    rules = [rule.replace("{is}", defines).replace("{alternatives}", alternatives) for rule in _RULES]
    return "\n".join([root, *rules, ""])


def gbnf(props: Sequence[str]) -> str:
    """GBNF (llama.cpp): ``root`` is one formula, spaced as ``F(p6 & F(p7 & F p1))``."""
    return _grammar("root ::= disj", props, " ::=")


def lark(props: Sequence[str]) -> str:
    """The same grammar in Lark syntax (llguidance)."""
    # A completion prompt ends in "Task:": the answer may open with a space and end its line.
    return _grammar('start: " "? disj "\\n"?', props, ":")


def sequence_lark(props: Sequence[str], visits: int = 6) -> str:
    """Lark (llguidance): a nested-``F`` sequence of at most ``visits`` visits, ``F(a & F(b & F c))``.

    The tighter language for a small model: every answer is a finished sequence (no
    runaway nesting) of the site's regions; which regions and in which order is the model's
    choice and the verifier's judgement.
    """
    if visits < 1:
        raise ValueError("a sequence has at least one visit")
    alternatives = " | ".join(f'"{p}"' for p in _names(props))
    rules = [f'start: " "? seq{visits} "\\n"?', 'seq1: "F " prop']
    rules += [f'seq{k}: "F " prop | "F(" prop " & " seq{k - 1} ")"' for k in range(2, visits + 1)]
    return "\n".join([*rules, f"prop: {alternatives}", ""])


def regex(props: Sequence[str]) -> str:
    """A regular expression over the grammar's tokens (not their nesting)."""
    tokens = "|".join(re.escape(p) for p in _names(props))
    return rf"^(?:F|!|&|\||\(|\)| |{tokens})+$"


def json_schema(props: Sequence[str]) -> dict[str, Any]:
    """``{"formula": "…"}``, the formula's tokens restricted to the grammar's."""
    return {
        "type": "object",
        "properties": {"formula": {"type": "string", "pattern": regex(props)}},
        "required": ["formula"],
        "additionalProperties": False,
    }
