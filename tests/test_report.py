"""``mrta report``: PNGs and an HTML page from a run log or a recording."""

from __future__ import annotations

import html
import json
import re
import shutil
import subprocess
import sys
import tempfile

import msgspec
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


def test_the_verdict_says_why_a_run_did_not_verify(run_json):
    from mrta.runtime.recording.report import task_summary, verdict

    log = runlog.load(run_json)
    ok, headline, reasons = verdict(log)  # p1, p3, p4 were never repaired in this run
    assert not ok and headline.startswith("NOT verified")
    assert any(r.startswith("p1 Instrument Room: water 3 L, needs at least 8") for r in reasons), reasons
    assert any("p4 Analytical Chemistry Laboratory: water 9 L, allows at most 6" in r for r in reasons)
    assert task_summary(log, log.tasks[0]).startswith("repair p5 Organic Chemistry Laboratory")

    final = {r.id: {res: abs(v) + 1 if v > 0 else 0.0 for res, v in r.thresholds.items()} for r in log.regions}
    restored = msgspec.structs.replace(log, samples=[*log.samples, runlog.Sample(t=999.0, readings=final)])
    ok, headline, reasons = verdict(restored)
    assert ok and headline.startswith("Verified: GF pi1 & GF pi2 holds") and reasons == []
    unrecorded = msgspec.structs.replace(restored, verification=None)
    assert "no verification record" in verdict(unrecorded)[1]


def test_the_time_axes_skip_the_start_up_stretch(run_json):
    from mrta.runtime.recording.report import _start_time

    log = runlog.load(run_json)
    assert _start_time(log) == 0.0  # the offline simulator starts working at once
    late = msgspec.structs.replace(
        log,
        samples=[log.samples[0]] + [msgspec.structs.replace(s, t=s.t + 60) for s in log.samples[1:]],
        segments=[msgspec.structs.replace(s, start=s.start + 60, end=s.end + 60) for s in log.segments],
        tasks=[msgspec.structs.replace(t, started=t.started + 60, ended=(t.ended or 0) + 60) for t in log.tasks],
        events=[msgspec.structs.replace(e, t=e.t + 60) for e in log.events],
    )
    assert 55 < _start_time(late) <= 60


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
PROBE = """<script>
addEventListener("load", () => {
  const shown = [...document.images].map(i => `${i.getAttribute("src")}=${i.naturalWidth}x${i.naturalHeight}`);
  const v = document.getElementById("verdict");
  document.body.dataset.images = shown.join(" ");
  document.body.dataset.verdict = v ? `${v.className}|${Math.round(v.getBoundingClientRect().top)}|${v.innerText}` : "";
});
</script>"""


def _chromium(*args: str) -> subprocess.CompletedProcess:
    flags = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={tempfile.mkdtemp(prefix='mrta-chromium-')}",
    ]
    return subprocess.run([CHROMIUM, *flags, *args], capture_output=True, text=True, timeout=120)


@pytest.mark.slow
@pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (.ci/run installs it: apt-get install chromium)"
)
def test_the_page_shows_the_verdict_first_and_every_picture_in_a_browser(cli, run_json, tmp_path):
    out = tmp_path / "report"
    assert cli("report", str(run_json), "--out", str(out)).code == 0
    page = (out / "index.html").read_text(encoding="utf-8")
    # The page as a browser lays it out, with a probe that reports what it loaded.
    (out / "probe.html").write_text(page.replace("</body>", PROBE + "</body>"), encoding="utf-8")
    dom = _chromium(
        "--allow-file-access-from-files", "--virtual-time-budget=10000", "--dump-dom", (out / "probe.html").as_uri()
    )
    assert dom.returncode == 0, dom.stderr[-2000:]
    images = dict(item.split("=") for item in re.search(r'data-images="([^"]*)"', dom.stdout)[1].split())
    assert set(images) == set(PICTURES)
    for name, size in images.items():
        width, height = map(int, size.split("x"))
        assert width > 300 and height > 200, (name, size)  # decoded, not a broken-image icon
    klass, top, text = html.unescape(re.search(r'data-verdict="([^"]*)"', dom.stdout)[1]).split("|", 2)
    assert klass == "bad" and text.startswith("NOT verified") and "p1 Instrument Room" in text
    assert int(top) < 200  # at the top, under the title: seen without scrolling

    shot = tmp_path / "page.png"
    result = _chromium(f"--screenshot={shot}", "--window-size=1280,900", (out / "index.html").as_uri())
    assert result.returncode == 0 and shot.read_bytes()[:8] == PNG, result.stderr[-2000:]
    from matplotlib import image

    pixels = image.imread(shot)[:300, :, :3]  # the first 300 px: title and verdict
    red_border = (abs(pixels[..., 0] - 0xD6 / 255) < 0.06) & (pixels[..., 1] < 0.25) & (pixels[..., 2] < 0.25)
    assert red_border.sum() > 500  # the red frame of a failed verdict is on screen


@pytest.mark.slow
def test_the_chemlab_story_writes_exactly_the_committed_report(tmp_path):
    """``python examples/chemlab/story.py`` must leave the tracked examples/chemlab/report/ unchanged."""
    from tests.conftest import EXAMPLES

    out = tmp_path / "story"
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / "chemlab" / "story.py"), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    committed = EXAMPLES / "chemlab" / "report"
    for name in ("run.json", "index.html"):
        assert (out / name).read_text() == (committed / name).read_text(), f"{name}: run story.py and commit it"
