"""MCAP recordings: a Recorder on the bus writes what the simulator publishes; replay gives it back."""

from __future__ import annotations

import io

import pytest

from mrta.core.issue import describe
from mrta.runtime import messages as m
from mrta.runtime.bus import MemoryBus, MemoryHub
from mrta.runtime.pybullet_sim import PyBulletSimulator
from mrta.runtime.pybullet_sim.bridge import BusBridge
from mrta.runtime.recording.recorder import (
    ProgressBar,
    Recorder,
    RecordingError,
    count_messages,
    metadata,
    read_recording,
    replay,
    run_log_from_recording,
)


def _simulate_on_bus(world, path):
    """The simulator publishes through the bridge while a Recorder on another session writes MCAP."""
    hub = MemoryHub()
    sim_bus, rec_bus = MemoryBus(hub), MemoryBus(hub)
    recorder = Recorder(rec_bus, world.site.name, path, world=world)
    with PyBulletSimulator(world) as sim:
        bridge = BusBridge(world, sim)
        for key, msg in bridge.readings(everything=True):
            sim_bus.publish(key, m.encode(msg))
        plan = m.AllocationPlan(
            task_id="t-1",
            region="p5",
            visits=["p1", "p5"],
            robots=["r5"],
            issue=m.IssueData.of(describe(world, sim.readings(), "p5")),
        )
        sim_bus.publish(f"mrta/{world.site.name}/plan/p5", m.encode(plan))
        task = bridge.on_plan(plan)
        assert task is not None
        while not sim.idle:
            for key, msg in bridge.pump(0.5):
                sim_bus.publish(key, m.encode(msg))
        final = sim.readings()
    hub.flush()
    recorder.close()
    sim_bus.close()
    rec_bus.close()
    return final, recorder.count


def test_a_recording_replays_to_the_same_final_readings(chemlab, tmp_path):
    path = tmp_path / "run.mcap"
    final, count = _simulate_on_bus(chemlab, path)
    assert count > 20
    assert count_messages(path) == count
    assert metadata(path)["site"] == "chemlab"
    keys = {r.key for r in read_recording(path)}
    assert "mrta/chemlab/resource/p5/sim" in keys and "mrta/chemlab/progress/p5" in keys

    # Replay onto a fresh bus and rebuild the readings from what a subscriber hears.
    hub = MemoryHub()
    pub, sub = MemoryBus(hub), MemoryBus(hub)
    heard: dict[str, dict[str, float]] = {}
    decoder = m.Decoder()

    def on_sample(sample):
        msg = decoder.decode(sample.payload, sample.key)
        if isinstance(msg, m.ResourceReading):
            heard.setdefault(msg.region, {})[msg.resource] = msg.amount

    sub.subscribe("mrta/chemlab/resource/*/*", on_sample)
    err = io.StringIO()
    assert replay(path, pub, speed=0, progress=True, stream=err) == count
    hub.flush()
    pub.close()
    sub.close()
    assert heard == {region: held for region, held in final.items() if held}  # p0 holds nothing to report
    assert heard["p5"]["instruments"] == pytest.approx(4)
    assert f"{count}/{count} (100%)" in err.getvalue()


def test_a_recording_becomes_a_run_log(chemlab, tmp_path):
    path = tmp_path / "run.mcap"
    final, _ = _simulate_on_bus(chemlab, path)
    log = run_log_from_recording(path)
    assert log.site == "chemlab" and {r.id for r in log.regions} >= {"p1", "p5"}
    assert log.samples[-1].readings["p5"]["instruments"] == pytest.approx(final["p5"]["instruments"])
    assert [t.status for t in log.tasks] == ["finished"]
    assert log.tasks[0].visits == ["p1", "p5"]
    assert len(log.tracks["r5"]) > 3
    assert any(s.robot == "r5" and s.status == "moving" for s in log.segments)


