"""Three hosts in Linux network namespaces, each with its own router, routers linked over mutual TLS.

The test runs deploy/README.md's steps exactly as written, each on its host: host A
(198.18.0.1) runs monitor, inference and allocation, host B (198.18.0.2) the simulator,
host C (198.18.0.3) a sensor. The namespaces hang off one bridge in a fourth namespace and
have no route beyond 198.18.0.0/24, so no packet can leave them; they are removed by the
fixture's finalizer whatever happens. Needs root and the ``ip`` binary (iproute2).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from mrta.runtime.bus.config import LEASE_MS
from tests.conftest import ROOT

pytestmark = [pytest.mark.integration, pytest.mark.slow]

README = ROOT / "deploy" / "README.md"
ADDRESSES = {"a": "198.18.0.1", "b": "198.18.0.2", "c": "198.18.0.3"}


def _why_not() -> str | None:
    if sys.platform != "linux":
        return "network namespaces need Linux"
    if os.geteuid() != 0:
        return "network namespaces need root (CI runs as root)"
    if shutil.which("ip") is None:
        return "no `ip` binary (apt-get install iproute2)"
    probe = f"mrta-probe-{os.getpid()}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"cannot create a network namespace here: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def readme_steps() -> list[tuple[str, str]]:
    """(host, command) for each line of the README's steps block."""
    text = README.read_text(encoding="utf-8")
    block = text.split("<!-- steps", 1)[1].split("```sh", 1)[1].split("```", 1)[0]
    steps, host = [], None
    for line in block.strip().splitlines():
        marker = re.match(r"#\s*\[(\w+)\]", line)
        if marker:
            host = marker.group(1)
        elif line.strip() and not line.startswith("#"):
            assert host is not None, f"README step without a host: {line}"
            steps.append((host, line.strip()))
    return steps


class Hosts:
    """Namespaces ``a``, ``b``, ``c`` on a bridge; ``run``/``spawn`` execute shell lines in them."""

    def __init__(self, env: dict[str, str]) -> None:
        self.tag = f"{os.getpid() % 100000}"
        self.ns = {h: f"mrta-{h}-{self.tag}" for h in ADDRESSES}
        self.switch = f"mrta-sw-{self.tag}"
        self.env = env
        self.procs: list[subprocess.Popen[str]] = []

    def ip(self, *args: str) -> None:
        subprocess.run(["ip", *args], check=True, capture_output=True, text=True)

    def up(self) -> None:
        self.ip("netns", "add", self.switch)
        self.ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
        self.ip("-n", self.switch, "link", "set", "br0", "up")
        for host, address in ADDRESSES.items():
            ns = self.ns[host]
            self.ip("netns", "add", ns)
            self.ip("-n", ns, "link", "set", "lo", "up")
            self.ip("-n", ns, "link", "add", "eth0", "type", "veth", "peer", "name", f"p-{host}", "netns", self.switch)
            self.ip("-n", ns, "addr", "add", f"{address}/24", "dev", "eth0")
            self.ip("-n", ns, "link", "set", "eth0", "up")
            self.ip("-n", self.switch, "link", "set", f"p-{host}", "master", "br0")
            self.ip("-n", self.switch, "link", "set", f"p-{host}", "up")

    def link(self, host: str, state: str) -> None:
        self.ip("-n", self.ns[host], "link", "set", "eth0", state)

    def _argv(self, host: str, command: str) -> list[str]:
        if host == "ca":
            return ["bash", "-c", command]
        return ["ip", "netns", "exec", self.ns[host], "bash", "-c", command]

    def run(self, host: str, command: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            self._argv(host, command), env=self.env, cwd=ROOT, capture_output=True, text=True, timeout=timeout
        )

    def spawn(self, host: str, command: str) -> subprocess.Popen[str]:
        proc = subprocess.Popen(
            self._argv(host, command),
            env=self.env,
            cwd=ROOT,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        self.procs.append(proc)
        return proc

    def down(self) -> None:
        for proc in reversed(self.procs):
            if proc.poll() is None:
                os.killpg(proc.pid, 2)
        deadline = time.monotonic() + 10
        for proc in reversed(self.procs):
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, 9)
                proc.wait()
        for ns in [*self.ns.values(), self.switch]:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


