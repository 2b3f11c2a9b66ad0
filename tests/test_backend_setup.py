"""Connecting a model (docs/llm.md): preflight errors, --backend-config everywhere, no foreign cached formulas.

The real ``openai`` and ``ollama`` clients talk to a local fake server (``tests.fake_llm``).
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import pytest

from .conftest import CHEMLAB, EXAMPLES, ROOT
from .fake_llm import fake_llm

GOOD = "```ltl\nF(p6 & F(p7 & F p1))\n```"


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(autouse=True)
def _no_ambient_config(monkeypatch):
    for name in ("OPENAI_API_KEY", "OPENAI_BASE_URL", "MRTA_OPENAI_MODEL", "OLLAMA_HOST", "MRTA_OLLAMA_MODEL"):
        monkeypatch.delenv(name, raising=False)


def _infer(cli, tmp_path, *extra):
    return cli("infer", str(CHEMLAB), "--region", "p1", "--library", str(tmp_path / "tasks.sqlite"), *extra)


@pytest.mark.parametrize("backend", ["openai", "ollama"])
def test_unreachable_server_is_one_clear_error(cli, tmp_path, backend):
    key = "base_url" if backend == "openai" else "host"
    url = f"http://127.0.0.1:{_closed_port()}" + ("/v1" if backend == "openai" else "")
    r = _infer(cli, tmp_path, "--backend", backend, "--backend-config", f"{key}={url}")
    assert r.code == 2 and "cannot reach" in r.err and url in r.err, r.err
    assert len(r.err.strip().splitlines()) == 1 and "Traceback" not in r.err


@pytest.mark.parametrize("backend", ["openai", "ollama"])
def test_unknown_model_is_one_clear_error(cli, tmp_path, backend):
    with fake_llm(GOOD) as url:
        key = "base_url" if backend == "openai" else "host"
        where = f"{url}/v1" if backend == "openai" else url
        r = _infer(
            cli, tmp_path, "--backend", backend, "--backend-config", f"{key}={where}", "--backend-config", "model=nope"
        )
    assert r.code == 2 and "'nope'" in r.err and "tiny" in r.err, r.err


def test_missing_openai_key_is_one_clear_error(cli, tmp_path):
    r = _infer(cli, tmp_path, "--backend", "openai")
    assert r.code == 2 and "OPENAI_API_KEY" in r.err


def test_environment_variables_configure_the_clients(cli, tmp_path, monkeypatch):
    with fake_llm(GOOD) as url:
        monkeypatch.setenv("OPENAI_BASE_URL", f"{url}/v1")
        monkeypatch.setenv("MRTA_OPENAI_MODEL", "tiny")
        r = _infer(cli, tmp_path, "--backend", "openai")
        assert r.code == 0 and "F(p6 & F(p7 & F p1))" in r.out, r.out + r.err
        monkeypatch.setenv("OLLAMA_HOST", url)
        monkeypatch.setenv("MRTA_OLLAMA_MODEL", "tiny")
        r = _infer(cli, tmp_path, "--backend", "ollama")
        assert r.code == 0 and "task library" not in r.out, r.out + r.err  # openai's entry is not ollama's


def test_infer_never_prints_another_backends_cached_formula(cli, tmp_path):
    assert _infer(cli, tmp_path).code == 0  # the symbolic planner stores its formula
    assert "(from the task library)" in _infer(cli, tmp_path).out
    with fake_llm("I am not sure which rooms to visit.") as url:
        r = _infer(
            cli, tmp_path, "--backend", "ollama", "--backend-config", f"host={url}", "--backend-config", "model=tiny"
        )
    assert r.code == 1 and "task library" not in r.out and "FAIL-SAFE" in r.out, r.out


def test_run_preflight_fails_before_any_process_starts(cli):
    r = cli(
        "run",
        str(EXAMPLES / "chemlab"),
        "--backend",
        "ollama",
        "--backend-config",
        f"host=http://127.0.0.1:{_closed_port()}",
    )
    assert r.code == 2 and "cannot reach Ollama" in r.err and "[router]" not in r.out


def test_launch_file_backend_config_becomes_process_args(tmp_path):
    from mrta.runtime.launchfile import load_launch_file

    path = tmp_path / "site.toml"
    path.write_text(
        f'[launch]\nworld = "{CHEMLAB}"\n\n[[process]]\nid = "infer"\nkind = "infer"\n'
        'args = ["--backend", "ollama"]\nbackend_config = { model = "llama3.1", host = "http://10.0.0.5:11434" }\n'
    )
    launch = load_launch_file(path)
    assert launch.process[0].args == [
        "--backend",
        "ollama",
        "--backend-config",
        "model=llama3.1",
        "--backend-config",
        "host=http://10.0.0.5:11434",
    ]


@pytest.mark.integration
@pytest.mark.slow
def test_run_until_verified_ends_with_a_fail_safe_summary_when_the_model_is_useless(tmp_path):
    """The server passes the preflight but never answers with a formula: every region ends in the fail-safe."""
    server = subprocess.Popen(
        [sys.executable, "-m", "tests.fake_llm", "I cannot help with that."],
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        url = server.stdout.readline().strip()
        started = time.monotonic()
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "mrta.runtime",
                "run",
                str(EXAMPLES / "chemlab"),
                "--backend",
                "openai",
                "--backend-config",
                f"base_url={url}/v1",
                "--backend-config",
                "model=tiny",
                "--until-verified",
                "--timeout",
                "120",
            ],
            capture_output=True,
            text=True,
            timeout=150,
        )
        elapsed = time.monotonic() - started
    finally:
        server.terminate()
        server.wait(timeout=10)
    out = proc.stdout
    assert proc.returncode == 1, out[-3000:] + proc.stderr[-2000:]
    assert "nothing can change any more" in out and "timed out" not in out, out[-3000:]
    summary = out.split("[run] summary", 1)[1]
    assert "NOT verified" in summary and "fail-safe at p1" in summary and "no LTL formula found" in summary
    assert elapsed < 120
