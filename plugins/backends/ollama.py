"""The ``ollama`` backend: the official ``ollama`` client against a local or remote Ollama.

Config or environment: ``host`` (OLLAMA_HOST, default http://127.0.0.1:11434), ``model``
(MRTA_OLLAMA_MODEL, default ``llama3.1``), ``timeout`` seconds per request (default 60),
``temperature`` (default 0, so the same prompt tends to give the same formula).
``check()`` is the preflight: the server answers and has the model pulled (docs/llm.md).
"""

from __future__ import annotations

from collections.abc import Callable

from mrta.core.errors import InputError
from mrta.core.hookspecs import hookimpl
from mrta.core.inference import GenerationRequest
from mrta.plugins.backends._chat import messages, number, setting


class OllamaBackend:
    def __init__(
        self,
        host: str | None = None,
        model: str | None = None,
        timeout: float | str = 60.0,
        temperature: float | str = 0.0,
    ) -> None:
        self.host = setting(host, "OLLAMA_HOST", "http://127.0.0.1:11434")
        self.model = setting(model, "MRTA_OLLAMA_MODEL", "llama3.1") or "llama3.1"
        self.timeout = number("ollama", "timeout", timeout)
        self.temperature = number("ollama", "temperature", temperature)
        # Imported here: the client library takes about a second to import, and every
        # `mrta` command loads the plugin registry.
        import ollama

        self.client = ollama.Client(host=self.host, timeout=self.timeout)

    def _ask(self, request: GenerationRequest) -> str:
        response = self.client.chat(
            model=self.model,
            messages=messages(request),
            options={"temperature": self.temperature},
        )
        return response.message.content or ""

    def check(self) -> None:
        """Preflight: reach the Ollama server and find the model among those it has pulled."""
        import ollama

        client = ollama.Client(host=self.host, timeout=min(self.timeout, 10.0))
        try:
            pulled = [m.model or "" for m in client.list().models]
        except (ConnectionError, ollama.ResponseError, OSError) as exc:
            raise InputError(
                f"backend 'ollama': cannot reach Ollama at {self.host} ({exc}); start it (`ollama serve`) or fix "
                "OLLAMA_HOST / --backend-config host=…"
            ) from None
        except Exception as exc:  # httpx timeouts and protocol errors: the server is not usable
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
