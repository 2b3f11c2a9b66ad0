"""Robots as processes of their own: the external engine, mrta.Robot, the example robot program."""

from __future__ import annotations

import os
import signal
import sys

import msgspec
import pytest

from mrta.runtime import messages as m
from mrta.runtime.launchfile import ProcessSpec, default_launch_path, load_launch_file, override_args
from mrta.runtime.robots_launch import with_robots
from mrta.runtime.security.acl import build_acl
from tests.conftest import CHEMLAB, ROOT
from tests.live_site import Site
from tests.test_integration_pybullet import _ends_as_a_fault_free_run

EXAMPLE = ROOT / "examples" / "robots" / "robot.py"


def _external_launch():
    launch = load_launch_file(default_launch_path(), world=str(CHEMLAB))
    launch = override_args(launch, "sim", "--speedup", "10")
    launch = msgspec.structs.replace(launch, launch=msgspec.structs.replace(launch.launch, executor="external"))
    # One robot runs the example program a team would copy for its own hardware.
    example = ProcessSpec(
        id="r7",
        kind="robot",
        command=[sys.executable, str(EXAMPLE), "--site", "{site}", "--robot", "{id}", "--connect", "{connect}"],
        args=["--world", "{world}", "--speed", "10"],
        required=False,
    )
    launch = with_robots(msgspec.structs.replace(launch, process=[*launch.process, example]))
    # A killed robot stays dead: it must be found lost and its task given to others.
    procs = [msgspec.structs.replace(p, restart="never") if p.kind == "robot" else p for p in launch.process]
    return msgspec.structs.replace(launch, process=procs)


def test_the_external_launch_has_one_robot_process_per_robot_and_is_stable():
    launch = _external_launch()
    robots = [p for p in launch.process if p.kind == "robot"]
    assert sorted(p.id for p in robots) == [f"r{i}" for i in range(1, 8)]
    assert next(p for p in launch.process if p.id == "r7").command[1] == str(EXAMPLE)
    sim = next(p for p in launch.process if p.kind == "sim")
    assert sim.args[sim.args.index("--engine") + 1] == "external"
    assert with_robots(launch) == launch  # the supervisor reading it again adds nothing


def test_each_robot_may_put_only_its_own_report():
    acl = build_acl("chemlab", {"r1": "robot", "r2": "robot", "sim": "sim"})
    rules = {r["id"]: r for r in acl["rules"]}
    own = rules["own-put:r1"]["key_exprs"]
    assert "mrta/chemlab/robot/r1/report" in own and "mrta/chemlab/robot/r2/report" not in own
    assert not any("report" in k for k in rules["own-put:sim"]["key_exprs"])  # only robots report
    assert "put:robot" not in rules  # no shared key: a robot puts nothing but its own
    assert "mrta/chemlab/robot/*/leg" in rules["put:sim"]["key_exprs"]


@pytest.mark.slow
@pytest.mark.integration
def test_chemlab_with_one_process_per_robot_survives_a_robot_killed_mid_task():
    site = None
    try:
        site = Site(launch=_external_launch())
        moving = site.wait(
            lambda x: isinstance(x, m.RobotState) and x.status == "moving" and x.task_id and x.robot != "r7",
            timeout=60,
        )
        # The ACL: robot r7's identity cannot speak for another robot (the router drops it).
        other = next(r for r in ("r1", "r2", "r3", "r4", "r5", "r6") if r != moving.robot)
        forged = m.RobotReport(status="failed", reason="forged by r7")
        site.client("r7").publish(site.keys.robot_report(other), m.encode(m.stamp(forged, "r7")))
        victim = site.heartbeat(moving.robot, 0)
        os.kill(victim.pid, signal.SIGKILL)
        mark = site.mark()
        site.wait(
            lambda x: isinstance(x, m.RobotState) and x.robot == moving.robot and x.status == "failed", mark, timeout=60
        )
        _ends_as_a_fault_free_run(site, site.verified(timeout=90))
        realloc = [x for x in site.seen if isinstance(x, m.AllocationPlan) and x.task_id == moving.task_id]
        assert max(p.revision for p in realloc) >= 1 and moving.robot not in realloc[-1].robots
        out = site.out.getvalue()
        assert f"robot {moving.robot} lost" in out, out[-3000:]
        assert not [x for x in site.seen if isinstance(x, m.RobotReport) and x.reason == "forged by r7"]
        assert not [x for x in site.seen if isinstance(x, m.RobotState) and x.robot == other and x.status == "failed"]
        assert "forged by r7" not in out
        # Legs say what the team loads and unloads at each stop: water recycled at p6.
        legs = [x for x in site.seen if isinstance(x, m.RobotLeg) and x.region == "p6" and x.team_load]
        assert legs and any(leg.team_load.get("water", 0) > 0 for leg in legs)
        # The example robot program did its share: it reported, with a heading, in the site's frame.
        r7 = [x for x in site.seen if isinstance(x, m.RobotState) and x.robot == "r7" and x.heading is not None]
        assert r7 and all(s.frame == "site" for s in r7)
        done = [x for x in site.seen if isinstance(x, m.ExecutionProgress) and x.status == "completed"]
        assert done and any(moving.task_id == p.task_id for p in done)
    finally:
        if site is not None:
            site.close()


@pytest.mark.slow
@pytest.mark.integration
def test_mrta_run_with_a_process_per_robot_prints_a_json_summary_and_shuts_down_quietly():
    import json
    import subprocess

    proc = subprocess.run(
        [sys.executable, "-m", "mrta.runtime", "run", str(CHEMLAB), "--engine", "external", "--until-verified"]
        + ["--timeout", "120", "--speedup", "20", "--json"],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout)  # stdout is the summary alone; the processes' lines are on stderr
    assert summary["verified"] and summary["exit_code"] == 0
    assert summary["final_readings"]["p6"] == {"water": 7.0, "wastewater": 23.75}
    assert {"r1", "r2", "r3", "r4", "r5", "r6", "r7"} >= set(summary["robots_used"]) and summary["robots_used"]
    # Seven robot processes came up, each as its own identity (liveliness token, heartbeat).
    assert all(f"[{rid}]" in proc.stderr or rid in proc.stderr for rid in ("r1", "r7"))
    # A clean shutdown says nothing alarming.
    after = proc.stderr.split("[run] summary", 1)[1]
    assert "WARNING" not in after and "ERROR" not in after and "Traceback" not in after, after[-3000:]


def test_a_restarted_simulated_robot_stands_where_the_site_last_saw_it(chemlab):
    from mrta.runtime.bus.memory import MemoryBus, MemoryHub
    from mrta.runtime.robot_driver import SimulatedRobot

    hub = MemoryHub()
    site_bus, robot_bus = MemoryBus(hub), MemoryBus(hub)
    seen = m.RobotState(robot="r1", position=(9.0, 4.0), heading=1.0, sim_time=12.0)
    key = "mrta/chemlab/robot/r1/state"
    site_bus.queryable(key, lambda _s: [(key, m.encode(m.stamp(seen, "sim")))])
    fresh = SimulatedRobot(chemlab, MemoryBus(MemoryHub()), "r1")
    home = fresh.position
    robot = SimulatedRobot(chemlab, robot_bus, "r1")
    robot.setup()
    try:
        assert (robot.position, robot.heading) == ((9.0, 4.0), 1.0) and home != (9.0, 4.0)
    finally:
        robot.shutdown()
