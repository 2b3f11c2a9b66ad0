"""The ``openai`` backend: the official ``openai`` client, so any OpenAI-compatible server works.

Config (``--backend-config KEY=VALUE``) or environment: ``model`` (MRTA_OPENAI_MODEL,
default ``gpt-4o``, the paper's model), ``base_url`` (OPENAI_BASE_URL), ``api_key``
(OPENAI_API_KEY; a local server given by ``base_url`` needs none), ``timeout`` seconds per
request (default 60) and ``max_retries`` (default 1: the inference loop already
regenerates, so long client-side retry chains only delay the fail-safe).
"""

from __future__ import annotations

from collections.abc import Callable

from mrta.core.errors import InputError
from mrta.core.hookspecs import hookimpl
from mrta.core.inference import GenerationRequest
from mrta.plugins.backends._chat import messages, number, setting


class OpenAIBackend:
    def __init__(
        self,
        model: str | None = None,
        base_url: str | None = None,
        api_key: str | None = None,
        timeout: float | str = 60.0,
        max_retries: int | str = 1,
        temperature: float | str = 0.0,
    ) -> None:
        self.model = setting(model, "MRTA_OPENAI_MODEL", "gpt-4o") or "gpt-4o"
        base = setting(base_url, "OPENAI_BASE_URL")
        key = setting(api_key, "OPENAI_API_KEY")
        if key is None:
            if base is None:
                raise InputError(
                    "backend 'openai' needs an API key: set OPENAI_API_KEY or pass --backend-config api_key=…, "
                    "or point base_url at an OpenAI-compatible server"
                )
            key = "not-needed"  # local OpenAI-compatible servers ignore it, the client insists on one
        self.timeout = number("openai", "timeout", timeout)
        self.temperature = number("openai", "temperature", temperature)
        # Imported here: the client library takes about a second to import, and every
        # `mrta` command loads the plugin registry.
        import openai

        self.client = openai.OpenAI(
            api_key=key,
            base_url=base,
            timeout=self.timeout,
            max_retries=int(number("openai", "max_retries", max_retries, int)),
        )

    def _ask(self, request: GenerationRequest) -> str:
        response = self.client.chat.completions.create(
            model=self.model,
            messages=messages(request),  # type: ignore[arg-type]
            temperature=self.temperature,
        )
        if not response.choices:
            raise ValueError("the server answered without choices")
        return response.choices[0].message.content or ""

    def generate(self, request: GenerationRequest) -> str:
        return self._ask(request)

    def review(self, request: GenerationRequest) -> str:
        return self._ask(request)


@hookimpl
def register_backends(register: Callable[..., None]) -> None:
    register("openai", OpenAIBackend)
