"""Secure by default: the key policy and its ACL, credentials, re-verification, loopback-only.

Unit tests first (policy, ACL, trust checks on the in-memory bus, exposure), then a live
chemlab site on a real loopback router with per-run credentials, where forged and spoofed
messages are refused and the run still ends verified.
"""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mrta.core.errors import BusError, InputError
from mrta.runtime import messages as m
from mrta.runtime.bus import MemoryHub
from mrta.runtime.bus import config as zconfig
from mrta.runtime.keys import Keys, matches
from mrta.runtime.security.acl import acl_json5, build_acl
from mrta.runtime.security.policy import KEY_POLICY, key_methods
from mrta.runtime.security.trust import task_refusal
from tests.conftest import CHEMLAB, ROOT
from tests.test_processes import Tap, _task, build, running

UNVERIFIED = "F(p1 & F p6)"  # visits p1 but brings it no water: bypasses the repair
VERIFIED = "F(p6 & F(p7 & F p1))"
MRTA = [sys.executable, "-m", "mrta.runtime"]


# --- the policy and the ACL ----------------------------------------------------------------
def test_every_key_of_the_layout_has_a_policy_and_no_policy_is_stale():
    assert set(key_methods()) == set(KEY_POLICY), "add the new key's writers to runtime/security/policy.py"
    keys = Keys("chemlab")
    for key in keys.every_key():
        assert any(matches(getattr(keys, name)(), key) for name in KEY_POLICY if not KEY_POLICY[name].own) or any(
            matches(getattr(keys, name)(), key) for name in KEY_POLICY if KEY_POLICY[name].own
        ), key


def test_the_policy_gives_each_kind_of_message_its_only_writers():
    put = {name: set(p.put) for name, p in KEY_POLICY.items()}
    assert put["plan"] == {"allocate"} and put["task"] == {"infer"}
    assert put["robot_state"] == put["progress"] == {"sim"}
    assert put["resource"] == {"sim", "sensor"}
    assert put["command"] == put["health"] == {"supervise"}
    assert KEY_POLICY["heartbeat"].own and KEY_POLICY["alive"].own and KEY_POLICY["alive"].token


def _rules_for(acl: dict, user: str) -> list[dict]:
    subjects = {s["id"] for s in acl["subjects"] if user in s.get("usernames", [])}
    names = {r for p in acl["policies"] if subjects & set(p["subjects"]) for r in p["rules"]}
    return [r for r in acl["rules"] if r["id"] in names]


def test_the_acl_lets_each_identity_put_only_its_own_keys():
    acl = build_acl("chemlab", {"allocate": "allocate", "sim": "sim", "run": "observer"})
    assert acl["default_permission"] == "deny"

    def puts(user: str) -> set[str]:
        return {
            k
            for r in _rules_for(acl, user)
            if "put" in r["messages"] and r["flows"] == ["ingress"]
            for k in r["key_exprs"]
            if "@adv" not in k
        }

    assert puts("allocate") == {"mrta/chemlab/plan/*", "mrta/chemlab/task/*/failed", "mrta/chemlab/heartbeat/allocate"}
    assert "mrta/chemlab/plan/*" not in puts("sim") and "mrta/chemlab/heartbeat/allocate" not in puts("sim")
    assert puts("run") == {"mrta/chemlab/heartbeat/run"}


def test_the_acl_loads_in_zenoh_and_deploy_keeps_the_generated_one():
    import zenoh

    from mrta.runtime.cli.deploy import DEFAULT_IDS, parse_ids

    text = acl_json5("chemlab", parse_ids(DEFAULT_IDS))
    zenoh.Config.from_json5(text)
    assert (ROOT / "deploy" / "access-control.json5").read_text() == text, "regenerate: mrta deploy acl --site chemlab"


def test_mrta_deploy_acl_prints_the_acl_and_refuses_an_unknown_role(cli):
    result = cli("deploy", "acl", "--site", "chemlab", "--ids", "monitor,bridge-1=sim")
    assert result.code == 0
    acl = json.loads(result.out.split("\n", 2)[2])["access_control"]
    assert {s["id"] for s in acl["subjects"]} == {"user:monitor", "user:bridge-1"}
    bad = cli("deploy", "acl", "--site", "chemlab", "--ids", "x=wizard")
    assert bad.code == 2 and "unknown role 'wizard'" in bad.err