def test_a_run_log_from_a_recording_is_on_simulated_time(chemlab, tmp_path):
    from mrta.runtime.recording.recorder import RecordingWriter

    # A simulator at ten times wall speed, whose recording starts 30 simulated seconds in.
    wall0, s = 1_700_000_000 * 10**9, 10**9
    issue = m.IssueData.of(describe(chemlab, chemlab.initial_state(), "p1"))
    recorded: list[tuple[int, str, m.Message]] = [
        (0, "robot/r1/state", m.RobotState(robot="r1", status="idle", position=(0.0, 0.0), sim_time=30.0)),
        (s // 2, "plan/p1", m.AllocationPlan(task_id="t1", region="p1", visits=["p1"], robots=["r1"], issue=issue)),
        (s, "progress/p1", m.ExecutionProgress(task_id="t1", region="p1", status="started", sim_time=40.0)),
        (s, "robot/r1/state", m.RobotState(robot="r1", status="moving", position=(1.0, 0.0), sim_time=40.0)),
        (3 * s // 2, "robot/r1/failure", m.RobotFailure(robot="r1", reason="battery")),
        (2 * s, "resource/p1", m.ResourceReading(region="p1", resource="water", amount=8.0)),
        (2 * s, "progress/p1", m.ExecutionProgress(task_id="t1", region="p1", status="completed", sim_time=50.0)),
        (3 * s, "disturbance/p1", m.Disturbance(region="p1", resource="water", amount=2.0)),
    ]
    path = tmp_path / "sim-time.mcap"
    with RecordingWriter(path, site="chemlab") as w:
        for offset, key, msg in recorded:
            w.write(f"mrta/chemlab/{key}", m.encode(msg), log_time=wall0 + offset)
    log = run_log_from_recording(path, world=chemlab)
    assert [(e.kind, e.t) for e in log.events] == [("robot_failed", 45.0), ("disturbance", 60.0)]
    assert [(t.started, t.ended) for t in log.tasks] == [(35.0, 50.0)]
    assert log.samples[-1].t == 50.0
    assert log.tracks["r1"] == [(30.0, 0.0, 0.0), (40.0, 1.0, 0.0)]


def test_replay_to_a_callable_keeps_order(tmp_path):
    from mrta.runtime.recording.recorder import RecordingWriter

    path = tmp_path / "x.mcap"
    with RecordingWriter(path, site="s") as w:
        for i in range(5):
            w.write(
                f"mrta/s/resource/p{i % 2}", m.encode(m.ResourceReading(region="p1", resource="w", amount=i)), 1_000 + i
            )
    got: list[tuple[str, bytes]] = []
    assert replay(path, lambda k, p: got.append((k, p)), speed=0, progress=False) == 5
    decoder = m.Decoder()
    assert [decoder.decode(p).amount for _, p in got] == [0, 1, 2, 3, 4]
    assert [k for k, _ in got][:2] == ["mrta/s/resource/p0", "mrta/s/resource/p1"]


def test_broken_recordings_are_input_errors(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(RecordingError, match="bad.mcap"):
        list(read_recording(bad))
    with pytest.raises(RecordingError, match="cannot read"):
        list(read_recording(tmp_path / "missing.mcap"))


def test_progress_bar_draws_on_the_given_stream():
    out = io.StringIO()
    bar = ProgressBar(4, out, width=8)
    bar.update(2, force=True)
    bar.finish(4)
    assert "[####----] 2/4 (50%)" in out.getvalue()
    assert out.getvalue().endswith("[########] 4/4 (100%)\n")


def test_make_sure_records_a_message_the_subscription_has_not_delivered(tmp_path):
    from mrta.runtime.bus.memory import MemoryBus, MemoryHub
    from mrta.runtime.recording.recorder import Recorder, read_recording

    heard = m.encode(m.VerificationState(verified=False, suffix_cycles=2))
    final = m.encode(m.VerificationState(verified=True, suffix_cycles=2))
    hub = MemoryHub()
    recorder = Recorder(MemoryBus(hub), "lab", tmp_path / "run.mcap")
    MemoryBus(hub).publish("mrta/lab/verification", heard)
    hub.flush()
    recorder.make_sure("mrta/lab/verification", heard, timeout=0.5)  # already recorded: no copy
    recorder.make_sure("mrta/lab/verification", final, timeout=0.05)  # never delivered: written
    recorder.close()
    payloads = [r.payload for r in read_recording(tmp_path / "run.mcap")]
    assert payloads == [heard, final]


def test_a_fail_safe_in_a_recording_is_an_incident_and_a_reason(chemlab, tmp_path):
    from mrta.runtime.recording.recorder import RecordingWriter
    from mrta.runtime.recording.report import verdict

    wall0 = 1_700_000_000 * 10**9
    with RecordingWriter(tmp_path / "f.mcap", site="chemlab", world=chemlab) as w:
        w.write(
            "mrta/chemlab/resource/p1", m.encode(m.ResourceReading(region="p1", resource="water", amount=3.0)), wall0
        )
        state = m.VerificationState(verified=False, suffix_cycles=2, violated=["p1"], readings={"p1": {"water": 3.0}})
        w.write("mrta/chemlab/verification", m.encode(state), wall0 + 1)
        w.write(
            "mrta/chemlab/failsafe/p1",
            m.encode(m.FailSafe(violation_id="v", region="p1", message="no formula")),
            wall0 + 2,
        )
    log = run_log_from_recording(tmp_path / "f.mcap")
    assert [(e.kind, e.region) for e in log.events] == [("failsafe", "p1")]
    ok, headline, reasons = verdict(log)
    assert not ok and headline.startswith("NOT verified")
    assert "fail-safe at p1 Instrument Room: no formula" in reasons
    assert any(r.startswith("p1 Instrument Room: water 3 L, needs at least 8") for r in reasons)
