"""Backends as plugins: the real openai/ollama clients against local wire-protocol servers,
the transformers backend on a tiny random model, replay, and the prompt set.

The servers listen on 127.0.0.1 at a free port and play a script of behaviours per request:
a normal reply, a slow reply past the client's timeout, HTTP 500, malformed JSON, prose.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from mrta.core import registry
from mrta.core.inference import Inference
from mrta.core.loader import apply_overrides

from .test_verify import TABLE_III

GOOD = "```ltl\nF (p2 & F p4)\n```"
PROSE = "Sure. The robots should fetch reagent first. The formula is: `F(p2 && <> p4)`."
SLOW_SECONDS = 2.0


class Script:
    """Behaviours served in order (the last one repeats) and the request bodies seen."""

    def __init__(self, behaviours: list[tuple[str, str]]) -> None:
        self.behaviours = behaviours
        self.bodies: list[dict] = []
        self.lock = threading.Lock()
        self.in_flight = 0
        self.most = 0  # the most requests the server had at once

    def next(self) -> tuple[str, str]:
        with self.lock:
            return self.behaviours.pop(0) if len(self.behaviours) > 1 else self.behaviours[0]


def openai_body(content: str, path: str = "/v1/chat/completions") -> dict:
    if path == "/v1/completions":
        return {
            "id": "cmpl-1",
            "object": "text_completion",
            "created": 0,
            "model": "tiny",
            "choices": [{"index": 0, "text": content, "finish_reason": "stop", "logprobs": None}],
        }
    return {
        "id": "chatcmpl-1",
        "object": "chat.completion",
        "created": 0,
        "model": "tiny",
        "choices": [{"index": 0, "message": {"role": "assistant", "content": content}, "finish_reason": "stop"}],
        "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2},
    }


def ollama_body(content: str, path: str = "/api/chat") -> dict:
    if path == "/api/generate":
        return {"model": "tiny", "created_at": "2024-01-01T00:00:00Z", "response": content, "done": True}
    return {
        "model": "tiny",
        "created_at": "2024-01-01T00:00:00Z",
        "message": {"role": "assistant", "content": content},
        "done": True,
        "done_reason": "stop",
    }


def serve(path: str, wrap, script: Script, extra_paths: tuple[str, ...] = ()) -> Iterator[str]:
    class Handler(BaseHTTPRequestHandler):
        def log_message(self, *args) -> None:  # keep pytest output clean
            pass

        def do_POST(self) -> None:
            length = int(self.headers.get("Content-Length", 0))
            body = json.loads(self.rfile.read(length) or b"{}")
            script.bodies.append({"path": self.path, **body})
            if self.path not in (path, *extra_paths):
                self.send_error(404)
                return
            kind, content = script.next()
            with script.lock:
                script.in_flight += 1
                script.most = max(script.most, script.in_flight)
            if kind == "slow":
                time.sleep(SLOW_SECONDS)
            if kind == "hold":
                time.sleep(0.3)
            with script.lock:
                script.in_flight -= 1
            if kind == "error":
                payload, status = b'{"error": {"message": "boom"}}', 500
            elif kind == "busy":
                payload, status = b'{"error": {"message": "server busy"}}', 503
            elif kind == "malformed":
                payload, status = b'{"choices": [ {"message": ', 200
            else:
                payload, status = json.dumps(wrap(content, self.path)).encode(), 200
            try:
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(payload)))
                self.end_headers()
                self.wfile.write(payload)
            except (BrokenPipeError, ConnectionResetError):
                pass  # the client gave up (timeout): that is the point of the slow case

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    server.daemon_threads = True
    server.block_on_close = False
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


@pytest.fixture
def s1(chemlab):
    sets, thresholds = TABLE_III["S1"]
    return apply_overrides(chemlab, sets, thresholds)


@pytest.fixture(autouse=True)
def _no_proxy(monkeypatch):
    monkeypatch.setenv("NO_PROXY", "127.0.0.1,localhost")
    for var in ("HTTP_PROXY", "HTTPS_PROXY", "ALL_PROXY", "http_proxy", "https_proxy", "all_proxy"):
        monkeypatch.delenv(var, raising=False)


def test_builtin_backends_and_prompt_set_are_registered():
    assert {"symbolic", "openai", "ollama", "transformers", "replay"} <= set(registry.registry("backend"))
    assert "default" in registry.registry("prompt_set")


# --- openai --------------------------------------------------------------------------


def openai_inference(world, url, script_timeout=0.5, **extra):
    config = {
        "base_url": f"{url}/v1",
        "api_key": "test",
        "model": "tiny",
        "timeout": str(script_timeout),
        "max_retries": "0",
        **extra,
    }
    return Inference(world, backend="openai", backend_config=config, max_regenerations=2)


@pytest.mark.timeout(20)
@pytest.mark.parametrize(
    ("behaviours", "ok", "nr", "failure"),
    [
        ([("ok", GOOD)], True, 0, None),
        ([("ok", PROSE)], True, 0, None),
        ([("slow", GOOD), ("ok", GOOD)], True, 1, "Timeout"),
        ([("error", ""), ("ok", GOOD)], True, 1, "InternalServerError"),
        ([("malformed", ""), ("ok", GOOD)], True, 1, "backend failed"),
        (
            [("ok", "I would rather not say."), ("ok", "Fetch the reagent, then go to the lab.")],
            False,
            2,
            "no LTL formula",
        ),
    ],
)
def test_openai_backend(s1, behaviours, ok, nr, failure):
    script = Script(list(behaviours))
    for url in serve("/v1/chat/completions", openai_body, script):
        result = openai_inference(s1, url).infer(s1.initial_state(), "p4")
    assert result.ok is ok and result.regenerations == nr
    if ok:
        assert result.formula is not None and "p2" in result.formula
    else:
        assert result.fail_safe is not None and len(result.fail_safe.history) == 3
    if failure:
        assert failure in result.attempts[0].reasons[0]
    body = script.bodies[0]
    assert body["model"] == "tiny" and body["messages"][-1]["role"] == "user"
    assert "Analytical Chemistry Laboratory (p4)" in body["messages"][-1]["content"]


@pytest.mark.timeout(20)
def test_openai_slow_server_never_holds_the_loop_past_its_timeouts(s1):
    script = Script([("slow", GOOD)])
    for url in serve("/v1/chat/completions", openai_body, script):
        result = openai_inference(s1, url, script_timeout=0.3).infer(s1.initial_state(), "p4")
    # One request per attempt (max_retries=0), each abandoned at the client timeout; the
    # test's own timeout mark is what catches a hang.
    assert not result.ok and result.fail_safe is not None
    assert len(script.bodies) == 3
    assert len(result.attempts) == 3 and all("Timeout" in a.reasons[0] for a in result.attempts)


def test_openai_needs_a_key_or_a_server(monkeypatch, chemlab):
    from mrta.core.errors import InputError

    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)
    with pytest.raises(InputError, match="OPENAI_API_KEY"):
        Inference(chemlab, backend="openai")


def test_openai_reads_the_environment(monkeypatch):
    from mrta.plugins.backends.openai import OpenAIBackend

    monkeypatch.setenv("OPENAI_BASE_URL", "http://127.0.0.1:9/v1")
    monkeypatch.setenv("OPENAI_API_KEY", "k")
    monkeypatch.setenv("MRTA_OPENAI_MODEL", "m-from-env")
    backend = OpenAIBackend()
    assert backend.model == "m-from-env" and str(backend.client.base_url).startswith("http://127.0.0.1:9/v1")
    # The client never retries by itself (a retry after a timeout waits behind the abandoned
    # request); busy and refused requests are retried by the backend, within the attempt.
    assert backend.client.max_retries == 0 and backend.options.max_retries == 2


# --- ollama --------------------------------------------------------------------------


@pytest.mark.timeout(20)
@pytest.mark.parametrize(
    ("behaviours", "ok", "nr", "failure"),
    [
        ([("ok", GOOD)], True, 0, None),
        ([("ok", PROSE)], True, 0, None),
        ([("slow", GOOD), ("ok", GOOD)], True, 1, "Timeout"),
        ([("error", ""), ("ok", GOOD)], True, 1, "ResponseError"),
        ([("malformed", ""), ("ok", GOOD)], True, 1, "backend failed"),
        ([("ok", "no formula here")], False, 2, "no LTL formula"),
    ],
)
def test_ollama_backend(s1, behaviours, ok, nr, failure):
    script = Script(list(behaviours))
    for url in serve("/api/chat", ollama_body, script):
        config = {"host": url, "model": "tiny", "timeout": "0.5"}
        result = Inference(s1, backend="ollama", backend_config=config, max_regenerations=2).infer(
            s1.initial_state(), "p4"
        )
    assert result.ok is ok and result.regenerations == nr
    if not ok:
        assert result.fail_safe is not None and result.fail_safe.standby == "p0"
    if failure:
        assert failure in result.attempts[0].reasons[0]
    body = script.bodies[0]
    assert body["path"] == "/api/chat" and body["model"] == "tiny" and body["stream"] is False


def test_ollama_host_from_environment(monkeypatch):
    from mrta.plugins.backends.ollama import OllamaBackend

    monkeypatch.setenv("OLLAMA_HOST", "http://127.0.0.1:9")
    assert OllamaBackend().host == "http://127.0.0.1:9"


# --- transformers --------------------------------------------------------------------


@pytest.mark.timeout(60)
def test_transformers_garbage_ends_in_the_fail_safe(s1, tmp_path, monkeypatch):
    transformers = pytest.importorskip("transformers")
    torch = pytest.importorskip("torch")
    tokenizers = pytest.importorskip("tokenizers")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    torch.manual_seed(0)
    # A word-level tokenizer built here, from the prompt's own words: no hub access.
    words = ["F", "G", "p1", "p2", "p4", "p7", "&", "|", "(", ")", "!", "the", "robots", "water", "reagent"]
    vocab = {"[UNK]": 0, "[EOS]": 1, **{w: i + 2 for i, w in enumerate(words)}}
    tok = tokenizers.Tokenizer(tokenizers.models.WordLevel(vocab, unk_token="[UNK]"))
    tok.pre_tokenizer = tokenizers.pre_tokenizers.Whitespace()
    fast = transformers.PreTrainedTokenizerFast(tokenizer_object=tok, unk_token="[UNK]", eos_token="[EOS]")
    fast.save_pretrained(tmp_path)
    config = transformers.GPT2Config(vocab_size=len(vocab), n_layer=1, n_head=2, n_embd=32, n_positions=512)
    transformers.GPT2LMHeadModel(config).save_pretrained(tmp_path)
    inference = Inference(
        s1, backend="transformers", backend_config={"path": str(tmp_path), "max_new_tokens": "8"}, max_regenerations=2
    )
    result = inference.infer(s1.initial_state(), "p4")
    assert not result.ok and result.fail_safe is not None
    assert len(result.attempts) == 3 and all(a.reasons for a in result.attempts)


def test_transformers_reports_a_missing_directory(chemlab, tmp_path):
    from mrta.core.errors import InputError

    with pytest.raises(InputError, match="transformers"):
        Inference(chemlab, backend="transformers", backend_config={"path": str(tmp_path / "none")})


# --- replay --------------------------------------------------------------------------


def test_replay_reproduces_a_session(s1, tmp_path):
    from mrta.plugins.backends.replay import record

    live = Inference(
        s1,
        backend=_Script(["G p2 & G p4", "F(p7 & F p4)", "```ltl\nF (p2 & F p4)\n```"], ["VALID"]),
        model_review=True,
    ).infer(s1.initial_state(), "p4")
    assert live.ok and live.regenerations == 2
    path = tmp_path / "session.jsonl"
    record(path, live)
    runs = [
        Inference(s1, backend="replay", backend_config={"path": str(path)}, model_review=True).infer(
            s1.initial_state(), "p4"
        )
        for _ in range(2)
    ]
    for run in runs:
        assert run.attempts == live.attempts
        assert run.formula == live.formula and run.regenerations == live.regenerations


def test_replay_reads_json_lists_and_runs_out(s1, tmp_path):
    path = tmp_path / "answers.json"
    path.write_text(json.dumps({"answers": ["F p4"]}))
    result = Inference(s1, backend="replay", backend_config={"path": str(path)}, max_regenerations=1).infer(
        s1.initial_state(), "p4"
    )
    assert not result.ok
    assert "ReplayExhausted" in result.attempts[1].reasons[0]


def test_replay_rejects_a_bad_file(chemlab, tmp_path):
    from mrta.core.errors import InputError

    path = tmp_path / "bad.json"
    path.write_text("{not json\n")
    with pytest.raises(InputError, match="neither JSON nor JSON Lines"):
        Inference(chemlab, backend="replay", backend_config={"path": str(path)})


class _Script:
    def __init__(self, answers, reviews):
        self.answers, self.reviews = list(answers), list(reviews)

    def generate(self, request):
        return self.answers.pop(0)

    def review(self, request):
        return self.reviews.pop(0)


# --- prompts -------------------------------------------------------------------------


def test_prompts_have_the_paper_parts(s1):
    from mrta.core.inference import Attempt
    from mrta.core.issue import describe

    prompts = registry.lookup("prompt_set", "default")
    state = s1.initial_state()
    issue = describe(s1, state, "p4")
    failed = Attempt(formula="F(p7 & F p4)", raw="", reasons=("never visits p2",), counterexample=("p7", "p4"))
    p1 = prompts.render("generation", s1, state, issue, [])
    p2 = prompts.render("review", s1, state, issue, [], "F(p2 & F p4)")
    p3 = prompts.render("regeneration", s1, state, issue, [failed])
    for prompt in (p1, p2, p3):
        assert "p2 Reagent Preparation Room" in prompt  # background
        assert "p2 supplies reagent" in prompt  # the site's facts
        assert "F(s & F r)" in prompt and "planner" in prompt  # LTL syntax with its example, rules left to the planner
        assert issue.text(s1) in prompt  # current issue
        assert "$" not in prompt  # every template field was filled
    assert "```ltl" in p1 and "Failed attempts" not in p1
    assert "bypassed" in p2 and "F(p2 & F p4)" in p2 and "INVALID" in p2
    assert "`F(p7 & F p4)` failed: never visits p2" in p3 and "p7 → p4" in p3


# --- small local models: limits, constrained decoding, completion prompts (issue 23) ----


def _one_request(url, backend="openai", **config):
    """One attempt through the backend as the loop makes it, and the body the server saw."""
    from mrta.core.inference import GenerationRequest
    from mrta.core.issue import describe
    from mrta.core.loader import load_world

    from .conftest import CHEMLAB

    world = load_world(CHEMLAB)
    state = world.initial_state()
    request = GenerationRequest(world, state, describe(world, state, "p1"), prompt="the prompt")
    if backend == "openai":
        config = {"base_url": f"{url}/v1", "api_key": "t", "model": "tiny", "timeout": "5", **config}
    else:
        config = {"host": url, "model": "tiny", "timeout": "5", **config}
    return registry.create("backend", backend, **config).generate(request)


@pytest.mark.timeout(20)
def test_openai_sends_max_tokens_stop_and_the_grammar():
    from mrta.core import task_grammar

    script = Script([("ok", "F(p7 & F p1)")])
    for url in serve("/v1/chat/completions", openai_body, script):
        _one_request(url, max_tokens="40", stop='["\\n\\n"]', constrain="grammar")
    body = script.bodies[0]
    assert body["max_tokens"] == 40 and body["stop"] == ["\n\n"]
    # llama.cpp's GBNF field, over exactly the site's propositions.
    assert body["grammar"] == task_grammar.gbnf([f"p{i}" for i in range(8)])
    assert 'prop ::= "p0" | "p1"' in body["grammar"] and "p8" not in body["grammar"]


@pytest.mark.timeout(20)
def test_openai_structured_outputs_are_a_json_schema_over_the_site():
    import re

    script = Script([("ok", '{"formula": "F(p6 & F(p7 & F p1))"}')])
    for url in serve("/v1/chat/completions", openai_body, script):
        answer = _one_request(url, constrain="json")
    assert answer == "F(p6 & F(p7 & F p1))"  # the JSON answer unwrapped
    fmt = script.bodies[0]["response_format"]
    assert fmt["type"] == "json_schema" and fmt["json_schema"]["strict"] is True
    pattern = fmt["json_schema"]["schema"]["properties"]["formula"]["pattern"]
    assert re.match(pattern, "F(p6 & F(p7 & F p1))") and not re.match(pattern, "F(p9 & F p1)")
    assert not re.match(pattern, "G p1")


@pytest.mark.timeout(20)
def test_ollama_sends_num_predict_stop_and_format():
    script = Script([("ok", '{"formula": "F(p7 & F p1)"}')])
    for url in serve("/api/chat", ollama_body, script):
        answer = _one_request(url, "ollama", max_tokens="32", stop="END", constrain="json")
    body = script.bodies[0]
    assert answer == "F(p7 & F p1)"
    assert body["options"]["num_predict"] == 32 and body["options"]["stop"] == ["END"]
    assert body["format"]["properties"]["formula"]["type"] == "string"


@pytest.mark.timeout(30)
def test_a_completion_model_gets_the_few_shot_prompts_by_itself(s1):
    script = Script([("ok", " F(p2 & F p4)")])
    for url in serve("/v1/completions", openai_body, script):
        config = {"base_url": f"{url}/v1", "api_key": "t", "model": "tiny", "completion": "true", "timeout": "5"}
        inference = Inference(s1, backend="openai", backend_config=config, max_regenerations=0)
        result = inference.infer(s1.initial_state(), "p4")
    assert inference.prompts_name == "few-shot"
    assert result.ok and result.formula == "F(p2 & F p4)"
    body = script.bodies[0]
    assert body["path"] == "/v1/completions" and body["stop"] == ["\n"]
    assert body["prompt"].endswith("Region: p4.\nTask:") and "Task: F(q5 & F q3)" in body["prompt"]
    for url in serve("/api/generate", ollama_body, script := Script([("ok", " F(p2 & F p4)")])):
        config = {"host": url, "model": "tiny", "completion": "true", "timeout": "5"}
        assert Inference(s1, backend="ollama", backend_config=config).infer(s1.initial_state(), "p4").ok
    assert script.bodies[0]["raw"] is True and script.bodies[0]["options"]["stop"] == ["\n"]


@pytest.mark.timeout(30)
@pytest.mark.parametrize("limit", [1, 2])
def test_requests_in_flight_never_exceed_the_concurrency_limit(limit):
    script = Script([("hold", GOOD)])
    for url in serve("/v1/chat/completions", openai_body, script):
        # Four regions at once, through two backend objects of one process (the check and the loop's).
        threads = [
            threading.Thread(target=_one_request, args=(url,), kwargs={"concurrency": str(limit)}) for _ in range(4)
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    assert len(script.bodies) == 4 and script.most == limit


@pytest.mark.timeout(30)
def test_a_timed_out_request_is_not_retried_so_the_worst_case_is_1_plus_nm_timeouts(s1):
    script = Script([("slow", GOOD)])
    for url in serve("/v1/chat/completions", openai_body, script):
        started = time.monotonic()
        # Default retries (2): they are for busy or refused requests, never after a timeout.
        config = {"base_url": f"{url}/v1", "api_key": "t", "model": "tiny", "timeout": "0.4"}
        result = Inference(s1, backend="openai", backend_config=config, max_regenerations=2).infer(
            s1.initial_state(), "p4"
        )
        took = time.monotonic() - started
    assert not result.ok and len(script.bodies) == 3  # one request per attempt
    assert all("did not answer within" in a.reasons[0] for a in result.attempts)
    assert took < 3 * 0.4 + 1.5  # (1 + N_m) x timeout, plus the verifier's time


@pytest.mark.timeout(30)
def test_busy_is_retried_within_the_attempt_and_told_apart_from_refused(s1):
    import socket

    script = Script([("busy", ""), ("busy", ""), ("ok", GOOD)])
    for url in serve("/v1/chat/completions", openai_body, script):
        answer = _one_request(url, timeout="10")
    assert "p2" in answer and len(script.bodies) == 3  # two 503s, then the answer, in one attempt
    for url in serve("/v1/chat/completions", openai_body, Script([("busy", "")])):
        with pytest.raises(Exception, match="is busy .*503"):
            _one_request(url, timeout="3", max_retries="1")
    with socket.socket() as sock:  # a port nothing listens on: refused
        sock.bind(("127.0.0.1", 0))
        dead = f"http://127.0.0.1:{sock.getsockname()[1]}"
    for backend in ("openai", "ollama"):
        with pytest.raises(Exception, match="connection refused") as failure:
            _one_request(dead, backend, max_retries="0")
        assert type(failure.value).__name__ == "BackendDown"


@pytest.mark.timeout(20)
def test_the_deadline_cuts_the_call_and_ends_the_loop(s1):
    script = Script([("slow", GOOD)])
    for url in serve("/v1/chat/completions", openai_body, script):
        config = {"base_url": f"{url}/v1", "api_key": "t", "model": "tiny", "timeout": "60"}
        inference = Inference(s1, backend="openai", backend_config=config, max_regenerations=5)
        started = time.monotonic()
        result = inference.infer(s1.initial_state(), "p4", deadline=started + 0.6)
        took = time.monotonic() - started
    assert not result.ok and result.fail_safe is not None and took < SLOW_SECONDS
    assert "deadline" in result.fail_safe.message and len(script.bodies) == 1


@pytest.mark.timeout(20)
def test_regeneration_prompts_carry_the_reasons_not_the_models_text(s1):
    echo = "Robot tasks Robot tasks GARBAGE-ECHO " * 20
    script = Script([("ok", echo), ("ok", "G p4"), ("ok", GOOD)])
    for url in serve("/v1/chat/completions", openai_body, script):
        result = openai_inference(s1, url, script_timeout=5).infer(s1.initial_state(), "p4")
    assert result.ok and len(script.bodies) == 3
    second, third = (b["messages"][-1]["content"] for b in script.bodies[1:])
    assert "GARBAGE-ECHO" not in second and "GARBAGE-ECHO" not in third
    assert "no LTL formula found" in second and "`G p4` failed" in third


def test_model_review_with_a_completion_model_is_an_input_error(s1):
    from mrta.core.errors import InputError

    with pytest.raises(InputError, match="--model-review needs a chat model"):
        Inference(s1, backend=_Script([], []), prompt_set="few-shot", model_review=True)
