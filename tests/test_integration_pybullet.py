"""The PyBullet engine and the recorder in a real site: loopback Zenoh router, one OS process each.

``mrta run --engine pybullet --record`` runs once for the module (it costs seconds); the
failure test runs its own site through the launcher. Every fixture stops what it started
in ``finally``: children, router, and the test's own sessions.
"""

from __future__ import annotations

import itertools
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mrta.runtime import messages as m
from mrta.runtime.bus.config import loopback_endpoint
from mrta.runtime.keys import Keys
from tests.conftest import CHEMLAB, ROOT
from tests.live_site import Site, repair_problems, running_site

pytestmark = [pytest.mark.integration, pytest.mark.slow]

MRTA = [sys.executable, "-m", "mrta.runtime"]
TOL = 1e-6  # amounts are compared within this (the product's own tolerance is 1e-9)


def _final_readings(summary: str) -> dict[tuple[str, str], float]:
    """(region, resource) -> amount from the ``final readings:`` lines of a run summary."""
    tail = summary.split("final readings:", 1)[1]
    out = {}
    for line in tail.splitlines()[1:]:
        found = re.match(r"\s+(p\d+)\s+.*?((?:\w+=[-\d.]+(?:, )?)+)$", line)
        if not found:
            break
        for cell in found.group(2).split(", "):
            resource, amount = cell.split("=")
            out[(found.group(1), resource)] = float(amount)
    return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    folder = tmp_path_factory.mktemp("run")
    path = folder / "run.mcap"
    proc = subprocess.run(
        [*MRTA, "run", str(ROOT / "examples" / "chemlab"), "--until-verified", "--timeout", "60"]
        + ["--engine", "pybullet", "--record", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    return proc, path


def test_chemlab_with_the_pybullet_engine_ends_verified(recorded):
    proc, _ = recorded
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    summary = proc.stdout.split("[run] summary", 1)[1]
    assert "environment LTL verified for 2 suffix cycles" in summary
    assert "engine pybullet" in proc.stdout
    final = _final_readings(summary)
    assert final[("p1", "water")] >= 8 - TOL and final[("p2", "water")] <= 10 + TOL
    assert final[("p5", "instruments")] >= 4 - TOL


def test_the_recording_of_a_live_run_is_drawn_by_mrta_report(recorded, tmp_path):
    proc, path = recorded
    assert proc.returncode == 0 and path.stat().st_size > 0
    assert re.search(r"\[run\] recorded \d+ messages", proc.stdout)
    report = subprocess.run(
        [*MRTA, "report", str(path), "--out", str(tmp_path / "report")], capture_output=True, text=True, timeout=120
    )
    assert report.returncode == 0, report.stderr[-2000:]
    names = {Path(line).name for line in report.stdout.split()}
    assert {"levels.png", "gantt.png", "floorplan.png", "verification.png", "index.html"} <= names
    page = (tmp_path / "report" / "index.html").read_text()
    for region in ("p1", "p2", "p3", "p4", "p5"):
        assert f"<td>{region}-" in page  # every repair is in the task table (ids start with the region)

    from mrta.runtime.recording.recorder import run_log_from_recording

    log = run_log_from_recording(path)
    assert log.verification is not None and log.verification["satisfied"] is True
    assert {n["stage"] for n in log.verification["path"]} >= {"pre", "suf1", "suf2"}
    # Every region's repair finished. A task may end incomplete (a robot taken for lost on a
    # loaded machine, a supplier short): then a later task of its region finished it.
    finished = {t.region for t in log.tasks if t.status == "finished"}
    assert finished == {"p1", "p2", "p3", "p4", "p5"}, [(t.id, t.status) for t in log.tasks]
    for t in log.tasks:
        if t.status != "finished":
            later = [u for u in log.tasks if u.region == t.region and u.status == "finished" and u.started >= t.started]
            assert later, (t, [line for line in proc.stdout.splitlines() if t.id in line])
    assert len(log.robots) == 7
    assert any(len(track) > 3 for track in log.tracks.values())  # robots were followed as they moved
    # The floor plan draws the real paths: joined up, the recorded positions cross no wall.
    from mrta.core.loader import load_world
    from mrta.runtime.pybullet_sim.floor import obstacles_of, segment_hits_box

    walls = obstacles_of(load_world(CHEMLAB))
    crossing = [
        (robot, a, b)
        for robot, track in log.tracks.items()
        for a, b in itertools.pairwise(track)
        if any(segment_hits_box(a[1:], b[1:], wall) for wall in walls)
    ]
    assert not crossing


def test_replaying_the_recording_reproduces_the_final_readings(recorded, tmp_path):
    from mrta.runtime.bus.zenoh_bus import ZenohBus

    proc, path = recorded
    assert proc.returncode == 0
    final = _final_readings(proc.stdout.split("[run] summary", 1)[1])
    # Into a report ...
    out = subprocess.run(
        [*MRTA, "replay", str(path), "--report", str(tmp_path / "r")], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0 and (tmp_path / "r" / "index.html").exists(), out.stderr[-2000:]
    from mrta.runtime.recording.recorder import run_log_from_recording

    last = run_log_from_recording(path).samples[-1].readings
    assert {cell: last[cell[0]][cell[1]] for cell in final} == pytest.approx(final)
    # ... and onto a bus: what a subscriber hears last is what the run ended with.
    endpoint = loopback_endpoint()
    router = subprocess.Popen([*MRTA, "router", "--listen", endpoint], stdout=subprocess.DEVNULL)
    bus = None
    try:
        bus = ZenohBus.open([endpoint], timeout=15)
        heard: dict[tuple[str, str], float] = {}
        decoder = m.Decoder()

        def on(sample):
            msg = decoder.decode(sample.payload, sample.key)
            if isinstance(msg, m.ResourceReading):
                heard[(msg.region, msg.resource)] = msg.amount

        bus.subscribe(Keys("chemlab").resource(), on)
        played = subprocess.run(
            [*MRTA, "replay", str(path), "--speed", "0", "--no-progress", "--connect", endpoint],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert played.returncode == 0, played.stderr[-2000:]
        deadline = time.monotonic() + 10
        while {c: heard.get(c) for c in final} != final and time.monotonic() < deadline:
            time.sleep(0.1)
        assert {c: heard.get(c) for c in final} == pytest.approx(final)
    finally:
        if bus is not None:
            bus.close()
        router.terminate()
        try:
            router.wait(timeout=10)
        except subprocess.TimeoutExpired:
            router.kill()


@pytest.fixture
def pybullet_site():
    yield from running_site(("sim", "--engine", "pybullet"), ("sim", "--speedup", "10"))


def test_a_robot_failure_mid_task_is_reallocated_and_the_region_still_restored(pybullet_site):
    site = pybullet_site
    plan = site.wait(lambda x: isinstance(x, m.AllocationPlan) and x.region == "p3" and x.revision == 0)
    site.wait(lambda x: isinstance(x, m.ExecutionProgress) and x.task_id == plan.task_id and x.status == "visited")
    lost = plan.robots[0]
    injected = subprocess.run(
        [*MRTA, "publish", "robot-failure", "--world", str(CHEMLAB), "--connect", site.launcher.connect]
        + ["--robot", lost, "--reason", "test: battery"],
        capture_output=True,
        text=True,
        timeout=60,
        # The run's router admits only its own identities: publish as its sensor.
        env={**os.environ, "MRTA_CREDENTIALS": site.launcher.credentials_file("sensor")},
    )
    assert injected.returncode == 0, injected.stderr[-2000:]
    again = site.wait(lambda x: isinstance(x, m.AllocationPlan) and x.task_id == plan.task_id and x.revision == 1)
    assert lost not in again.robots and again.reason.startswith("reallocation")
    done = site.wait(
        lambda x: (
            isinstance(x, m.ExecutionProgress) and x.task_id == plan.task_id and x.status in {"completed", "aborted"}
        )
    )
    assert done.status == "completed" and done.revision == 1
    state = site.wait(lambda x: isinstance(x, m.VerificationState) and x.verified, timeout=60)
    # Within the product's tolerance (EPSILON): cargo moved in shares may end 1e-9 short.
    assert state.readings["p3"]["water"] >= 16 - TOL and state.readings["p3"]["reagent"] >= 16 - TOL
    failed = [x for x in site.seen if isinstance(x, m.RobotState) and x.robot == lost and x.status == "failed"]
    assert failed, f"{lost} never reported failed"


# Each region ends exactly at its thresholds, and the supplies give exactly what the repairs
# need (the readings `mrta solve examples/chemlab` ends with): p1's 5 L and p3's water are
# recycled at p6 from 16.25 L of wastewater, so the reservoir p7 keeps its 4 L; 8 g of
# reagent for p3, 3 instruments for p5; p6 takes the 4 + 3 L of excess water.
FINAL = {
    "p1": {"water": 8.0, "instruments": 17.0},
    "p2": {"water": 10.0, "reagent": 52.0},
    "p3": {"water": 16.0, "reagent": 16.0},
    "p4": {"water": 6.0, "reagent": 10.0, "instruments": 6.0},
    "p5": {"instruments": 4.0},
    "p6": {"water": 7.0, "wastewater": 23.75},
    "p7": {"water": 4.0},
}


def _ends_as_a_fault_free_run(site, state: m.VerificationState) -> None:
    for region, held in FINAL.items():
        got = {r: state.readings[region][r] for r in held}
        assert got == pytest.approx(held), (region, state.readings[region])
    # One repair per region: each task completed once, or given up out loud and finished by a
    # later one (a supplier drained by another team first); the readings above show nothing twice.
    assert not repair_problems(site.seen), (repair_problems(site.seen), site.out.getvalue()[-4000:])
    tasks = {x.id: x.region for x in site.after(0, m.VerifiedTask)}
    assert set(tasks.values()) == {"p1", "p2", "p3", "p4", "p5"}, tasks
    for p in site.after(0, m.ExecutionProgress):  # loaded = delivered + removed + lost + carried
        for r in p.loaded:
            moved = p.delivered.get(r, 0) + p.removed.get(r, 0) + p.lost.get(r, 0) + p.carried.get(r, 0)
            assert p.loaded[r] == pytest.approx(moved), p


def _carrying(site, since: int = 0) -> m.RobotState:
    return site.wait(lambda x: isinstance(x, m.RobotState) and x.cargo and x.status == "moving", since)


def test_a_robot_that_fails_with_cargo_hands_it_to_the_next_team_and_no_supplier_is_drained_twice():
    site = None
    try:
        site = Site()
        full = _carrying(site)
        site.publish(site.keys.robot_failure(full.robot), m.RobotFailure(robot=full.robot, reason="test: battery"))
        site.wait(lambda x: isinstance(x, m.AllocationPlan) and x.task_id == full.task_id and x.revision >= 1)
        done = site.wait(
            lambda x: isinstance(x, m.ExecutionProgress) and x.task_id == full.task_id and x.status == "completed",
            timeout=60,
        )
        assert done.recovered or done.lost, done  # the cargo was taken over, or written off explicitly
        _ends_as_a_fault_free_run(site, site.verified(timeout=90))
        assert not done.lost, f"{done.lost} written off: the new team had no room"
    finally:
        if site is not None:
            site.close()


def test_killing_the_simulator_while_robots_carry_cargo_drains_no_supplier_twice():
    site = None
    try:
        site = Site()
        _carrying(site)
        beat = site.heartbeat("sim", 0)
        os.kill(beat.pid, signal.SIGKILL)
        site.heartbeat("sim", site.mark(), lambda hb: hb.pid != beat.pid)
        _ends_as_a_fault_free_run(site, site.verified(timeout=90))
        assert "resumed from the journal" in site.out.getvalue()
    finally:
        if site is not None:
            site.close()
