"""``mrta report``: PNGs and an HTML page from a run log or a recording."""

from __future__ import annotations

import json

import pytest

from mrta.core.issue import describe
from mrta.runtime import runlog
from mrta.runtime.pybullet_sim import PyBulletSimulator, Task

PNG = b"\x89PNG\r\n\x1a\n"
PICTURES = ("levels.png", "bars.png", "gantt.png", "floorplan.png", "verification.png")


@pytest.fixture
def run_json(chemlab, tmp_path):
    with PyBulletSimulator(chemlab) as sim:
        for region, robots in (("p5", ["r5"]), ("p2", ["r7"])):
            issue = describe(chemlab, sim.readings(), region)
            sim.execute(Task.from_issue(chemlab, sim.readings(), issue, robots))
        sim.step(4.0)
        sim.fail_robot("r7")
        sim.run(max_time=300)
        verification = {
            "formula": "GF pi1 & GF pi2",
            "satisfied": True,
            "path": [
                {"state": 0, "region": None, "stage": "pre"},
                {"state": 1, "region": "p1", "stage": "suf1"},
                {"state": 2, "region": "p2", "stage": "suf1"},
                {"state": 0, "region": "p1", "stage": "end"},
            ],
            "repairs": [{"region": "p1"}],
        }
        log = sim.run_log(verification=verification)
    return runlog.save(log, tmp_path / "run.json")


def test_report_writes_every_picture_and_the_page(cli, run_json, tmp_path):
    out = tmp_path / "report"
    result = cli("report", str(run_json), "--out", str(out))
    assert result.code == 0, result.err
    for name in PICTURES:
        data = (out / name).read_bytes()
        assert data[:8] == PNG, name
        assert 10_000 < len(data) < 400_000, (name, len(data))
    page = (out / "index.html").read_text(encoding="utf-8")
    for name in PICTURES:
        assert f'src="{name}"' in page
    assert "robot_failed" in page and "r7" in page


def test_the_run_log_round_trips(run_json):
    log = runlog.load(run_json)
    assert log.format == runlog.FORMAT
    assert {t.status for t in log.tasks} == {"finished", "incomplete"}
    assert log.samples[0].t == 0.0 and len(log.samples) > 2
    assert any(s.status == "failed" and s.robot == "r7" for s in log.segments)


def test_without_a_verification_path_there_is_no_tree_picture(cli, run_json, tmp_path):
    doc = json.loads(run_json.read_text())
    doc["verification"] = None
    bare = tmp_path / "bare.json"
    bare.write_text(json.dumps(doc))
    out = tmp_path / "bare"
    assert cli("report", str(bare), "--out", str(out)).code == 0
    assert not (out / "verification.png").exists()
    assert (out / "levels.png").read_bytes()[:8] == PNG


def test_report_of_a_recording(cli, chemlab, tmp_path):
    from tests.test_recording import _simulate_on_bus

    path = tmp_path / "run.mcap"
    _simulate_on_bus(chemlab, path)
    out = tmp_path / "from-mcap"
    result = cli("report", str(path), "--out", str(out))
    assert result.code == 0, result.err
    for name in PICTURES[:4]:
        assert (out / name).read_bytes()[:8] == PNG


@pytest.mark.parametrize(
    "content", ["{not json", json.dumps({"format": "something-else/3"}), json.dumps({"samples": 3})]
)
def test_bad_run_logs_are_input_errors(cli, tmp_path, content):
    bad = tmp_path / "bad.json"
    bad.write_text(content)
    result = cli("report", str(bad), "--out", str(tmp_path / "o"))
    assert result.code == 2
    assert "bad.json" in result.err
