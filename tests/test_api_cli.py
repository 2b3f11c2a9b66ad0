"""The command line of issue 22: plugin names before any process, the timeout line, help examples,
shell completion, `mrta run --json`."""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import pytest

from mrta.runtime import messages as m
from mrta.runtime.bus.memory import MemoryBus, MemoryHub
from mrta.runtime.keys import Keys
from mrta.runtime.run import RunWatcher
from mrta.runtime.run_json import summary_doc
from tests.conftest import CHEMLAB, ROOT


@pytest.mark.parametrize(
    ("flag", "kind"), [("--allocator", "allocator"), ("--prompt-set", "prompt set"), ("--backend", "backend")]
)
def test_an_unknown_plugin_name_is_refused_before_any_process_starts(cli, flag, kind):
    result = cli("run", str(CHEMLAB), flag, "nope")
    assert result.code == 2
    assert f"{flag} 'nope'" in result.err and f"no such {kind}" in result.err and "installed:" in result.err
    assert "[launch]" not in result.out  # nothing was started


def test_an_unknown_plugin_name_in_a_launch_file_is_refused_too(cli, tmp_path):
    launch = (ROOT / "examples" / "chemlab" / "robots.toml").read_text().replace('world = "."', f'world = "{CHEMLAB}"')
    launch = launch.replace('kind = "allocate"', 'kind = "allocate"\nargs = ["--allocator", "ortool"]')
    (tmp_path / "site.toml").write_text(launch)
    result = cli("launch", str(tmp_path / "site.toml"))
    assert result.code == 2 and "--allocator 'ortool'" in result.err and "ortools" in result.err


def _watcher(chemlab, state: m.VerificationState) -> RunWatcher:
    hub = MemoryHub()
    watcher, sender = RunWatcher(chemlab, MemoryBus(hub)), MemoryBus(hub)
    keys = Keys("chemlab")
    # The run's verdict is earned: it also hears the readings the state speaks of, from the sim.
    for region, held in state.readings.items():
        for resource, amount in held.items():
            reading = m.ResourceReading(region=region, resource=resource, amount=amount)
            sender.publish(keys.resource(region, "sim"), m.encode(m.stamp(reading, "sim")))
    sender.publish(keys.verification("monitor"), m.encode(m.stamp(state, "monitor")))
    hub.flush()
    watcher.pump(0.5)
    return watcher


def test_the_timeout_line_lists_only_broken_regions_in_the_sites_units(chemlab):
    readings = {r.id: dict(r.resources) for r in chemlab.regions}
    readings["p2"] = {"water": 10.0, "reagent": 52.0}  # pending, but already meets its thresholds
    state = m.VerificationState(verified=False, suffix_cycles=2, violated=["p1"], pending=["p2"], readings=readings)
    broken = _watcher(chemlab, state).broken()
    assert len(broken) == 1 and broken[0].startswith("p1: water ")
    assert broken[0].endswith(" L short") and "{" not in broken[0]


def test_run_json_is_a_machine_readable_summary(chemlab):
    # Every region within its thresholds (at least t: t; at most |t|: 0), as the readings heard say.
    readings = {r.id: {res: max(t, 0.0) for res, t in r.thresholds.items()} for r in chemlab.regions}
    doc = summary_doc(_watcher(chemlab, m.VerificationState(verified=True, suffix_cycles=2, readings=readings)), 0)
    assert json.loads(json.dumps(doc)) == doc
    assert doc["verified"] and doc["exit_code"] == 0 and doc["final_readings"] == readings
    assert doc["site"] == "chemlab" and doc["still_broken"] == [] and doc["repairs"] == []


def test_every_path_in_the_help_examples_exists():
    from mrta.runtime.cli import EXAMPLES, build_parser
    from mrta.runtime.cli import _parsers as parsers

    texts = [EXAMPLES, *(p.epilog or "" for p in parsers(build_parser()))]
    paths = {p for t in texts for p in re.findall(r"\b((?:examples|deploy|docs)/[\w./-]+)", t)}
    assert paths, "no example paths found"
    missing = sorted(p for p in paths if not (ROOT / p.rstrip(".")).exists())
    assert not missing, missing


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_bash_completion_script_loads_and_completes_commands(cli):
    result = cli("completion", "bash")
    assert result.code == 0 and "--engine" in result.out
    done = subprocess.run(
        ["bash", "-c", 'source /dev/stdin; COMP_WORDS=(mrta ru); COMP_CWORD=1; _shtab_mrta; echo "${COMPREPLY[@]}"'],
        input=result.out,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert done.returncode == 0, done.stderr
    assert "run" in done.stdout.split()


def test_report_task_end_times_are_the_simulators(chemlab, tmp_path):
    from mrta.runtime.recording.recorder import RecordingWriter, run_log_from_recording

    wall0, sec = 1_700_000_000 * 10**9, 10**9
    issue = m.IssueData(region="p5", deficits={"instruments": 3.0})
    plan = m.AllocationPlan(task_id="t1", region="p5", visits=["p1", "p5"], robots=["r5"], issue=issue)
    recorded = [
        (0, "robot/r5/state", m.RobotState(robot="r5", status="moving", task_id="t1", sim_time=1.0)),
        (0, "plan/p5", plan),
        (2 * sec, "progress/p5", m.ExecutionProgress(task_id="t1", region="p5", status="completed", sim_time=47.75)),
        # In the same instant of wall time, a robot state a little later on the simulator's clock.
        (2 * sec, "robot/r5/state", m.RobotState(robot="r5", status="idle", sim_time=48.5)),
    ]
    path = tmp_path / "run.mcap"
    with RecordingWriter(path, site="chemlab") as w:
        for offset, key, msg in recorded:
            w.write(f"mrta/chemlab/{key}", m.encode(msg), log_time=wall0 + offset)
    task = next(t for t in run_log_from_recording(path, world=chemlab).tasks if t.id == "t1")
    assert task.ended == 47.75  # what the simulator (and `mrta run`'s summary) say


def test_the_built_in_launch_file_passes_the_plugin_check():
    # Its infer process asks for `--prompt-set auto` (chosen by the model's template), which is
    # no plugin's name but a valid choice: `mrta run` must not refuse its own defaults.
    from mrta.runtime.cli.preflight import check_plugin_names
    from mrta.runtime.launchfile import default_launch_path, load_launch_file

    launch = load_launch_file(default_launch_path(), world=str(CHEMLAB))
    assert any("auto" in p.args for p in launch.process if p.kind == "infer")
    check_plugin_names(launch)
