"""Integrity: every fact on the bus is bound to who may say it (issue 19).

The attacker holds the sensor's credentials (the most exposed device on a site) and puts
only on keys its ACL allows. Over a real loopback router with per-run credentials and the
generated ACL, none of its forgeries may silence a real violation, stop a healthy
process, or make a run report a verification that did not happen; a sender is told when
what it published reached nobody. Then ``mrta deploy init`` gives each host only its own
secrets, and ``deploy rotate`` replaces one host's.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from mrta.runtime import messages as m
from mrta.runtime.bus import config as zconfig
from tests.conftest import CHEMLAB

pytestmark = [pytest.mark.integration]

YEAR_2500 = 16725225600.0


@pytest.fixture(scope="module")
def site():
    from tests.live_site import running_site

    yield from running_site(("sim", "--speedup", "10"))


def _refused(site, process: str, since: int, before: int) -> m.Heartbeat:
    """The next heartbeat of ``process`` that counts more drops than ``before``."""
    return site.heartbeat(process, since, lambda h: h.dropped > before)


def _violation(site, region: str, since: int) -> m.Violation:
    return site.wait(lambda x: isinstance(x, m.Violation) and x.region == region, since, timeout=30)


def test_a_sensor_reading_posing_as_the_simulator_or_from_the_future_cannot_hide_a_real_break(site):
    site.verified(timeout=90)
    sensor, keys = site.client("sensor"), site.keys
    mark = site.mark()
    before = site.heartbeat("monitor", mark).dropped
    # On the sensor's own key (the ACL lets it put nothing else), a payload that says it is
    # the simulator with an epoch no later life reaches, and one stamped in the year 2500.
    posing = m.ResourceReading(
        region="p2", resource="water", amount=5.0, source="sim", epoch=2**62, seq=1, sent=time.time()
    )
    sensor.publish(keys.resource("p2", "sensor"), m.encode(posing))
    future = m.ResourceReading(region="p2", resource="water", amount=5.0, source="sensor", sent=YEAR_2500)
    sensor.publish(keys.resource("p2", "sensor"), m.encode(future))
    _refused(site, "monitor", mark, before + 1)  # both refused, counted
    # A real break afterwards (p2 holds at most 10 L of water) is reported and repaired.
    real = m.stamp(m.ResourceReading(region="p2", resource="water", amount=14.0), "sensor")
    sensor.publish(keys.resource("p2", "sensor"), m.encode(real))
    v = _violation(site, "p2", mark)
    assert v.issue.surpluses == {"water": 4.0}
    site.wait(lambda x: isinstance(x, m.ExecutionProgress) and x.region == "p2" and x.status == "completed", mark)
    site.verified(mark, timeout=60)


def test_a_disturbance_an_hour_ahead_is_refused_and_later_ones_still_apply(site):
    site.verified(timeout=90)
    sensor, keys = site.client("sensor"), site.keys
    mark = site.mark()
    before = site.heartbeat("sim", mark).dropped
    ahead = m.Disturbance(region="p5", resource="reagent", amount=3.0, source="sensor", sent=time.time() + 3600)
    sensor.publish(keys.disturbance("p5", "sensor"), m.encode(ahead))
    _refused(site, "sim", mark, before)
    # The next one, on time, is applied (p5's reagent has no threshold: nothing to repair).
    now = m.stamp(m.Disturbance(region="p5", resource="reagent", amount=7.0), "sensor")
    sensor.publish(keys.disturbance("p5", "sensor"), m.encode(now))
    site.wait(
        lambda x: isinstance(x, m.ResourceReading) and (x.region, x.resource, x.amount) == ("p5", "reagent", 7.0),
        mark,
        timeout=20,
    )
    assert not [x for x in site.after(mark, m.ResourceReading) if (x.region, x.amount) == ("p5", 3.0)]


def test_a_heartbeat_naming_another_process_gets_nobody_killed_or_called_stuck(site):
    site.verified(timeout=90)
    sensor, keys = site.client("sensor"), site.keys
    mark = site.mark()
    allocate = site.heartbeat("allocate", mark)
    infer = site.heartbeat("infer", mark)
    before = site.heartbeat("supervise", mark).dropped
    spoofs = [
        m.Heartbeat(process="allocate", process_kind="allocate", pid=1, status="running"),
        m.Heartbeat(process="infer", process_kind="infer", pid=infer.pid, status="stuck: forged"),
    ]
    # On the sensor's own heartbeat key, at 10 Hz for longer than the health timeout (15 s).
    deadline = time.monotonic() + 17.0
    while time.monotonic() < deadline:
        for hb in spoofs:
            sensor.publish(keys.heartbeat("sensor"), m.encode(m.stamp(hb, "sensor")))
        site._pump(0.1)
    # (This test's own tap hears the forgeries too: the real beats are the ones the processes sign.)
    assert site.heartbeat("allocate", site.mark(), lambda h: h.source == "allocate").pid == allocate.pid
    assert site.heartbeat("infer", site.mark(), lambda h: h.source == "infer").pid == infer.pid
    _refused(site, "supervise", mark, before)  # counted (heartbeat `dropped`), never acted on
    assert not site.after(mark, m.HumanInterventionRequest)
    assert "killing" not in site.out.getvalue()


def test_mrta_publish_waits_for_the_consumer_and_says_why_when_nothing_confirms(site, cli, monkeypatch):
    site.verified(timeout=90)
    folder = Path(site.launcher.credentials.folder)
    base = ["--world", str(CHEMLAB), "--connect", site.launcher.connect, "--region", "p5"]
    monkeypatch.setenv("MRTA_CREDENTIALS", str(folder / "sensor.json5"))
    done = cli("publish", "resource", *base, "--resource", "reagent", "--amount", "9")
    assert done.code == 0 and "(the monitor has it)" in done.out, done.err
    done = cli("publish", "disturbance", *base, "--resource", "reagent", "--amount", "8")
    assert done.code == 0 and "(the executor has it)" in done.out, done.err
    # The read-only `run` identity: the router drops its reading, and publish says so.
    monkeypatch.setenv("MRTA_CREDENTIALS", str(folder / "run.json5"))
    refused = cli("publish", "resource", *base, "--resource", "reagent", "--amount", "9", "--wait", "2")
    assert refused.code == 1 and "never received it" in refused.err and "'run'" in refused.err, refused.err
    # A name that is not the credentials' identity is a usage error.
    monkeypatch.setenv("MRTA_CREDENTIALS", str(folder / "sensor.json5"))
    named = cli("publish", "resource", *base, "--resource", "reagent", "--amount", "9", "--name", "sim")
    assert named.code == 2 and "its own identity" in named.err


def test_mrta_publish_with_no_consumer_or_no_router_exits_1_naming_the_cause(cli, tmp_path):
    from mrta.runtime.bus.zenoh_bus import Router

    endpoint = zconfig.loopback_endpoint()
    base = ["--world", str(CHEMLAB), "--connect", endpoint, "--region", "p1", "--resource", "water", "--amount", "3"]
    with Router([endpoint]):
        lonely = cli("publish", "resource", *base, "--wait", "1.5")
        assert lonely.code == 1 and "no monitor answered" in lonely.err, lonely.err
        quick = cli("publish", "resource", *base, "--no-wait")
        assert quick.code in (0, 1) and "no monitor" not in quick.err
    gone = cli("publish", "disturbance", *base, "--connect-timeout", "1")
    assert gone.code == 1 and "no Zenoh router reachable" in gone.err


def test_the_run_believes_only_its_monitor_and_only_what_the_readings_say(chemlab):
    from mrta.runtime.bus.zenoh_bus import Router, ZenohBus
    from mrta.runtime.keys import Keys
    from mrta.runtime.run import RunWatcher
    from mrta.runtime.security.credentials import Credentials

    endpoint = zconfig.loopback_endpoint()
    import tempfile

    folder = tempfile.mkdtemp(prefix="mrta-integrity-")
    creds = Credentials.create(
        folder, "chemlab", {"monitor": "monitor", "sim": "sim", "sensor": "sensor", "run": "observer"}
    )
    keys = Keys("chemlab")
    with Router([endpoint], config_file=str(creds.router_config)):
        buses = {u: ZenohBus.open([endpoint], timeout=10, config_file=str(creds.file(u))) for u in creds.identities}
        try:
            watcher = RunWatcher(chemlab, buses["run"], ["monitor"])
            claim = m.VerificationState(verified=True, suffix_cycles=2)
            # The sensor cannot put a verdict, not even on its own name.
            for by in ("monitor", "sensor"):
                buses["sensor"].publish(keys.verification(by), m.encode(m.stamp(claim, by)))
            _pump(watcher, 1.5)
            assert watcher.state is None
            # The monitor's "verified" while every reading heard is the broken start: not believed.
            buses["monitor"].publish(keys.verification("monitor"), m.encode(m.stamp(claim, "monitor")))
            _pump(watcher, 1.5)
            assert watcher.claimed and not watcher.verified
            assert any(d.startswith("p1: water 3 (at least 8)") for d in watcher.disagreement()), watcher.disagreement()
            assert "NOT verified" in watcher.summary() and "p1: water 3 (at least 8)" in watcher.summary()
            # Once the simulator's readings meet every threshold, the same verdict stands.
            for region in chemlab.regions:
                for resource, threshold in region.thresholds.items():
                    r = m.ResourceReading(region=region.id, resource=resource, amount=max(threshold, 0.0))
                    buses["sim"].publish(keys.resource(region.id, "sim"), m.encode(m.stamp(r, "sim")))
            buses["monitor"].publish(keys.verification("monitor"), m.encode(m.stamp(claim, "monitor")))
            _pump(watcher, 2.0)
            assert watcher.verified, watcher.disagreement()
        finally:
            for bus in buses.values():
                bus.close()


def _pump(watcher, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        watcher.pump(0.1)


# --- per-host secrets ------------------------------------------------------------------------
def _router_json(path: Path) -> dict:
    text = path.read_text()
    return json.loads(text[text.index("{") :])


def _open_router(host_dir: Path):
    """A host's router from its own router.json5, listening on a free loopback port instead."""
    import zenoh

    config = zenoh.Config.from_file(str(host_dir / "router.json5"))
    endpoint = zconfig.loopback_endpoint()
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    config.insert_json5("connect/endpoints", "[]")
    return zenoh.open(config), endpoint