# --- every config in deploy/ and from deploy init starts a router ----------------------------
def _open_router(config) -> None:
    import zenoh

    port = zconfig.free_port()
    config.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    config.insert_json5("connect/endpoints", "[]")
    config.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(config)
    session.close()


def test_every_zenoh_config_in_deploy_and_from_deploy_init_starts_a_router(tmp_path, cli):
    import zenoh

    configs = sorted((ROOT / "deploy").rglob("*.json5"))
    assert configs
    result = cli(
        "deploy", "init", str(tmp_path / "site"), "--hosts", "a=127.0.0.1,b=127.0.0.1", "--world", str(CHEMLAB)
    )
    assert result.code == 0, result.err
    configs += sorted((tmp_path / "site").glob("*/router.json5"))
    for path in configs:
        config = zenoh.Config.from_file(str(path))
        _open_router(config)
    # Secrets are the owner's only.
    for secret in [*(tmp_path / "site").glob("*/passwords.txt"), *(tmp_path / "site").glob("*/credentials/*.json5")]:
        assert stat.S_IMODE(secret.stat().st_mode) == 0o600, secret
    again = cli("deploy", "init", str(tmp_path / "site"), "--hosts", "a", "--site", "chemlab")
    assert again.code == 2 and "not empty" in again.err


@pytest.mark.integration
def test_mrta_router_with_a_config_that_names_its_own_endpoints(tmp_path):
    port = zconfig.free_port()
    config = tmp_path / "router.json5"
    config.write_text(f'{{ mode: "router", listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }} }}')
    router = subprocess.Popen([*MRTA, "router", "--zenoh-config", str(config)], stdout=subprocess.PIPE, text=True)
    try:
        assert router.stdout is not None
        line = router.stdout.readline().strip()
        assert line == f"router listening on tcp/127.0.0.1:{port}", line
        from mrta.runtime.bus.zenoh_bus import ZenohBus

        ZenohBus.open([f"tcp/127.0.0.1:{port}"], timeout=10).close()
    finally:
        router.terminate()
        try:
            router.wait(timeout=10)
        except subprocess.TimeoutExpired:
            router.kill()
            router.wait()


@pytest.mark.integration
def test_under_the_acl_a_late_subscriber_on_the_whole_site_gets_the_history_like_one_per_kind(tmp_path):
    """A recorder or the Foxglove server subscribes ``mrta/<site>/**`` and must get the cache.

    An advanced subscriber on ``K`` asks ``K/@adv/**`` for history and listens on
    ``K/@adv/pub/**`` for heartbeats; the ACL admits a request only if one of its rules
    includes the request's key expression, and ``mrta/<site>/**/@adv/**`` is included in no
    per-kind ``@adv`` rule, so without its own read rule ``**`` got nothing (per kind did).
    """
    from mrta.runtime.bus.zenoh_bus import Router, ZenohBus
    from mrta.runtime.security.credentials import Credentials

    creds = Credentials.create(tmp_path / "creds", "chemlab", {"allocate": "allocate", "sim": "sim", "run": "observer"})
    endpoint = zconfig.loopback_endpoint()
    keys = Keys("chemlab")
    router = Router([endpoint], config_file=str(creds.router_config))
    buses: list = []
    try:
        allocate, sim = (
            ZenohBus.open([endpoint], timeout=10, config_file=str(creds.file(u))) for u in ("allocate", "sim")
        )
        buses += [allocate, sim]
        allocate.publish(keys.plan("p1"), b"plan")
        sim.publish(keys.progress("p1"), b"progress")
        # Before the observers exist: only the publishers' caches can give them these. The
        # whole-site subscriber has a session of its own (one beside it per kind would lend it
        # their samples), the per-kind ones show the history is there to be had.
        got: dict[str, set[str]] = {"**": set(), "plan": set(), "progress": set()}
        patterns = {"**": f"{keys.prefix}/**", "plan": keys.plan(), "progress": keys.progress()}
        observers = {}
        for name, pattern in patterns.items():
            observers[name] = ZenohBus.open([endpoint], timeout=10, config_file=str(creds.file("run")))
            buses.append(observers[name])
            observers[name].subscribe(pattern, lambda s, name=name: got[name].add(s.key))
        want = {keys.plan("p1"), keys.progress("p1")}
        deadline = time.monotonic() + 15
        while not (got["**"] >= want and got["plan"] and got["progress"]) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert got["plan"] == {keys.plan("p1")} and got["progress"] == {keys.progress("p1")}, got
        assert got["**"] >= want, f"the whole-site subscriber missed the history: {got}"
        # Recovery: the publishers' heartbeats (last sequence number) reach what such a
        # subscriber listens on, so a lost last sample is fetched again.
        beats: list[str] = []
        observers["**"].session.declare_subscriber(
            f"{keys.prefix}/**/@adv/pub/**", lambda s: beats.append(str(s.key_expr))
        )
        deadline = time.monotonic() + 10
        while not beats and time.monotonic() < deadline:
            time.sleep(0.05)
        assert beats and all("/@adv/pub/" in k for k in beats), "no heartbeat reaches a whole-site subscriber"
    finally:
        for bus in buses:
            bus.close()
        router.close()


