"""Recordings and the live view as Foxglove sees them: schemas on every channel, a scene, levels, logs."""

from __future__ import annotations

import asyncio
import json
import shutil
from pathlib import Path

import jsonschema
import msgspec
import pytest

from mrta.runtime import messages as m
from mrta.runtime.bus import MemoryBus, MemoryHub
from mrta.runtime.foxglove import schema as fs
from mrta.runtime.foxglove.feed import LogTee, parse_log_line
from mrta.runtime.foxglove.scene import OK, REPAIRING, STATE_COLOURS, VIOLATED
from mrta.runtime.recording.recorder import (
    count_messages,
    metadata,
    read_recording,
    recorded_world,
    replay,
    run_log_from_recording,
)
from tests.foxglove_client import decode, entities, read_mcap, subscribe

OLD = Path(__file__).parent / "data" / "chemlab-msgpack-v1.mcap"


def _issue():
    return m.IssueData(region="p1", deficits={"water": 5.0}, readings={"water": 3.0}, thresholds={"water": 8.0})


def _one_of_each() -> list[m.Message]:
    issue = _issue()
    reading = m.ResourceReading(region="p1", resource="water", amount=3.0, unit="L", seq=4)
    return [
        reading,
        m.Disturbance(region="p1", resource="water", amount=-2.0, mode="add"),
        m.Violation(id="v1", region="p1", issue=issue, state={"p1": {"water": 3.0}}),
        m.VerificationState(verified=False, suffix_cycles=2, violated=["p1"], path=["p1"], readings={"p1": {}}),
        m.VerifiedTask(id="t1", violation_id="v1", region="p1", formula="F p1", issue=issue, required={"w": 5.0}),
        m.TaskFailed(task_id="t1", detail="no robot"),
        m.FailSafe(violation_id="v1", region="p1", standby=None, history=["F p2: misses p1"]),
        m.AllocationPlan(task_id="t1", region="p1", visits=["p7", "p1"], robots=["r1"], issue=issue),
        m.PlanAck(task_id="t1", revision=1, status="ended", executing=1),
        m.RobotState(robot="r1", status="moving", position=(1.5, 2.0), task_id="t1", sim_time=3.0),
        m.ExecutionProgress(
            task_id="t1", region="p1", status="completed", delivered={"water": 5.0}, readings=[reading]
        ),
        m.RobotFailure(robot="r1", reason="battery"),
        m.RobotLeg(
            robot="r1", leg="t1:0:0:p7", task_id="t1", region="p7", position=(1.0, 2.0), path=[m.Waypoint(x=0.5, y=1.0)]
        ),
        m.RobotReport(status="arrived", position=(1.0, 2.0), heading=1.5, leg="t1:0:0:p7", arrived="p7", progress=1.0),
        m.SupervisorCommand(action="standby", region="p0"),
        m.HumanInterventionRequest(region="p1", message="help"),
        m.Heartbeat(process="monitor", pid=3),
        m.Receipt(
            region="p1",
            by="sensor",
            heard={"water": 1.0},
            refused={"reagent": m.Refusal(sent=2.0, why="no reagent at p1")},
        ),
        m.Health(processes={"monitor": m.ProcessHealth(alive=True, restarts=1)}, failsafes=1),
    ]


def test_every_message_kind_has_a_schema_foxglove_reads_and_its_messages_conform():
    samples = _one_of_each()
    assert {type(s).__name__ for s in samples} == set(fs.kinds())  # a new kind must be added here
    for msg in samples:
        kind = type(msg).__name__
        schema = fs.json_schema(kind)
        assert schema["title"] == f"mrta.{kind}"
        assert fs.foxglove_readable(schema) == [], kind
        assert "$ref" not in json.dumps(schema) and "anyOf" not in json.dumps(schema)
        document = json.loads(fs.to_json(msg))
        jsonschema.validate(document, schema)  # the JSON we log is what the schema says
        assert fs.from_json(fs.to_json(msg)) == msg


def test_the_foxglove_reader_rules_catch_what_foxglove_rejects():
    assert fs.foxglove_readable({"type": "object", "properties": {"x": {"$ref": "#/$defs/X"}}}) == ["x: type None"]
    bad_tuple = {"type": "object", "properties": {"p": {"type": "array", "prefixItems": [], "items": False}}}
    assert fs.foxglove_readable(bad_tuple)
    assert fs.foxglove_readable({"type": "object", "properties": {"m": {"type": "object"}}})