def _gets_in(endpoint: str, credentials: Path) -> bool:
    from mrta.core.errors import BusError
    from mrta.runtime.bus.zenoh_bus import ZenohBus

    try:
        ZenohBus.open([endpoint], timeout=2, config_file=str(credentials)).close()
    except BusError:
        return False
    return True


def test_deploy_init_gives_each_host_only_its_own_secrets_and_rotate_replaces_one_hosts(tmp_path, cli):
    site = tmp_path / "site"
    made = cli(
        "deploy", "init", str(site), "--hosts", "a=198.18.0.1,b=198.18.0.2,c=198.18.0.3", "--world", str(CHEMLAB)
    )
    assert made.code == 0, made.err
    creds = {h: sorted(p.stem for p in (site / h / "credentials").glob("*.json5")) for h in "abc"}
    assert creds == {
        "a": ["allocate", "infer", "monitor", "run", "supervise"],
        "b": ["run", "sim", "supervise"],
        "c": ["sensor"],
    }
    keys = {h: sorted(p.name for p in (site / h / "tls").glob("*-key.pem")) for h in "abc"}
    assert keys["c"] == ["router-key.pem", "sensor-key.pem"]
    assert "monitor-key.pem" not in keys["b"] + keys["c"]
    users = {h: [line.split(":")[0] for line in (site / h / "passwords.txt").read_text().splitlines()] for h in "abc"}
    assert sorted(users["a"]) == ["allocate", "infer", "monitor", "router-b", "router-c", "run", "supervise"]
    assert sorted(users["b"]) == ["run", "sim", "supervise"] and users["c"] == ["sensor"]
    # One identity on two hosts has a password per host: one host's file opens nothing elsewhere.
    pw = {h: json.loads((site / h / "credentials" / "supervise.json5").read_text()) for h in "ab"}
    assert pw["a"] != pw["b"]
    # The hub's link from host C may carry only what C's sensor may put.
    acl = _router_json(site / "a" / "router.json5")["access_control"]
    via_c = {
        k
        for p in acl["policies"]
        if "router:router-c" in p["subjects"]
        for r in acl["rules"]
        if r["id"] in p["rules"] and r["flows"] == ["ingress"] and "put" in r["messages"]
        for k in r["key_exprs"]
        if "@adv" not in k
    }
    assert via_c == {
        "mrta/chemlab/resource/*/sensor",
        "mrta/chemlab/disturbance/*/sensor",
        "mrta/chemlab/robot/*/failure",
        "mrta/chemlab/heartbeat/sensor",
    }, via_c
    assert not any(r["id"] == "router-link" for r in acl["rules"])

    old_c = site / "old-sensor.json5"
    old_c.write_text((site / "c" / "credentials" / "sensor.json5").read_text())
    old_dictionary_a = (site / "a" / "passwords.txt").read_text()
    old_cert = (site / "c" / "tls" / "sensor.pem").read_text()
    rotated = cli("deploy", "rotate", str(site), "c")
    assert rotated.code == 0 and "c/" in rotated.out and "a/" in rotated.out, rotated.err
    assert (site / "c" / "tls" / "sensor.pem").read_text() != old_cert
    new_a = (site / "a" / "passwords.txt").read_text()
    assert new_a != old_dictionary_a
    assert [ln for ln in new_a.splitlines() if not ln.startswith("router-c:")] == [
        ln for ln in old_dictionary_a.splitlines() if not ln.startswith("router-c:")
    ]
    # Host C's router takes the new sensor password and refuses the old one.
    session, endpoint = _open_router(site / "c")
    try:
        assert _gets_in(endpoint, site / "c" / "credentials" / "sensor.json5")
        assert not _gets_in(endpoint, old_c)
    finally:
        session.close()
    assert cli("deploy", "rotate", str(site), "x").code == 2


def test_the_sensor_api_is_told_what_the_consumer_took_and_what_it_refused(chemlab):
    from mrta.runtime.bus import MemoryBus, MemoryHub
    from mrta.runtime.sensor import NotDelivered, Sensor
    from tests.test_processes import build, running

    hub = MemoryHub()
    with running(build("monitor", chemlab, hub), build("sim", chemlab, hub, speedup=50.0)):
        sensor = Sensor("chemlab", bus=MemoryBus(hub), name="lab-sensor", wait=5)
        sensor.publish("p5", "reagent", 4.0)  # returns once the monitor's receipt shows it
        sensor.disturb("p5", "reagent", 1.0, mode="add")  # and the executor's
        with pytest.raises(NotDelivered, match="refused by the monitor: no gold at p5"):
            sensor.publish("p5", "gold", 1.0)
        with pytest.raises(NotDelivered, match=r"refused by the executor \(sim\): no gold at p5"):
            sensor.disturb("p5", "gold", 1.0)