# --- loopback unless told otherwise -----------------------------------------------------------
def test_listening_beyond_loopback_needs_an_opt_in_and_is_named_in_a_warning(tmp_path, cli, capsys):
    from mrta.runtime.launchfile import load_launch_file
    from mrta.runtime.security.exposure import check_listen, is_local

    assert is_local("tcp/127.0.0.1:7447") and is_local("tcp/[::1]:7447") and is_local("tcp/localhost:1")
    assert not is_local("tcp/0.0.0.0:0") and not is_local("tls/198.18.0.1:7448") and not is_local("tcp/lab:1")
    with pytest.raises(InputError, match=r"tcp/0.0.0.0:7447.*--allow-remote"):
        check_listen(["tcp/127.0.0.1:1", "tcp/0.0.0.0:7447"], False, "the router")
    launch = tmp_path / "site.toml"
    one = '[[process]]\nid = "x"\ncommand = ["true"]\n'  # a launch file starts something
    launch.write_text('[launch]\nrouter = "tcp/0.0.0.0:0"\n' + one)
    with pytest.raises(InputError, match=r"site.toml: \[launch\] router would listen on tcp/0.0.0.0:0"):
        load_launch_file(launch)
    launch.write_text('[launch]\nrouter = "tcp/0.0.0.0:0"\nallow_remote = true\n' + one)
    capsys.readouterr()
    load_launch_file(launch)
    assert "warning: " in (err := capsys.readouterr().err) and "tcp/0.0.0.0:0" in err
    result = cli("router", "--listen", "tcp/0.0.0.0:0")
    assert result.code == 2 and "tcp/0.0.0.0:0" in result.err and "--allow-remote" in result.err


def test_the_allow_remote_warning_names_the_address(capsys):
    from mrta.runtime.security.exposure import check_listen

    check_listen(["tcp/0.0.0.0:7447"], True, "the router")
    assert "warning: the router listens on tcp/0.0.0.0:7447" in capsys.readouterr().err


# --- defence in depth: re-verification --------------------------------------------------------
def test_a_task_is_refused_unless_its_formula_verifies_against_its_own_issue(chemlab):
    assert task_refusal(chemlab, _task(chemlab, "p1", VERIFIED)) is None
    assert "does not verify" in (task_refusal(chemlab, _task(chemlab, "p1", UNVERIFIED)) or "")
    # A task cannot shrink its issue to let a bypassing formula through.
    honest = _task(chemlab, "p1", UNVERIFIED)
    state = chemlab.initial_state()
    shrunk = m.IssueData(region="p1", deficits={"water": 0.0}, readings={"water": 8.0}, thresholds={"water": 8.0})
    forged = m.VerifiedTask(
        id="t-x", violation_id="v", region="p1", formula=UNVERIFIED, issue=shrunk, state=state, required={}
    )
    assert "understates water" in (task_refusal(chemlab, forged) or "")
    assert task_refusal(chemlab, honest) is not None
    ghost = m.VerifiedTask(id="t", violation_id="v", region="p99", formula="F p99", issue=shrunk)
    assert "unknown region" in (task_refusal(chemlab, ghost) or "")