def _record(chemlab, path):
    from tests.test_recording import _simulate_on_bus

    return _simulate_on_bus(chemlab, path)


def test_a_recording_has_a_schema_on_every_channel_and_draws_the_site(chemlab, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the world file is outside the working directory: only its name is kept
    path = tmp_path / "run.mcap"
    final, count = _record(chemlab, path)
    channels = read_mcap(path)
    assert all(ch["schema_id"] != 0 and ch["schema"] for ch in channels.values()), channels.keys()
    bus = {t: ch for t, ch in channels.items() if t.startswith("/mrta/")}
    assert "/mrta/chemlab/resource/p5/sim" in bus
    assert {ch["encoding"] for ch in bus.values()} == {"json"}
    assert {ch["schema_encoding"] for ch in bus.values()} == {"jsonschema"}
    assert channels["/scene"]["schema"] == "foxglove.SceneUpdate"
    for ch in bus.values():
        schema = json.loads(ch["schema_data"])
        for data in ch["messages"]:
            jsonschema.validate(json.loads(data), schema)

    shown = entities([decode(channels["/scene"], d) for d in channels["/scene"]["messages"]])
    assert {"floor", "region/p5", "robot/r5", "path/r5"} <= set(shown)
    p5 = shown["region/p5"]
    assert "Organic Chemistry Laboratory" in p5.texts[0].text and "ok" in p5.texts[0].text
    assert p5.cubes[0].color.g == pytest.approx(STATE_COLOURS[OK][1])
    assert len(shown["path/r5"].lines[0].points) > 3
    levels = [json.loads(d) for d in channels["/levels/p5"]["messages"]]
    level_schema = json.loads(channels["/levels/p5"]["schema_data"])
    assert fs.foxglove_readable(level_schema) == []
    for row in levels:
        jsonschema.validate(row, level_schema)
    assert levels[-1]["instruments"] == pytest.approx(final["p5"]["instruments"])
    assert levels[-1]["thresholds"] == {"instruments": 4.0}
    assert [row["state"] for row in levels][-1] == OK and VIOLATED in {row["state"] for row in levels}

    meta = metadata(path)
    assert meta["format"] == "mrta-recording/2" and meta["world"] == "world.toml"
    assert str(Path(chemlab.source).resolve()) not in path.read_bytes().decode("latin-1")
    assert recorded_world(path) == msgspec.structs.replace(chemlab, source="")
    assert count_messages(path) == count == len(list(read_recording(path)))


def test_a_recording_is_reported_without_the_world_file(cli, chemlab, tmp_path, monkeypatch):
    from mrta.core.loader import load_world
    from mrta.runtime.recording.recorder import metadata

    # Recorded from a copy of the world file, which is then gone: only the attachment is left.
    monkeypatch.chdir(tmp_path)
    site = tmp_path / "site"
    site.mkdir()
    world_file = Path(shutil.copy(Path(chemlab.source), site / "world.toml"))
    path = tmp_path / "run.mcap"
    _record(load_world(world_file), path)
    assert metadata(path)["world"] == "site/world.toml"  # the file the recording names ...
    world_file.unlink()  # ... is not there any more
    log = run_log_from_recording(path)  # the world comes from the recording's attachment
    assert log.title == chemlab.site.title and log.regions[1].thresholds == {"water": 8.0}
    result = cli("report", str(path), "--out", str(tmp_path / "report"))
    assert result.code == 0, result.err
    assert chemlab.site.title in (tmp_path / "report" / "index.html").read_text(encoding="utf-8")


def test_a_recording_of_the_old_msgpack_format_still_reads(cli, chemlab, tmp_path):
    assert read_mcap(OLD)["mrta/chemlab/verification"]["encoding"] == "msgpack"  # made by the old recorder
    decoder = m.Decoder()
    messages = [decoder.decode(r.payload, r.key) for r in read_recording(OLD)]
    assert decoder.dropped_total == 0 and len(messages) == count_messages(OLD) > 200
    assert isinstance(messages[-1], m.VerificationState) and messages[-1].verified
    log = run_log_from_recording(OLD, world=chemlab)
    assert sorted(t.region for t in log.tasks) == ["p1", "p2", "p3", "p4", "p5"]
    assert {t.status for t in log.tasks} == {"finished"}
    got: list[str] = []
    assert replay(OLD, lambda k, p: got.append(k), speed=0, progress=False) == len(messages)
    world = shutil.copy(Path(chemlab.source), tmp_path / "world.toml")
    for args in (
        ["report", str(OLD), "--out", str(tmp_path / "a")],
        ["replay", str(OLD), "--report", str(tmp_path / "b")],
    ):
        result = cli(*args, "--world", str(world))
        assert result.code == 0, result.err
        assert (tmp_path / args[-1].rsplit("/", 1)[-1] / "levels.png").exists()


def test_malformed_payloads_are_counted_not_recorded(tmp_path):
    from mrta.runtime.recording.recorder import RecordingWriter

    with RecordingWriter(tmp_path / "x.mcap", site="s") as w:
        w.write("mrta/s/resource/p1", b"\x93garbage")
        w.write("mrta/s/resource/p1", m.encode(m.ResourceReading(region="p1", resource="w", amount=1.0)))
        w.write("mrta/s/resource/p1", m.encode(m.Heartbeat(process="x")))  # a second kind on one key
    assert (w.count, w.feed.dropped) == (1, 2)
    assert count_messages(tmp_path / "x.mcap") == 1


def test_process_log_lines_become_foxglove_logs(tmp_path):
    import io

    from foxglove.messages import LogLevel

    from mrta.runtime.recording.recorder import RecordingWriter

    assert parse_log_line("[monitor] WARNING mrta.monitor: late reading") == (
        "monitor",
        LogLevel.Warning,
        "mrta.monitor: late reading",
    )
    assert parse_log_line("[run]   5.0 s  repairs done 2")[:2] == ("run", LogLevel.Info)
    out = io.StringIO()
    tee = LogTee(out)
    tee.write("[router] router listening\n[sim] INFO mrta.sim: up")  # before any sink, and a partial line
    with RecordingWriter(tmp_path / "x.mcap", site="s") as w:
        tee.attach(w.log_line)
        tee.write("\n[infer] ERROR mrta.infer: boom\n")
    assert out.getvalue().count("\n") == 3
    channel = read_mcap(tmp_path / "x.mcap")["/log"]
    logs = [decode(channel, d) for d in channel["messages"]]
    assert [(x.name, x.message) for x in logs] == [
        ("router", "router listening"),
        ("sim", "mrta.sim: up"),
        ("infer", "mrta.infer: boom"),
    ]
    assert logs[2].level == LogLevel.Error.value


def test_the_live_view_serves_the_scene_to_a_websocket_client(chemlab):
    from mrta.runtime.foxglove.server import LiveView

    hub = MemoryHub()
    bus, publisher = MemoryBus(hub), MemoryBus(hub)
    site = "chemlab"
    with LiveView(site, chemlab, port=0) as live:
        live.attach(bus)
        publisher.publish(
            f"mrta/{site}/resource/p1", m.encode(m.ResourceReading(region="p1", resource="water", amount=3))
        )
        hub.flush()

        def seen_p1(got):
            shown = entities(got["/scene"])
            return "region/p1" in shown and bool(got["/levels/p1"]) and "robot/r1" in shown

        channels, got = asyncio.run(subscribe(live.url, ["/scene", "/levels/p1", "/mrta/chemlab/resource/p1"], seen_p1))
        assert channels["/scene"]["schemaName"] == "foxglove.SceneUpdate"
        assert channels["/mrta/chemlab/resource/p1"]["schemaEncoding"] == "jsonschema"
        shown = entities(got["/scene"])
        assert "violated" in shown["region/p1"].texts[0].text and "water 3 L (≥8)" in shown["region/p1"].texts[0].text
        assert got["/levels/p1"][-1]["water"] == 3.0

        # A plan for p1 turns it amber for a viewer that is already watching.
        plan = m.AllocationPlan(task_id="t1", region="p1", visits=["p7", "p1"], robots=["r1"], issue=_issue())
        publisher.publish(f"mrta/{site}/plan/p1", m.encode(plan))
        hub.flush()

        def repairing(got):
            shown = entities(got["/scene"])
            return "region/p1" in shown and REPAIRING in shown["region/p1"].texts[0].text

        _, got = asyncio.run(subscribe(live.url, ["/scene"], repairing))
        assert entities(got["/scene"])["region/p1"].cubes[0].color.r == pytest.approx(STATE_COLOURS[REPAIRING][0])
    bus.close()
    publisher.close()


def test_the_live_view_stays_on_loopback_unless_told(cli):
    from mrta.core.errors import InputError
    from mrta.runtime.foxglove.server import check_endpoint, parse_endpoint

    assert parse_endpoint("127.0.0.1:0") == ("127.0.0.1", 0)
    assert parse_endpoint("9000") == ("127.0.0.1", 9000)
    assert parse_endpoint("localhost") == ("localhost", 8765)
    assert check_endpoint("::1", 8765, allow_remote=False) is None
    with pytest.raises(InputError, match="not a number"):
        parse_endpoint("127.0.0.1:http")
    with pytest.raises(InputError, match="out of range"):
        parse_endpoint("127.0.0.1:70000")
    with pytest.raises(InputError, match="--foxglove-allow-remote"):
        check_endpoint("0.0.0.0", 8765, allow_remote=False)
    assert "without authentication" in (check_endpoint("0.0.0.0", 8765, allow_remote=True) or "")
    result = cli("run", "examples/chemlab", "--foxglove", "0.0.0.0:0")
    assert result.code == 2 and "--foxglove-allow-remote" in result.err and "Traceback" not in result.err


def test_the_layout_in_docs_is_the_one_the_code_builds_and_names_real_fields(chemlab):
    import re

    from mrta.runtime.foxglove.layout import layout, main
    from mrta.runtime.foxglove.scene import SiteScene
    from tests.conftest import ROOT

    committed = json.loads((ROOT / "docs" / "foxglove-layout.json").read_text())
    assert committed == json.loads(layout(chemlab).to_json())  # regenerate: see runtime/foxglove/layout.py
    scene = SiteScene(chemlab)
    text = json.dumps(committed)
    paths = re.findall(r'"/levels/(\w+)\.([\w.]+)"', text)
    assert paths
    for region, field in paths:
        props = scene.level_schema(region)["properties"]
        head, _, rest = field.partition(".")
        assert head in props and (not rest or rest in props[head]["properties"]), (region, field)
    assert '"/scene"' in text and '"/log"' in text and "/mrta/chemlab/verification" in text
    assert main(["no/such/world"]) == 2


def test_a_region_goes_violated_then_being_repaired_then_ok(chemlab):
    from mrta.runtime.foxglove import scene as foxglove_scene
    from mrta.runtime.foxglove.scene import FREE, SiteScene

    scene = SiteScene(chemlab)
    assert scene.state("p1") == VIOLATED and scene.state("p7") == FREE  # the world's own readings
    plan = m.AllocationPlan(task_id="t1", region="p1", visits=["p7", "p1"], robots=["r1"], issue=_issue())
    assert scene.apply(plan) == {"region/p1"} and scene.state("p1") == REPAIRING
    done = m.ExecutionProgress(
        task_id="t1",
        region="p1",
        status="completed",
        readings=[m.ResourceReading(region="p1", resource="water", amount=8.0)],
    )
    assert scene.apply(done) == {"region/p1"} and scene.state("p1") == OK
    assert scene.levels("p1")["water"] == 8.0 and scene.levels("p1")["state"] == OK
    assert scene.apply(m.ResourceReading(region="p99", resource="water", amount=1.0)) == set()  # not ours
    assert scene.apply(m.RobotState(robot="x9", position=(3.0, 3.0))) >= {"robot/x9"}  # unlisted: drawn
    for i in range(foxglove_scene.MAX_PATH + 50):
        scene.apply(m.RobotState(robot="r1", status="moving", position=(i * 0.1, 0.0)))
    assert len(scene.robots["r1"].path) == foxglove_scene.MAX_PATH
    from foxglove.messages import SceneUpdate

    from tests.foxglove_client import protobuf_class

    schema = SceneUpdate.get_schema()
    update = protobuf_class(schema.name, schema.data).FromString(scene.update(None, 1).encode())
    assert {e.id for e in update.entities} >= {"floor", "region/p1", "robot/x9", "path/r1"}