OBSERVER = textwrap.dedent("""
    # Follows the site from host A as the read-only `run` identity; prints one JSON line per message.
    import json, sys, threading, time
    from mrta.runtime import messages as m
    from mrta.runtime.bus.zenoh_bus import ZenohBus
    # Each row says when it arrived ("t", wall time); tokens coming and going are rows too.
    bus = ZenohBus.open(["tcp/127.0.0.1:7447"], timeout=30)
    decoder = m.Decoder()
    lock = threading.Lock()  # callbacks come on several Zenoh threads: one whole line at a time
    def emit(row):
        with lock:
            sys.stdout.write(json.dumps(row) + "\\n")
            sys.stdout.flush()
    def on(sample):
        msg = decoder.decode(sample.payload, sample.key)
        if msg is not None:
            row = {"key": sample.key, "type": type(msg).__name__, "source": getattr(msg, "source", "")}
            for field in ("id", "task_id", "status", "verified", "process"):
                if hasattr(msg, field):
                    row[field] = getattr(msg, field)
            row["t"] = time.time()
            emit(row)
    def on_token(key, alive):
        emit({"type": "token", "key": key, "alive": alive, "t": time.time()})
    # One subscription per kind of key, as the processes subscribe (a single mrta/chemlab/**
    # subscription was seen to miss what host B published while its link was cut).
    from mrta.runtime.keys import Keys
    from mrta.runtime.security.policy import KEY_POLICY
    keys = Keys("chemlab")
    for name, policy in KEY_POLICY.items():
        if not policy.token:
            bus.subscribe(getattr(keys, name)(), on)
    bus.subscribe_liveliness("mrta/chemlab/alive/*", on_token)
    emit({"type": "ready"})
    try:
        time.sleep(float(sys.argv[1]))
    finally:
        bus.close()
""")


@pytest.fixture
def hosts(tmp_path):
    why = _why_not()
    if why and os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        pytest.fail(f"{why}: CI must run the multi-host test (.ci/run installs iproute2 as root)")
    if why:
        pytest.skip(why)
    venv_bin = str(Path(sys.executable).parent)
    env = {
        "PATH": f"{venv_bin}:{os.environ.get('PATH', '/usr/bin:/bin')}",
        "HOME": str(tmp_path),
        "MRTA_DIR": str(tmp_path / "site"),
        "PYTHONUNBUFFERED": "1",
    }
    h = Hosts(env)
    try:
        h.up()
        yield h
    finally:
        h.down()


def _read_rows(proc: subprocess.Popen[str], rows: list[dict], log: list[str]) -> None:
    assert proc.stdout is not None
    for line in proc.stdout:
        row = None
        if line.startswith("{"):
            with contextlib.suppress(ValueError):  # not a row after all: kept in the log, and reading goes on
                row = json.loads(line)
        if row is None:
            log.append(line)
        else:
            rows.append(row)