def test_the_allocator_refuses_a_forged_task_and_counts_it(chemlab):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    allocate = build("allocate", chemlab, hub)
    with running(allocate):
        tap.publish(tap.keys.task("forged"), _task(chemlab, "p1", UNVERIFIED, task_id="forged"))
        tap.publish(tap.keys.task("p1"), _task(chemlab, "p1", VERIFIED))
        tap.wait(lambda x: isinstance(x, m.AllocationPlan) and x.task_id == "t1")
        tap.drain(0.3)
        assert [p.task_id for p in tap.of(m.AllocationPlan)] == ["t1"]
        assert allocate.decoder.dropped["refused"] == 1


def test_the_executor_runs_only_plans_of_tasks_it_verified(chemlab, monkeypatch):
    from mrta.runtime.processes import sim as sim_module

    monkeypatch.setattr(sim_module, "PLAN_WAIT", 0.3)
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    sim = build("sim", chemlab, hub, speedup=400.0)
    good = _task(chemlab, "p1", VERIFIED)

    def plan(task_id: str, formula: str) -> m.AllocationPlan:
        return m.AllocationPlan(
            task_id=task_id,
            region="p1",
            formula=formula,
            visits=["p6", "p7", "p1"],
            robots=["r7"],
            issue=good.issue,
            task_visits=["p6", "p7", "p1"],
        )

    with running(sim):
        tap.publish(tap.keys.plan("nobody"), plan("nobody", VERIFIED))  # no such task, ever
        tap.publish(tap.keys.task("bad"), _task(chemlab, "p1", UNVERIFIED, task_id="bad"))
        tap.publish(tap.keys.plan("bad"), plan("bad", UNVERIFIED))
        tap.publish(tap.keys.task("t1"), good)
        tap.publish(tap.keys.plan("t1"), plan("t1", "F p1"))  # not the task's formula
        tap.publish(tap.keys.plan("t1"), plan("t1", VERIFIED))
        tap.wait(lambda x: isinstance(x, m.ExecutionProgress) and x.task_id == "t1" and x.status == "completed")
        deadline = time.monotonic() + 10
        while sim.decoder.dropped["refused"] < 4 and time.monotonic() < deadline:
            time.sleep(0.05)
        tap.drain(0.2)
        assert {p.task_id for p in tap.of(m.ExecutionProgress)} == {"t1"}
        assert sim.decoder.dropped["refused"] == 4  # the bad task, its plan, the wrong formula, the orphan


# --- a live site with per-run credentials -----------------------------------------------------
@pytest.fixture(scope="module")
def site():
    from tests.live_site import running_site

    yield from running_site(("sim", "--speedup", "10"))


def _nothing_of(site, since: int, pred, seconds: float = 1.5) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        site._pump(0.1)
        assert not [x for x in site.seen[since:] if pred(x)], "a refused message got through"


@pytest.mark.integration
@pytest.mark.slow
def test_a_client_without_credentials_or_with_a_wrong_password_is_refused(site, tmp_path):
    from mrta.runtime.bus.zenoh_bus import ZenohBus

    with pytest.raises(BusError, match="no Zenoh router reachable"):
        ZenohBus.open([site.launcher.connect], timeout=2)
    wrong = tmp_path / "wrong.json5"
    wrong.write_text('{transport: {auth: {usrpwd: {user: "allocate", password: "guess"}}}}')
    with pytest.raises(BusError, match="no Zenoh router reachable"):
        ZenohBus.open([site.launcher.connect], timeout=2, config_file=str(wrong))
    folder = Path(site.launcher.credentials.folder)
    for secret in folder.iterdir():
        assert stat.S_IMODE(secret.stat().st_mode) == 0o600
    # Passwords never on a command line: the children got paths.
    for child in site.launcher.group.children.values():
        assert not any(p in " ".join(child.argv) for p in _passwords(folder)), child.argv


def _passwords(folder: Path) -> list[str]:
    return [line.split(":", 1)[1] for line in (folder / "passwords.txt").read_text().splitlines()]


