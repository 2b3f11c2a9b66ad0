"""The ``openai`` backend: the official ``openai`` client, so any OpenAI-compatible server works.

Config (``--backend-config KEY=VALUE``) or environment: ``model`` (MRTA_OPENAI_MODEL,
default ``gpt-4o``, the paper's model), ``base_url`` (OPENAI_BASE_URL), ``api_key``
(OPENAI_API_KEY; a local server given by ``base_url`` needs none), and the settings every
server backend takes (``_chat.ServerOptions``): ``timeout`` seconds per attempt (default
60), ``max_tokens`` (default 256), ``stop``, ``concurrency`` (requests in flight; default
1 for a server of your own, 4 for api.openai.com), ``max_retries`` (of a busy or refused
request, never of a timed-out one; default 2), ``constrain`` (``none``; ``grammar``:
llama.cpp's GBNF ``grammar`` field; ``json``: a JSON-schema ``response_format``, OpenAI's
structured outputs) and ``completion`` (``true``: the ``/completions`` endpoint and the
few-shot prompts, for a base model). ``temperature`` defaults to 0. ``check()`` is the
preflight ``mrta run``/``mrta infer`` run before anything starts. docs/llm.md has the whole
story.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from mrta.core.errors import InputError
from mrta.core.hookspecs import hookimpl
from mrta.core.inference import GenerationRequest
from mrta.plugins.backends._chat import (
    Failure,
    ServerOptions,
    bounded,
    grammar,
    messages,
    number,
    refused,
    schema,
    setting,
    timed_out,
    unwrap,
    warn,
)


def classify(exc: Exception) -> Failure | None:
    """Refused, busy, or timed out: the three ways a server fails that the loop tells apart."""
    import openai

    if isinstance(exc, openai.APITimeoutError):
        return "timeout"
    if isinstance(exc, openai.APIConnectionError):
        return "refused" if refused(exc) else "timeout" if timed_out(exc) else None
    if isinstance(exc, openai.APIStatusError) and exc.status_code in (429, 503):
        return "busy"
    return None


class OpenAIBackend:
    def __init__(
        self,
        model: str | None = None,
        base_url: str | None = None,
        api_key: str | None = None,
        timeout: float | str = 60.0,
        max_retries: int | str = 2,
        temperature: float | str = 0.0,
        max_tokens: int | str = 256,
        stop: Any = None,
        concurrency: int | str | None = None,
        constrain: str | None = None,
        completion: bool | str = False,
    ) -> None:
        self.model = setting(model, "MRTA_OPENAI_MODEL", "gpt-4o") or "gpt-4o"
        base = setting(base_url, "OPENAI_BASE_URL")
        self.base_url = base
        key = setting(api_key, "OPENAI_API_KEY")
        if key is None:
            if base is None:
                raise InputError(
                    "backend 'openai' needs an API key: set OPENAI_API_KEY or pass --backend-config api_key=…, "
                    "or point base_url at an OpenAI-compatible server"
                )
            key = "not-needed"  # local OpenAI-compatible servers ignore it, the client insists on one
        self.options = ServerOptions.of(
            "openai",
            timeout=timeout,
            max_tokens=max_tokens,
            stop=stop,
            # A server of your own (llama.cpp, vLLM) often has one slot: do not race it.
            concurrency=concurrency if concurrency not in (None, "") else (1 if base else 4),
            max_retries=max_retries,
            constrain=constrain,
            completion=completion,
        )
        self.timeout = self.options.timeout
        self.temperature = number("openai", "temperature", temperature)
        # A completion model has no chat template: the loop gives it the few-shot prompts.
        self.chat = not self.options.completion
        self.where = base or "https://api.openai.com/v1"
        # Imported here: the client library takes about a second to import, and every
        # `mrta` command loads the plugin registry.
        import openai

        # No client-side retries: ``bounded`` retries only what failed fast, within the attempt's seconds.
        self.client = openai.OpenAI(api_key=key, base_url=base, timeout=self.timeout, max_retries=0)

    def _extra(self, request: GenerationRequest) -> dict[str, Any]:
        """Constrained decoding, as the server takes it (checked by the tests' local servers)."""
        if request.kind == "review":
            return {}  # a review is prose: VALID, or INVALID and why
        if self.options.constrain == "grammar":
            return {"extra_body": {"grammar": grammar(request)}}  # llama.cpp's llama-server
        if self.options.constrain == "json":
            return {
                "response_format": {
                    "type": "json_schema",
                    "json_schema": {"name": "robot_task", "strict": True, "schema": schema(request)},
                }
            }
        return {}

    def _once(self, request: GenerationRequest, seconds: float) -> str:
        client = self.client.with_options(timeout=seconds)
        common: dict[str, Any] = {
            "model": self.model,
            "temperature": self.temperature,
            "max_tokens": self.options.max_tokens,
            **self._extra(request),
        }
        stop = self.options.stops(request)
        if stop:
            common["stop"] = stop
        if self.options.completion:
            common.pop("response_format", None)  # the completions endpoint has none; the grammar field stays
            done = client.completions.create(prompt=request.prompt, **common)
            if not done.choices:
                raise ValueError("the server answered without choices")
            return done.choices[0].text or ""
        response = client.chat.completions.create(messages=messages(request), **common)  # type: ignore[arg-type]
        if not response.choices:
            raise ValueError("the server answered without choices")
        answer = response.choices[0].message.content or ""
        return unwrap(answer) if self.options.constrain == "json" and request.kind != "review" else answer

    def _ask(self, request: GenerationRequest) -> str:
        key = f"openai:{self.where}:{self.model}"
        return bounded(self.options, self.where, key, request, lambda s: self._once(request, s), classify)

    def check(self) -> None:
        """Preflight: reach the server, have the key accepted, find the model among those served."""
        import openai

        where = self.where
        client = self.client.with_options(timeout=min(self.timeout, 10.0), max_retries=0)
        try:
            served = [m.id for m in client.models.list()]
        except openai.AuthenticationError:
            raise InputError(
                f"backend 'openai': {where} refused the API key (401); set OPENAI_API_KEY or --backend-config api_key=…"
            ) from None
        except openai.NotFoundError:
            return  # a server without a model list (some OpenAI-compatible ones): the first request will tell
        except (openai.APIConnectionError, openai.APIStatusError) as exc:
            kind = classify(exc)
            if kind in ("busy", "timeout"):
                # Up but busy (another client, a model still loading): not a misconfiguration;
                # the attempts will wait for it within their timeout.
                warn(f"backend 'openai': {where} is up but busy ({type(exc).__name__}); attempts may time out")
                return
            if isinstance(exc, openai.APIStatusError):
                raise InputError(f"backend 'openai': {where} answered HTTP {exc.status_code} to GET /models") from None
            raise InputError(
                f"backend 'openai': cannot reach {where} ({exc}); start the server or fix OPENAI_BASE_URL / "
                "--backend-config base_url=…"
            ) from None
        if served and self.model not in served:
            shown = ", ".join(sorted(served)[:8]) + (", …" if len(served) > 8 else "")
            raise InputError(
                f"backend 'openai': model {self.model!r} is not served at {where} (it serves {shown}); "
                "set MRTA_OPENAI_MODEL or --backend-config model=…"
            )

    def generate(self, request: GenerationRequest) -> str:
        return self._ask(request)

    def review(self, request: GenerationRequest) -> str:
        return self._ask(request)


@hookimpl
def register_backends(register: Callable[..., None]) -> None:
    register("openai", OpenAIBackend)
