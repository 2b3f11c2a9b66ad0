"""A CLI without tracebacks: each bad input or failing environment → its exit code and one
line on stderr naming the thing at fault, within a bounded wait. Run as a user runs it:
``python -m mrta.runtime`` in a subprocess, so interpreter-level noise would show too."""

from __future__ import annotations

import os
import socket
import subprocess
import sys

import pytest

from mrta.runtime.bus.config import free_port

from .conftest import CHEMLAB

MRTA = [sys.executable, "-m", "mrta.runtime"]
WORLD = str(CHEMLAB)


def mrta(*args: str, env: dict[str, str] | None = None, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*MRTA, *args], capture_output=True, text=True, timeout=timeout, env={**os.environ, **(env or {})}
    )


def one_line(result: subprocess.CompletedProcess[str]) -> str:
    """The single line a failed command printed on stderr (and nothing else went wrong)."""
    assert "Traceback" not in result.stderr + result.stdout, result.stderr
    assert "Fatal Python error" not in result.stderr + result.stdout, result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    return lines[0]


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, str]:
    from mcap.writer import Writer

    d = tmp_path_factory.mktemp("bad")
    (d / "binary.toml").write_bytes(bytes(range(128, 256)) * 4)
    (d / "empty.toml").write_text("")
    (d / "localhost.toml").write_text('[launch]\nrouter = "localhost"\n[[process]]\nid = "m"\nkind = "monitor"\n')
    (d / "port_toml.toml").write_text(
        '[launch]\nrouter = "tcp/127.0.0.1:http"\n[[process]]\nid = "m"\nkind = "monitor"\n'
    )
    (d / "grace.toml").write_text('[launch]\ngrace = nan\n[[process]]\nid = "m"\nkind = "monitor"\n')
    dead = f"tcp/127.0.0.1:{free_port()}"
    (d / "dead.toml").write_text(
        f'[launch]\nrouter = ""\nconnect = "{dead}"\nconnect_timeout = 1.0\n[[process]]\nid = "m"\nkind = "monitor"\n'
    )
    (d / "tls.json5").write_text(
        '{ transport: { link: { tls: { listen_private_key: "/no/such/key.pem", '
        'listen_certificate: "/no/such/cert.pem" } } } }'
    )
    with (d / "recording.mcap").open("wb") as f:
        writer = Writer(f)
        writer.start()
        writer.finish()
    return {p.stem: str(p) for p in d.iterdir()} | {"router": dead, "folder": str(d)}


# (arguments, exit code, words the one line must contain); {name} is a file of the fixture.
CASES = [
    # usage: numeric options
    (["run", WORLD, "--speedup", "0"], 2, ["--speedup", "greater than 0"]),
    (["run", WORLD, "--speedup", "-20"], 2, ["--speedup", "greater than 0"]),
    (["run", WORLD, "--speedup", "nan"], 2, ["--speedup", "nan is not a number"]),
    (["run", WORLD, "--timeout", "0"], 2, ["--timeout", "greater than 0"]),
    (["run", WORLD, "--timeout", "inf"], 2, ["--timeout", "not finite"]),
    (["bench", "robots", "--repeat", "0"], 2, ["--repeat", "1 or more"]),
    (["bench", "robots", "--repeat", "two"], 2, ["--repeat", "not a whole number"]),
    (["monitor", "--world", WORLD, "--period", "0"], 2, ["--period", "greater than 0"]),
    (["replay", "{recording}", "--speed", "-1"], 2, ["--speed", "0 or more"]),
    (["router", "--listen", "tcp/127.0.0.1:99999"], 2, ["--listen", "99999", "0 to 65535"]),
    (
        ["publish", "resource", "--world", WORLD, "--region", "p1", "--resource", "water", "--amount", "nan"],
        2,
        ["--amount", "nan"],
    ),
    (["run", WORLD, "--no-such-flag"], 2, ["mrta run", "--no-such-flag"]),
    # usage: files
    (["world", "check", "{binary}"], 2, ["binary.toml", "not a text file"]),
    (["run", "{binary}"], 2, ["binary.toml", "not a text file"]),
    (["launch", "{binary}"], 2, ["binary.toml", "not a text file"]),
    (["launch", "{empty}", "--world", WORLD], 2, ["empty.toml", "[[process]]"]),
    (["launch", "{localhost}", "--world", WORLD], 2, ["localhost.toml", "router", "'localhost'"]),
    (["launch", "{port_toml}", "--world", WORLD], 2, ["port_toml.toml", "router", "'http'"]),
    (["launch", "{grace}", "--world", WORLD], 2, ["grace.toml", "grace", "nan"]),
    (["replay", "{binary}"], 2, ["binary.toml", "MCAP"]),
    (["router", "--zenoh-config", "/no/such/zenoh.json5"], 2, ["/no/such/zenoh.json5"]),
    (["run", WORLD, "--record", "{folder}"], 2, ["--record", "is a folder"]),
    # environment: no router within the bounded wait, exit 1
    (["replay", "{recording}", "--connect", "{router}", "--connect-timeout", "1"], 1, ["no Zenoh router", "{router}"]),
    (
        [
            "publish",
            "resource",
            "--world",
            WORLD,
            "--region",
            "p1",
            "--resource",
            "water",
            "--amount",
            "2",
            "--connect",
            "{router}",
            "--connect-timeout",
            "1",
        ],
        1,
        ["no Zenoh router", "{router}", "mrta router"],
    ),
    (
        ["monitor", "--world", WORLD, "--connect", "{router}", "--connect-timeout", "1"],
        1,
        ["no Zenoh router", "{router}"],
    ),
    (["launch", "{dead}", "--world", WORLD], 1, ["no Zenoh router", "{router}"]),
    (["router", "--listen", "tls/127.0.0.1:{port}", "--zenoh-config", "{tls}"], 1, ["TLS", "key"]),
]