@pytest.mark.integration
@pytest.mark.slow
def test_forged_and_spoofed_messages_are_refused_and_the_run_still_ends_verified(site):
    site.verified(timeout=60)
    mark = site.mark()
    keys = site.keys
    issue = _task_on_site(site)
    # 1. The router drops what an identity may not put: a plan from a sensor, a task from the
    #    simulator, the allocator's heartbeat from the monitor, a command from a sensor.
    sensor, sim, monitor = site.client("sensor"), site.client("sim"), site.client("monitor")
    forged_plan = m.AllocationPlan(task_id="forged-1", region="p1", visits=["p1"], robots=["r1"], issue=issue.issue)
    sensor.publish(keys.plan("forged-1"), m.encode(m.stamp(forged_plan, "allocate")))
    sim.publish(keys.task("forged-2"), m.encode(m.stamp(_forged(issue, "forged-2"), "infer")))
    spoof = m.Heartbeat(process="allocate", process_kind="allocate", pid=1, uptime=1.0, status="running")
    monitor.publish(keys.heartbeat("allocate"), m.encode(m.stamp(spoof, "allocate")))
    sensor.publish(
        keys.command("fleet"), m.encode(m.stamp(m.SupervisorCommand(action="standby", target="fleet"), "supervise"))
    )
    _nothing_of(
        site,
        mark,
        lambda x: (
            (isinstance(x, m.AllocationPlan) and x.task_id == "forged-1")
            or (isinstance(x, m.VerifiedTask) and x.id == "forged-2")
            or (isinstance(x, m.Heartbeat) and x.pid == 1)
            or isinstance(x, m.SupervisorCommand)
        ),
    )
    # 2. With a leaked credential the message gets through the router, and the process that
    #    would act on it refuses it: the allocator re-verifies, the simulator wants a verified task.
    before = {p: site.heartbeat(p, mark).dropped for p in ("allocate", "sim")}
    site.client("infer").publish(keys.task("forged-3"), m.encode(m.stamp(_forged(issue, "forged-3"), "infer")))
    orphan = m.AllocationPlan(
        task_id="forged-4", region="p1", formula="F p1", visits=["p1"], robots=["r1"], issue=issue.issue
    )
    site.client("allocate").publish(keys.plan("forged-4"), m.encode(m.stamp(orphan, "allocate")))
    site.heartbeat("allocate", mark, lambda h: h.dropped > before["allocate"])
    site.heartbeat("sim", mark, lambda h: h.dropped > before["sim"])  # the plan waited for its task, in vain
    late = site.mark()
    _nothing_of(
        site,
        mark,
        lambda x: (
            (isinstance(x, m.AllocationPlan) and x.task_id == "forged-3")
            or (isinstance(x, m.ExecutionProgress) and x.task_id in {"forged-1", "forged-3", "forged-4"})
        ),
        seconds=1.0,
    )
    # 3. And the same run still works: a real disturbance is repaired and the site verifies.
    site.publish(keys.disturbance("p5", "sensor"), m.Disturbance(region="p5", resource="instruments", amount=2.0))
    site.wait(lambda x: isinstance(x, m.ExecutionProgress) and x.status == "completed" and x.region == "p5", late)
    site.verified(late)


def _task_on_site(site) -> m.VerifiedTask:
    return next(x for x in site.seen if isinstance(x, m.VerifiedTask) and x.region == "p1")


def _forged(real: m.VerifiedTask, task_id: str) -> m.VerifiedTask:
    """The issue's own task with a formula that was never verified (it bypasses the water delivery)."""
    import msgspec

    return msgspec.structs.replace(real, id=task_id, violation_id=f"v-{task_id}", formula=UNVERIFIED)


def test_the_launcher_gives_each_child_the_path_of_its_own_credentials_file(tmp_path):
    # The launcher hands MRTA_CREDENTIALS (a path) to each child, by its id.
    from mrta.runtime.launcher import ProcessGroup
    from mrta.runtime.launchfile import ProcessSpec

    group = ProcessGroup()
    group.credentials_dir = str(tmp_path)
    child = group.add(ProcessSpec(id="sim", kind="sim"), ["true"])
    assert child.env["MRTA_CREDENTIALS"] == str(tmp_path / "sim.json5")
    assert child.env["MRTA_CREDENTIALS_DIR"] == str(tmp_path)


