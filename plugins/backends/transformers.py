"""The ``transformers`` backend: a causal language model from a local directory.

Needs the optional extra ``mrta[local-llm]`` (transformers and torch); both are imported
only when this backend is created. The model loads with ``local_files_only`` — it never
reaches the Hugging Face Hub. Config: ``path`` (MRTA_TRANSFORMERS_MODEL), ``max_new_tokens``
(default 64), ``device`` (default ``cpu``). Decoding is greedy, so answers are repeatable.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mrta.core.errors import InputError
from mrta.core.hookspecs import hookimpl
from mrta.core.inference import GenerationRequest
from mrta.plugins.backends._chat import number, setting


class TransformersBackend:
    def __init__(self, path: str | None = None, max_new_tokens: int | str = 64, device: str = "cpu") -> None:
        where = setting(path, "MRTA_TRANSFORMERS_MODEL")
        if where is None:
            raise InputError("backend 'transformers' needs a model directory: --backend-config path=DIR")
        self.path = Path(where)
        if not self.path.is_dir():
            raise InputError(f"backend 'transformers': path {str(self.path)!r} is not a model directory")
        try:
            self._transformers: Any = importlib.import_module("transformers")
            self._torch: Any = importlib.import_module("torch")
        except ImportError as exc:
            raise InputError(
                f"backend 'transformers' needs the optional extra: pip install 'mrta[local-llm]' ({exc})"
            ) from None
        self.max_new_tokens = int(number("transformers", "max_new_tokens", max_new_tokens, int))
        self.device = device
        try:
            self.tokenizer = self._transformers.AutoTokenizer.from_pretrained(str(self.path), local_files_only=True)
            self.model = self._transformers.AutoModelForCausalLM.from_pretrained(str(self.path), local_files_only=True)
        except (OSError, ValueError) as exc:
            raise InputError(f"backend 'transformers': cannot load a model from {str(self.path)!r}: {exc}") from None
        self.model.to(device)
        self.model.eval()

    def generate(self, request: GenerationRequest) -> str:
        inputs = self.tokenizer(request.prompt, return_tensors="pt").to(self.device)
        # Keep the prompt inside the model's context window; the issue and the rules are at its end.
        limit = getattr(self.model.config, "n_positions", None) or getattr(
            self.model.config, "max_position_embeddings", 0
        )
        if limit:
            keep = max(1, int(limit) - self.max_new_tokens)
            inputs = {k: v[:, -keep:] for k, v in inputs.items()}
        pad = self.tokenizer.pad_token_id if self.tokenizer.pad_token_id is not None else self.tokenizer.eos_token_id
        with self._torch.no_grad():
            output = self.model.generate(
                **inputs, max_new_tokens=self.max_new_tokens, do_sample=False, pad_token_id=pad
            )
        new = output[0][inputs["input_ids"].shape[1] :]
        return str(self.tokenizer.decode(new, skip_special_tokens=True))


@hookimpl
def register_backends(register: Callable[..., None]) -> None:
    register("transformers", TransformersBackend)