@pytest.mark.integration
@pytest.mark.parametrize(
    ("args", "code", "words"), CASES, ids=[" ".join(c[0]).replace(WORLD, "WORLD")[:60] for c in CASES]
)
def test_bad_input_gives_its_exit_code_and_one_line(files, args, code, words):
    values = {**files, "port": str(free_port())}
    result = mrta(*[a.format(**values) for a in args])
    line = one_line(result)
    assert result.returncode == code, result.stderr
    assert line.startswith("mrta"), line
    for word in words:
        assert word.format(**values) in line, line


@pytest.mark.integration
def test_router_on_a_busy_port_or_an_address_it_cannot_bind(tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        result = mrta("router", "--listen", f"tcp/127.0.0.1:{port}")
        line = one_line(result)
        assert result.returncode == 1 and str(port) in line and "already in use" in line, line
        launch = tmp_path / "busy.toml"
        launch.write_text(f'[launch]\nrouter = "tcp/127.0.0.1:{port}"\n[[process]]\nid = "m"\nkind = "monitor"\n')
        result = mrta("launch", str(launch), "--world", WORLD)
        line = one_line(result)
        assert result.returncode == 1 and str(port) in line and "in use" in line, line
    # 192.0.2.1 (TEST-NET-1) is on no interface here: binding fails, and nothing is ever sent.
    result = mrta("router", "--listen", "tcp/192.0.2.1:7447")
    line = one_line(result)
    # 1: cannot bind; 2: refused before binding (non-loopback listening needs an opt-in).
    assert result.returncode in (1, 2) and "192.0.2.1" in line, line


def test_a_bad_mrta_connect_is_named():
    args = ["publish", "resource", "--world", WORLD, "--region", "p1", "--resource", "water", "--amount", "1"]
    result = mrta(*args, env={"MRTA_CONNECT": "localhost:7447"})
    line = one_line(result)
    assert result.returncode == 2 and "$MRTA_CONNECT" in line and "localhost:7447" in line, line


def test_version_and_help():
    result = mrta("--version")
    assert result.returncode == 0 and result.stdout.startswith("mrta ") and result.stderr == ""


def test_a_closed_output_pipe_is_quiet():
    proc = subprocess.Popen(
        [*MRTA, "solve", WORLD, "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    assert proc.stdout is not None and proc.stderr is not None
    # Closed before the command has written anything (it is still importing), as `| head -0` does;
    # its output fits a pipe's buffer, so reading a line first could let it finish unharmed.
    proc.stdout.close()
    err = proc.stderr.read()
    proc.wait(timeout=60)
    assert err == "", err