def test_three_hosts_follow_the_readme_and_end_verified_with_the_router_link_cut(hosts, tmp_path):
    import threading

    steps = readme_steps()
    assert steps[0][0] == "ca" and {h for h, _ in steps} == {"ca", "a", "b", "c"}
    observer_script = tmp_path / "observer.py"
    observer_script.write_text(OBSERVER)
    rows: list[dict] = []
    log: list[str] = []
    run_proc = None
    observer = None
    for host, command in steps:
        if command.endswith("&"):
            proc = hosts.spawn(host, command[:-1].strip())
            if " router " in f" {command}":
                # The router says where it listens once it is up; the next step may link to it.
                assert proc.stdout is not None
                said = [proc.stdout.readline() for _ in range(2)]
                assert "warning: the router listens on tls/" in said[0], said  # --allow-remote names it
                assert "router listening on" in said[1], said
                threading.Thread(target=proc.stdout.read, daemon=True).start()
                if host == "a" and observer is None:
                    observer = hosts.spawn(
                        "a", f"MRTA_CREDENTIALS=$MRTA_DIR/a/credentials/run.json5 python {observer_script} 120"
                    )
                    threading.Thread(target=_read_rows, args=(observer, rows, log), daemon=True).start()
            elif "--until-verified" in command:
                run_proc = proc
            else:
                threading.Thread(target=proc.stdout.read, daemon=True).start()  # type: ignore[union-attr]
        else:
            done = hosts.run(host, command)
            assert done.returncode == 0, f"[{host}] {command}\n{done.stdout}\n{done.stderr}"
    assert run_proc is not None and observer is not None

    # Cut host B (the simulator) off the other routers once the first plan is out, for longer
    # than the session lease: the routers' link is then closed, not merely quiet for a while.
    deadline = time.monotonic() + 60
    while not any(r["type"] == "AllocationPlan" for r in rows) and time.monotonic() < deadline:
        time.sleep(0.05)
    if not any(r["type"] == "AllocationPlan" for r in rows):
        run_proc.kill()
        raise AssertionError(
            f"no plan seen on host A: {rows[-5:]}\n{''.join(log)[-2000:]}\n{run_proc.stdout.read()[-3000:]}"
        )
    cut = LEASE_MS / 1000 + 3.0
    cut_at = time.time()
    hosts.link("b", "down")
    time.sleep(cut)
    back_at = time.time()
    hosts.link("b", "up")

    out, _ = run_proc.communicate(timeout=120)
    assert run_proc.returncode == 0, out[-4000:]
    assert "environment LTL verified" in out

    # The link dropped: host A's router withdrew the simulator's liveliness token during the
    # cut (its session to B timed out), and it came back once B was linked again ...
    sim_token = [r for r in rows if r["type"] == "token" and r["key"] == "mrta/chemlab/alive/sim"]
    gone = [r["t"] for r in sim_token if not r["alive"] and cut_at <= r["t"] <= back_at + 1.0]
    assert gone, f"host A never lost the simulator's token in a {cut:g} s cut: {sim_token}"
    assert any(r["alive"] and r["t"] > gone[0] for r in sim_token), (
        f"the simulator's token never came back: {sim_token}"
    )
    # ... and nothing the simulator sent while cut off reached host A before the link was back.
    heard = [r for r in rows if r.get("source") == "sim" and "t" in r]
    assert not [r for r in heard if cut_at + 0.5 < r["t"] < back_at], "host A heard host B through a cut link"
    assert [r for r in heard if r["t"] > back_at], "host A never heard the simulator after the cut"

    # Seen on host A: the sensor's disturbance from C, progress from B; nothing lost or done twice.
    assert any(r["type"] == "Disturbance" for r in rows)
    # (A completion may be heard more than once: a copy from a publisher's cache is the same
    # message, not a second repair; one task per region is what "done once" means here.)
    tasks = {r["id"] for r in rows if r["type"] == "VerifiedTask"}
    done = {r["task_id"] for r in rows if r["type"] == "ExecutionProgress" and r["status"] == "completed"}
    assert tasks and done == tasks, (tasks, done, out[-4000:])
    regions = [t.split("-", 1)[0] for t in tasks]
    assert len(regions) == len(set(regions)), f"a region repaired twice: {sorted(tasks)}"

    # Refused: a client on host C without credentials, and one whose certificate our CA did not sign.
    site = Path(hosts.env["MRTA_DIR"])
    refused = hosts.run(
        "c",
        "python -c \"from mrta.runtime.bus.zenoh_bus import ZenohBus; ZenohBus.open(['tcp/127.0.0.1:7447'], timeout=3)\"",
    )
    assert refused.returncode != 0 and "no Zenoh router reachable" in refused.stderr, refused.stderr[-500:]
    # Host A's router holds only its own identities' passwords (per-host secrets), so the TLS checks
    # use host A's `run` identity: its password is right, only the certificate differs.
    rogue = _rogue_client_config(tmp_path, site)
    refused = hosts.run(
        "a",
        f'MRTA_CREDENTIALS=$MRTA_DIR/a/credentials/run.json5 python -c "from mrta.runtime.bus.zenoh_bus import '
        f"ZenohBus; ZenohBus.open(['tls/198.18.0.1:7448'], timeout=3, config_file='{rogue}')\"",
    )
    assert refused.returncode != 0 and "no Zenoh router reachable" in refused.stderr, refused.stderr[-500:]
    # ... while the same client with a certificate of the site's CA gets in.
    good = _client_config(tmp_path / "good.json5", site / "a" / "tls", "run")
    admitted = hosts.run(
        "a",
        f'MRTA_CREDENTIALS=$MRTA_DIR/a/credentials/run.json5 python -c "from mrta.runtime.bus.zenoh_bus import '
        f"ZenohBus; ZenohBus.open(['tls/198.18.0.1:7448'], timeout=10, config_file='{good}').close()\"",
    )
    assert admitted.returncode == 0, admitted.stderr[-1000:]