@pytest.mark.integration
def test_over_mutual_tls_only_certificates_of_the_site_ca_get_in(tmp_path, cli, monkeypatch):
    import zenoh

    from mrta.runtime.bus.zenoh_bus import ZenohBus
    from mrta.runtime.security.certs import Authority, write_cert, write_key

    assert cli("deploy", "init", str(tmp_path / "site"), "--hosts", "a=127.0.0.1", "--site", "chemlab").code == 0
    host = tmp_path / "site" / "a"
    config = zenoh.Config.from_file(str(host / "router.json5"))
    tls = f"tls/127.0.0.1:{zconfig.free_port()}"
    config.insert_json5("listen/endpoints", json.dumps([tls]))
    router = zenoh.open(config)
    try:
        creds = str(host / "credentials" / "sensor.json5")

        def client(name: str, certs: Path) -> Path:
            path = tmp_path / f"{name}.json5"
            tls_conf = {
                "root_ca_certificate": str(host / "tls" / "ca.pem"),
                "connect_certificate": str(certs / "sensor.pem"),
                "connect_private_key": str(certs / "sensor-key.pem"),
                "enable_mtls": True,
            }
            path.write_text(json.dumps({"transport": {"link": {"tls": tls_conf}}}))
            return path

        rogue_ca = Authority.create("not the site CA")
        key, cert = rogue_ca.issue("sensor", ["127.0.0.1"])
        write_cert(tmp_path / "rogue" / "sensor.pem", cert)
        write_key(tmp_path / "rogue" / "sensor-key.pem", key)
        monkeypatch.setenv("MRTA_CREDENTIALS", creds)
        ZenohBus.open([tls], timeout=10, config_file=str(client("good", host / "tls"))).close()
        with pytest.raises(BusError):
            ZenohBus.open([tls], timeout=2, config_file=str(client("rogue", tmp_path / "rogue")))
        # The site's certificate without the identity's password is refused too.
        monkeypatch.delenv("MRTA_CREDENTIALS")
        with pytest.raises(BusError):
            ZenohBus.open([tls], timeout=2, config_file=str(client("good", host / "tls")))
    finally:
        router.close()


def test_a_plan_whose_task_was_published_before_the_executor_started_is_run_once_the_bus_answers(chemlab):
    # After a restart the task's publication is past: the executor asks the task queryables.
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    good = _task(chemlab, "p1", VERIFIED)
    tap.bus.queryable(tap.keys.task(), lambda _sel: [(tap.keys.task("t1"), m.encode(m.stamp(good, "infer")))])
    plan = m.AllocationPlan(
        task_id="t1",
        region="p1",
        formula=VERIFIED,
        visits=["p6", "p7", "p1"],
        robots=["r7"],
        issue=good.issue,
        task_visits=["p6", "p7", "p1"],
    )
    sim = build("sim", chemlab, hub, speedup=400.0)
    with running(sim):
        sim._verified.clear()  # as if it had not found the task at start
        tap.publish(tap.keys.plan("t1"), plan)
        tap.wait(lambda x: isinstance(x, m.ExecutionProgress) and x.task_id == "t1" and x.status == "completed")
    assert sim.decoder.dropped["refused"] == 0


@pytest.mark.integration
def test_a_run_says_where_its_credentials_are_and_mrta_publish_gets_in_with_them(site):
    out = site.out.getvalue()
    folder = site.launcher.credentials.folder
    assert f"[launch] credentials in {folder}" in out
    mark = site.mark()
    done = subprocess.run(
        [*MRTA, "publish", "disturbance", "--world", str(CHEMLAB), "--connect", site.launcher.connect]
        + ["--region", "p5", "--resource", "instruments", "--amount", "4"],
        env={**os.environ, "MRTA_CREDENTIALS": str(folder / "sensor.json5")},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr[-1000:]
    site.wait(lambda x: isinstance(x, m.Disturbance) and x.region == "p5", mark)


@pytest.mark.integration
def test_a_liveliness_token_only_under_the_identitys_own_id(site):
    import queue as queue_module

    seen: queue_module.Queue = queue_module.Queue()
    handle = site.bus.subscribe_liveliness(site.keys.alive(), lambda k, up: seen.put((k, up)), history=True)
    sensor = site.client("sensor")
    spoof = sensor.declare_token(site.keys.alive("ghost-allocate"))
    own = sensor.declare_token(site.keys.alive("sensor"))
    try:
        names: set[str] = set()
        deadline = time.monotonic() + 5
        while "sensor" not in names and time.monotonic() < deadline:
            try:
                key, up = seen.get(timeout=0.2)
            except queue_module.Empty:
                continue
            if up:
                names.add(site.keys.last_chunk(key))
        time.sleep(0.5)
        while not seen.empty():
            names.add(site.keys.last_chunk(seen.get()[0]))
        assert "sensor" in names and "ghost-allocate" not in names, names
    finally:
        spoof.undeclare()
        own.undeclare()
        handle.undeclare()
