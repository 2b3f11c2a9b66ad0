"""The paper's simulation story (section IV-B, Fig. 6), offline, in the PyBullet simulator.

    python examples/chemlab/story.py                 # writes examples/chemlab/report/ (byte for byte
                                                     # what is committed: the run is deterministic)
    python examples/chemlab/story.py --out /tmp/story --gui

What happens, in the order of Fig. 6:
  (b) water shortage in the Instrument Room p1, the reservoir p7 too low: recycle at p6;
  (c) excess water in the Reagent Preparation Room p2: a robot breaks down on the way
      (scenario.toml) and (d) the remainder is reallocated to the robots still working;
  (e) water and reagent shortage in the Main Laboratory p3;
  (f) excess water in the Analytical Chemistry Laboratory p4, taken to p6;
  (g) instrument shortage in the Organic Chemistry Laboratory p5, brought from p1;
  (h) an external disturbance empties the Main Laboratory's water: repaired again.

Each repair is the real pipeline of ``mrta solve`` for one region: the Inference Module
(symbolic backend) proposes and verifies the robot formula, the robotic planning tree
allocates the robots that still work, from where they stand now, and orders the visits;
the simulator then drives the robots there and applies the resource effects as they
arrive. The verification path drawn in the report is the resource planning tree's
(``mrta.core.solve.solve``) on the initial readings.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import msgspec
import numpy as np

from mrta.core import registry
from mrta.core.fleet import Fleet, fleet_of
from mrta.core.issue import describe
from mrta.core.loader import load_world
from mrta.core.robot_tree import RoboticPlanningTree
from mrta.core.solve import Solver, make_inference, report_json, solve
from mrta.core.world import World
from mrta.runtime import runlog
from mrta.runtime.pybullet_sim import PyBulletSimulator, Task, TaskStatus, load_scenario

HERE = Path(__file__).resolve().parent
# The paper's order of events: the Instrument Room first, then rooms 2..5.
ORDER = ("p1", "p2", "p3", "p4", "p5")
LABELS = {
    "p1": "(b) water short in p1, reservoir low: recycle at p6",
    "p2": "(c) excess water in p2 to p6 (robot fails)",
    "p3": "(e) water + reagent short in p3",
    "p4": "(f) excess water in p4 to p6",
    "p5": "(g) instruments short in p5",
}


def working_fleet(world: World, sim: PyBulletSimulator) -> Fleet:
    """The robots that still work, where they stand now (what the allocator should see)."""
    fleet = fleet_of(world)
    states = {r.id: r for r in sim.robots()}
    keep = [i for i, rid in enumerate(fleet.ids) if str(states[rid].status) != "failed"]
    return Fleet(
        ids=tuple(fleet.ids[i] for i in keep),
        classes=tuple(fleet.classes[i] for i in keep),
        positions=np.array([states[fleet.ids[i]].position for i in keep], dtype=float).reshape(-1, 2),
        speeds=fleet.speeds[keep],
        capability_names=fleet.capability_names,
        capabilities=fleet.capabilities[keep],
    )


def plan_repair(world: World, sim: PyBulletSimulator, region: str, label: str) -> Task | None:
    """Inference + robotic planning tree for ``region`` on the simulator's current readings."""
    tree = RoboticPlanningTree(world, registry.create("allocator", "ortools"), fleet=working_fleet(world, sim))
    solver = Solver(world, make_inference(world), tree)
    repair = solver.repair(sim.readings(), region)
    if repair is None:
        print(f"  no repair for {region}: {'; '.join(solver.failures)}", file=sys.stderr)
        return None
    record = repair.detail
    issue = describe(world, sim.readings(), region)
    assert issue is not None
    task = Task(
        region=region,
        issue=issue,
        visits=tuple(record.plan.visits),
        robots=tuple(record.plan.robot_ids),
        formula=record.formula,
        id=f"{region}-{len(sim.tasks()) + 1}",
    )
    print(
        f"  t={sim.time:6.1f}s {label}: {record.formula}  robots {', '.join(task.robots)}  visits {' -> '.join(task.visits)}"
    )
    return task


def run_story(out: Path, gui: bool = False, quiet: bool = False) -> runlog.RunLog:
    world = load_world(HERE / "world.toml")
    scenario = load_scenario(HERE / "scenario.toml", world)
    labels: dict[str, str] = {}
    with PyBulletSimulator(world, obstacles=scenario.obstacles, gui=gui, service_time=2.0) as sim:
        sim.schedule(scenario)
        sim.snapshot(out / "scene-start.png")
        rounds = 0
        while rounds < 20:
            rounds += 1
            broken = [r for r in ORDER if describe(world, sim.readings(), r) is not None]
            if not broken:
                before = sim.time
                sim.run()  # let pending scenario events (the disturbance) happen
                if sim.time == before or not any(describe(world, sim.readings(), r) for r in ORDER):
                    break
                continue
            region = broken[0]
            repeated = any(t.region == region for t in sim.tasks())
            label = f"(h) disturbance: {region} repaired again" if repeated else LABELS.get(region, f"repair {region}")
            task = plan_repair(world, sim, region, label)
            if task is None:
                break
            labels[task.id] = label
            outcome = sim.run_task(task, max_time=600)
            if outcome.status is TaskStatus.RUNNING:
                raise SystemExit(f"task {task.id} still running after 600 s of simulated time")
            while outcome.status is TaskStatus.INCOMPLETE and outcome.remainder and outcome.remainder.still_broken:
                rem = outcome.remainder
                print(
                    f"  t={sim.time:6.1f}s task {task.id} incomplete: {', '.join(rem.failed_robots)} failed, "
                    f"visits left {rem.visits_left}; {region} still {rem.still_broken}"
                )
                task = plan_repair(world, sim, region, "(d) reallocated remainder")
                if task is None:
                    break
                labels[task.id] = f"(d) remainder of {region} reallocated"
                outcome = sim.run_task(task, max_time=600)
        sim.snapshot(out / "scene-end.png")
        verification = report_json(solve(world))
        # Wall-clock timings differ on every run; without them the committed report/run.json
        # is exactly what this script writes (everything else is deterministic).
        verification.pop("timings", None)
        log = sim.run_log(verification=verification, snapshots=["scene-start.png", "scene-end.png"])
    tasks = [msgspec.structs.replace(t, label=labels.get(t.id, "")) for t in log.tasks]
    log = msgspec.structs.replace(log, tasks=tasks)
    if not quiet:
        final = log.samples[-1].readings
        ok = all(world.region(r).check_resource(final.get(r, {})) for r in ORDER)
        print(
            f"done at t={log.samples[-1].t:.1f}s: {len(tasks)} tasks, every room {'restored' if ok else 'NOT restored'}"
        )
    return log


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=HERE / "report", help="folder for run.json and the pictures")
    parser.add_argument("--gui", action="store_true", help="open a PyBullet window (needs a display)")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    log = run_story(args.out, gui=args.gui)
    path = runlog.save(log, args.out / "run.json")
    from mrta.runtime.recording.report import write_report

    pages = write_report(log, args.out, base=args.out)
    print(f"wrote {path} and {', '.join(p.name for p in pages)} in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
