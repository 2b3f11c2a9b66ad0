"""The ``ollama`` backend: the official ``ollama`` client against a local or remote Ollama.

Config or environment: ``host`` (OLLAMA_HOST, default http://127.0.0.1:11434), ``model``
(MRTA_OLLAMA_MODEL, default ``llama3.1``), ``temperature`` (default 0, so the same prompt
tends to give the same formula), and the settings every server backend takes
(``_chat.ServerOptions``): ``timeout`` seconds per attempt (default 60), ``max_tokens``
(Ollama's ``num_predict``, default 256), ``stop``, ``concurrency`` (default 1, Ollama's
own default of one request per model), ``max_retries`` (of a busy or refused request;
default 2), ``constrain`` (``none``; ``json``: Ollama's ``format`` with a JSON schema whose
formula names only the site's propositions) and ``completion`` (``true``: ``/api/generate``
with ``raw``, and the few-shot prompts, for a base model). ``check()`` is the preflight:
the server answers and has the model pulled (docs/llm.md).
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
    import ollama

    if isinstance(exc, ollama.ResponseError):
        return "busy" if exc.status_code in (429, 503) else None
    if refused(exc) or isinstance(exc, ConnectionError):
        return "refused"  # the client's "Failed to connect to Ollama"
    if timed_out(exc):
        return "timeout"
    return None


class OllamaBackend:
    def __init__(
        self,
        host: str | None = None,
        model: str | None = None,
        timeout: float | str = 60.0,
        temperature: float | str = 0.0,
        max_tokens: int | str = 256,
        stop: Any = None,
        concurrency: int | str = 1,
        max_retries: int | str = 2,
        constrain: str | None = None,
        completion: bool | str = False,
    ) -> None:
        self.host = setting(host, "OLLAMA_HOST", "http://127.0.0.1:11434") or "http://127.0.0.1:11434"
        self.model = setting(model, "MRTA_OLLAMA_MODEL", "llama3.1") or "llama3.1"
        self.options = ServerOptions.of(
            "ollama",
            timeout=timeout,
            max_tokens=max_tokens,
            stop=stop,
            concurrency=concurrency,
            max_retries=max_retries,
            constrain=constrain,
            completion=completion,
        )
        self.timeout = self.options.timeout
        self.temperature = number("ollama", "temperature", temperature)
        self.chat = not self.options.completion
        # Imported here: the client library takes about a second to import, and every
        # `mrta` command loads the plugin registry.
        import ollama

        self._ollama = ollama
        self.client = ollama.Client(host=self.host, timeout=self.timeout)

    def _once(self, request: GenerationRequest, seconds: float) -> str:
        # A client per call: its timeout is what is left of the attempt (the region's deadline included).
        client = self._ollama.Client(host=self.host, timeout=seconds)
        options: dict[str, Any] = {"temperature": self.temperature, "num_predict": self.options.max_tokens}
        stop = self.options.stops(request)
        if stop:
            options["stop"] = stop
        constrained = self.options.constrain == "json" and request.kind != "review"
        extra: dict[str, Any] = {"format": schema(request)} if constrained else {}
        if self.options.completion:
            done = client.generate(model=self.model, prompt=request.prompt, raw=True, options=options, **extra)
            answer = done.response or ""
        else:
            response = client.chat(model=self.model, messages=messages(request), options=options, **extra)
            answer = response.message.content or ""
        return unwrap(answer) if constrained else answer

    def _ask(self, request: GenerationRequest) -> str:
        key = f"ollama:{self.host}:{self.model}"
        return bounded(self.options, self.host, key, request, lambda s: self._once(request, s), classify)

    def check(self) -> None:
        """Preflight: reach the Ollama server and find the model among those it has pulled."""
        import ollama

        client = ollama.Client(host=self.host, timeout=min(self.timeout, 10.0))
        try:
            pulled = [m.model or "" for m in client.list().models]
        except Exception as exc:
            kind = classify(exc)
            if kind in ("busy", "timeout"):
                # Up but busy: not a misconfiguration; the attempts wait for it within their timeout.
                warn(f"backend 'ollama': {self.host} is up but busy ({type(exc).__name__}); attempts may time out")
                return
            if kind == "refused" or isinstance(exc, (ollama.ResponseError, OSError)):
                raise InputError(
                    f"backend 'ollama': cannot reach Ollama at {self.host} ({exc}); start it (`ollama serve`) or fix "
                    "OLLAMA_HOST / --backend-config host=…"
                ) from None
            # httpx protocol errors: the server is not usable
            raise InputError(f"backend 'ollama': {self.host} did not answer ({type(exc).__name__}: {exc})") from None
        names = set(pulled) | {name.removesuffix(":latest") for name in pulled}
        if self.model not in names:
            shown = ", ".join(sorted(pulled)) or "none"
            raise InputError(
                f"backend 'ollama': model {self.model!r} is not pulled at {self.host} (it has {shown}); "
                f"run `ollama pull {self.model}` or set MRTA_OLLAMA_MODEL / --backend-config model=…"
            )

    def generate(self, request: GenerationRequest) -> str:
        return self._ask(request)

    def review(self, request: GenerationRequest) -> str:
        return self._ask(request)


@hookimpl
def register_backends(register: Callable[..., None]) -> None:
    register("ollama", OllamaBackend)
