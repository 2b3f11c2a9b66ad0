"""The ``openai`` backend: the official ``openai`` client, so any OpenAI-compatible server works.

Config (``--backend-config KEY=VALUE``) or environment: ``model`` (MRTA_OPENAI_MODEL,
default ``gpt-4o``, the paper's model), ``base_url`` (OPENAI_BASE_URL), ``api_key``
(OPENAI_API_KEY; a local server given by ``base_url`` needs none), ``timeout`` seconds per
request (default 60), ``max_retries`` (default 1: the inference loop already
regenerates, so long client-side retry chains only delay the fail-safe) and
``temperature`` (default 0). ``check()`` is the preflight ``mrta run``/``mrta infer`` run
before anything starts: the server answers, the key is accepted, the model is served.
docs/llm.md has the whole story.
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
        self.base_url = base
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

    def check(self) -> None:
        """Preflight: reach the server, have the key accepted, find the model among those served."""
        import openai

        where = self.base_url or "https://api.openai.com/v1"
        client = self.client.with_options(timeout=min(self.timeout, 10.0), max_retries=0)
        try:
            served = [m.id for m in client.models.list()]
        except openai.AuthenticationError:
            raise InputError(
                f"backend 'openai': {where} refused the API key (401); set OPENAI_API_KEY or --backend-config api_key=…"
            ) from None
        except openai.NotFoundError:
            return  # a server without a model list (some OpenAI-compatible ones): the first request will tell
        except openai.APIConnectionError as exc:
            raise InputError(
                f"backend 'openai': cannot reach {where} ({exc}); start the server or fix OPENAI_BASE_URL / "
                "--backend-config base_url=…"
            ) from None
        except openai.APIStatusError as exc:
            raise InputError(f"backend 'openai': {where} answered HTTP {exc.status_code} to GET /models") from None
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