def _client_config(path: Path, tls: Path, name: str, ca: Path | None = None) -> Path:
    path.write_text(
        json.dumps(
            {
                "transport": {
                    "link": {
                        "tls": {
                            "root_ca_certificate": str(ca or tls / "ca.pem"),
                            "connect_certificate": str(tls / f"{name}.pem"),
                            "connect_private_key": str(tls / f"{name}-key.pem"),
                            "enable_mtls": True,
                        }
                    }
                }
            }
        )
    )
    return path


def _rogue_client_config(tmp_path: Path, site: Path) -> Path:
    """A client certificate from another CA (it trusts our CA, so only its own certificate is wrong)."""
    from mrta.runtime.security.certs import Authority, write_cert, write_key

    rogue = Authority.create("not the site CA")
    key, cert = rogue.issue("run", ["198.18.0.1"])
    tls = tmp_path / "rogue"
    write_cert(tls / "run.pem", cert)
    write_key(tls / "run-key.pem", key)
    return _client_config(tmp_path / "rogue.json5", tls, "run", ca=site / "a" / "tls" / "ca.pem")


FORGER = textwrap.dedent("""
    # Host C, compromised: its sensor's credentials (through C's router) and C's router's own
    # identity (straight to the hub) put "verified" wherever they can, for argv[2] seconds.
    import json, sys, time
    from mrta.runtime import messages as m
    from mrta.runtime.bus.zenoh_bus import ZenohBus
    sensor = ZenohBus.open(["tcp/127.0.0.1:7447"], timeout=20, config_file=sys.argv[1] + "/credentials/sensor.json5")
    print("sensor connected", flush=True)
    router = ZenohBus.open(["tls/198.18.0.1:7448"], timeout=20, config_file=sys.argv[3])
    print("router-c connected", flush=True)
    claim = m.VerificationState(verified=True, suffix_cycles=2, evaluations=1)
    deadline = time.monotonic() + float(sys.argv[2])
    while time.monotonic() < deadline:
        for bus in (sensor, router):
            for key in ("mrta/chemlab/verification/monitor", "mrta/chemlab/verification/sensor",
                        "mrta/chemlab/verification/router-c", "mrta/chemlab/verification"):
                bus.publish(key, m.encode(m.stamp(claim, "monitor")))
        time.sleep(0.2)
    sensor.close()
    router.close()
""")


def _router_c_client(tmp_path: Path, site: Path) -> Path:
    """A client config as host C's router: its user, password and certificate (all on host C)."""
    text = (site / "c" / "router.json5").read_text()
    usrpwd = json.loads(text[text.index("{") :])["transport"]["auth"]["usrpwd"]
    path = _client_config(tmp_path / "router-c.json5", site / "c" / "tls", "router")
    config = json.loads(path.read_text())
    config["transport"]["auth"] = {"usrpwd": {"user": usrpwd["user"], "password": usrpwd["password"]}}
    path.write_text(json.dumps(config))
    return path


def test_a_verification_forged_on_the_sensor_host_is_ignored_by_the_run_on_host_a(hosts, tmp_path):
    """No simulator runs, so nothing is repaired: host C's "verified" must not end the run as verified."""
    import threading

    site = Path(hosts.env["MRTA_DIR"])
    done = hosts.run(
        "ca", f"mrta deploy init {site} --hosts a=198.18.0.1,b=198.18.0.2,c=198.18.0.3 --world examples/chemlab"
    )
    assert done.returncode == 0, done.stderr
    for host in ("a", "c"):
        router = hosts.spawn(host, f"mrta router --zenoh-config {site / host / 'router.json5'} --allow-remote")
        assert router.stdout is not None
        said = [router.stdout.readline() for _ in range(2)]
        assert "router listening on" in said[1], said
        threading.Thread(target=router.stdout.read, daemon=True).start()
    run = hosts.spawn(
        "a",
        f"MRTA_CREDENTIALS_DIR={site / 'a' / 'credentials'} mrta run {site / 'a' / 'world'} "
        f"--launch {site / 'a' / 'site.toml'} --until-verified --timeout 30",
    )
    forger_script = tmp_path / "forger.py"
    forger_script.write_text(FORGER)
    forger = hosts.run("c", f"python {forger_script} {site / 'c'} 20 {_router_c_client(tmp_path, site)}", timeout=90)
    # Both got in: what they put reached host A's router, whose ACL and the run had to say no.
    assert "sensor connected" in forger.stdout and "router-c connected" in forger.stdout, forger.stderr[-2000:]
    out, _ = run.communicate(timeout=90)
    assert run.returncode == 1, out[-4000:]
    assert "environment LTL verified" not in out and "NOT verified" in out, out[-4000:]
