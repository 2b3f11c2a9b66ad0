"""The offline loop on chemlab with the real Inference Module, checked independently."""

from __future__ import annotations

import itertools
import json
import math

import pytest

from mrta.core.check import check_report, rule_violations
from mrta.core.inference import Inference
from mrta.core.loader import apply_overrides
from mrta.core.solve import report_json, solve


@pytest.fixture(scope="module")
def doc():
    from mrta.core.loader import load_world

    from .conftest import CHEMLAB

    return report_json(solve(load_world(CHEMLAB)))


def test_each_repair_carries_enough_capability(doc, chemlab) -> None:
    assert doc["satisfied"] and len(doc["repairs"]) == 5
    for r in doc["repairs"]:
        for resource, amount in r["broken"].items():
            capability = chemlab.capability_for(resource)
            have = sum(a["capabilities"].get(capability, 0) for a in r["allocation"])
            assert have >= amount - 1e-9, (r["region"], capability)


def test_each_deficit_visits_a_supplier_before_the_destination(doc, chemlab) -> None:
    sources = {}
    for s in chemlab.suppliers:
        sources.setdefault(s.resource, set()).add(s.region)
    for c in chemlab.converters:
        sources.setdefault(c.output, set()).add(c.region)
    deficits = [r for r in doc["repairs"] if r["deficits"]]
    assert deficits
    for r in deficits:
        dest = r["visits"].index(r["region"])
        for resource in r["deficits"]:
            assert sources[resource] & set(r["visits"][:dest]), (r["region"], resource, r["visits"])


def test_watched_regions_end_within_thresholds(doc, chemlab) -> None:
    assert set(doc["thresholds"]) == {"p1", "p2", "p3", "p4", "p5"}
    for region in doc["thresholds"]:
        assert chemlab.region(region).check_resource(doc["final"][region]), region
    assert doc["final"]["p1"]["water"] >= 8 and doc["final"]["p2"]["water"] <= 10


def test_report_shape(doc) -> None:
    assert {n["stage"] for n in doc["path"]} == {"pre", "suf1", "suf2", "end"}
    assert set(doc["stages"]) == {"pre", "suf1", "suf2"}
    assert sorted(i for v in doc["stages"].values() for i in v) == list(range(len(doc["path"])))
    assert doc["cost"] == pytest.approx(sum(r["cost"] for r in doc["repairs"]) + len(doc["path"]) - 1)
    assert {"environment", "inference", "allocation", "execution", "total"} <= set(doc["timings"])


def test_independent_check_accepts_the_report(doc, chemlab) -> None:
    assert check_report(chemlab, doc) == []


@pytest.mark.parametrize(
    ("mutate", "expected"),
    [
        (lambda r: r.update(visits=list(reversed(r["visits"]))), "do not satisfy"),
        (lambda r: r.update(visits=[v for v in r["visits"] if v != r["region"]]), "never reach the broken region"),
        (lambda r: r.update(allocation=r["allocation"][:0]), "no robots allocated"),
        (lambda r: r.update(required={c: 1e6 for c in r["required"]}), "< required"),
        (lambda r: r.update(formula="F(p1 &"), "does not parse"),
        (lambda r: r.update(visits=[*r["visits"], "p99"]), "regions this site does not have"),
    ],
)
def test_independent_check_catches_a_broken_repair(doc, chemlab, mutate, expected) -> None:
    repair = json.loads(json.dumps(doc["repairs"][0]))
    mutate(repair)
    failures = check_report(chemlab, dict(doc, repairs=[repair]))
    assert any(expected in f for f in failures), failures


def test_independent_check_catches_final_readings_and_verdict(doc, chemlab) -> None:
    final = json.loads(json.dumps(doc["final"]))
    final["p1"]["water"] = 0.0
    failures = check_report(chemlab, dict(doc, final=final, satisfied=False))
    assert any("p1.water ends at 0.0, below" in f for f in failures)
    assert any("not verified" in f for f in failures)


def test_independent_check_enforces_site_rules() -> None:
    from mrta.core.loader import load_world

    from .conftest import WAREHOUSE

    world = load_world(WAREHOUSE)  # rule: the key cabinet p6 before entering the storeroom p5
    assert rule_violations(world, ["p6", "p5", "p3"], []) == []
    assert rule_violations(world, ["p3", "p8"], []) == []  # never enters the storeroom: not bound
    assert rule_violations(world, ["p5", "p6", "p3"], []) == ["enters p5 without visiting p6 first"]


def test_independent_check_binds_fetching_rules_only_to_runs_that_fetch(chemlab) -> None:
    import msgspec

    from mrta.core.world import OrderingRule

    world = msgspec.structs.replace(chemlab, rules=[OrderingRule(visit="p6", before_fetching="water")])
    fetch = [{"from": "p7", "to": "p1", "resource": "water", "amount": 4.0}]
    assert rule_violations(world, ["p6", "p7", "p1"], fetch) == []
    assert rule_violations(world, ["p7", "p1"], []) == []  # nothing fetched: the rule does not bind
    assert rule_violations(world, ["p7", "p1", "p6"], fetch) == ["fetches water without visiting p6 first"]


def test_independent_check_reads_a_fetching_rule_as_the_weak_until_from_the_first_visit() -> None:
    # fuelfarm -> office -> fuelfarm -> drill: the rule region comes before the last visit to
    # the source, not before the first; !fuelfarm W office does not hold.
    from mrta.core.loader import world_from_dict

    world = world_from_dict(
        {
            "site": {"name": "mine"},
            "environment": {"ltl": "GF pi1", "propositions": {"pi1": "drill"}},
            "resources": [{"name": "fuel", "unit": "L"}],
            "regions": [
                {"id": "drill", "center": [10.0, 0.0], "resources": {"fuel": 0.0}, "thresholds": {"fuel": 5.0}},
                {"id": "fuelfarm", "center": [0.0, 10.0], "resources": {"fuel": 50.0}},
                {"id": "office", "center": [0.0, 0.0]},
            ],
            "suppliers": [{"region": "fuelfarm", "resource": "fuel"}],
            "rules": [{"visit": "office", "before_fetching": "fuel"}],
            "robots": [{"id": "t1", "position": [0.0, 0.0], "capabilities": {"carry_fuel": 5.0}}],
        }
    )
    fetch = [{"from": "fuelfarm", "to": "fleet", "resource": "fuel", "amount": 5.0}]
    broken = rule_violations(world, ["fuelfarm", "office", "fuelfarm", "drill"], fetch)
    assert broken == ["fetches fuel without visiting office first"]
    assert rule_violations(world, ["office", "fuelfarm", "drill"], fetch) == []


def test_solve_check_on_the_command_line(cli) -> None:
    from .conftest import CHEMLAB, WAREHOUSE

    for world in (CHEMLAB, WAREHOUSE):
        result = cli("solve", str(world), "--check")
        assert result.code == 0, result.out + result.err
        assert "repairs re-checked, 0 failures" in result.out
    result = cli("solve", str(CHEMLAB), "--check", "--json")
    assert result.code == 0 and json.loads(result.out)["satisfied"]  # stdout stays one JSON document
    assert "0 failures" in result.err


def test_allocation_infeasibility_is_fed_back_to_inference(chemlab) -> None:
    world = apply_overrides(chemlab, ["p1.water=0"], ["p1.water=30"])  # 30 L: the site has it, the fleet carries 15
    calls = []

    class Recording(Inference):
        def infer(self, state, region, feedback=(), rejected=()):
            calls.append((region, tuple(feedback), tuple(rejected)))
            return super().infer(state, region, feedback=feedback, rejected=rejected)

    # The repair of p1 with the site as it starts (on the search's path, earlier repairs may
    # already have used the suppliers' water, and inference then gives up before allocating).
    from mrta.core import registry
    from mrta.core.robot_tree import RoboticPlanningTree
    from mrta.core.solve import Solver

    solver = Solver(world, Recording(world), RoboticPlanningTree(world, registry.create("allocator", "ortools")), 1)
    assert solver.repair(world.initial_state(), "p1") is None
    report = solve(world, inference=Recording(world), allocation_retries=1)
    assert not report.satisfied
    retried = [c for c in calls if c[0] == "p1" and c[1]]
    assert retried, calls
    assert "allocation infeasible" in retried[0][1][0]
    assert "needs carry_water 30, the fleet has 15" in retried[0][1][0]
    assert retried[0][2]  # the rejected formula goes along
    assert any("p1" in f for f in report.failures)


def test_cli_solve_json_and_text(cli) -> None:
    out = cli("solve", "examples/chemlab", "--json")
    assert out.code == 0, out.err
    assert json.loads(out.out)["satisfied"] is True
    text = cli("solve", "examples/chemlab", "--allocator", "greedy")
    assert text.code == 0 and "repair 1" in text.out and "timings" in text.out and "satisfied" in text.out


def _hop(a, b) -> float:
    return math.dist(a, b)


def test_each_repair_allocates_from_where_earlier_repairs_left_the_robots(doc, chemlab) -> None:
    """Alg. 1 line 9: the Robot Module returns the updated robot system; costs (10)–(11) follow."""
    home = {r.id: tuple(r.position) for r in chemlab.robots}
    speed = {r.id: r.speed for r in chemlab.robots}
    where: dict[str, str] = {}  # robot id -> region it stands at after the earlier repairs
    moved_before = False
    for r in doc["repairs"]:
        visits = r["visits"]
        starts = {}
        for a in r["allocation"]:
            rid = a["robot"]
            assert a["from"] == where.get(rid, "home"), (r["region"], rid)
            expected = chemlab.region(where[rid]).center if rid in where else home[rid]
            assert a["start"] == pytest.approx(list(expected))
            starts[rid] = tuple(a["start"])
            moved_before = moved_before or rid in where
        # (10)–(11): the slowest robot's first leg from where it stands, then the team's hops.
        first = max(_hop(starts[rid], chemlab.region(visits[0]).center) / speed[rid] for rid in starts)
        slowest = min(speed[rid] for rid in starts)
        hops = sum(
            _hop(chemlab.region(a).center, chemlab.region(b).center) / slowest for a, b in itertools.pairwise(visits)
        )
        assert r["cost"] == pytest.approx(first + hops, abs=1e-5), r["region"]
        for rid in starts:
            where[rid] = visits[-1]  # the allocated robots stand at the last region visited
    assert moved_before  # on chemlab some repair does reuse a robot an earlier one moved


def test_a_robot_left_at_p6_is_the_nearest_for_p6_work(chemlab) -> None:
    from mrta.core import registry
    from mrta.core.robot_tree import RoboticPlanningTree

    tree = RoboticPlanningTree(chemlab, registry.create("allocator", "ortools"))
    r7 = tree.fleet.ids.index("r7")
    home = tree.plan("F(p6 & F p1)", {"carry_water": 4.0})
    assert home.robot_ids == ("r1",) and home.starts == ("home",)  # from home r1 is closer to p6
    there = tree.plan("F(p6 & F p1)", {"carry_water": 4.0}, positions=((r7, "p6"),))
    assert there.robot_ids == ("r7",) and there.starts == ("p6",) and there.start_points == ((2.0, 3.0),)
    assert there.objective == pytest.approx(0.0)
    assert there.cost == pytest.approx(6.0)  # no first leg, then p6 -> p1 at speed 1
    assert there.cost < home.cost and there.moved == ((r7, "p1"),)
    # The memo did not answer for the other positions: the second plan solved its own ILP(s).
    assert tree.stats.ilp_solved >= 2 and tree.stats.ilp_memo_hits == 0


def test_the_repair_memo_never_answers_for_other_positions(chemlab) -> None:
    from mrta.core import registry
    from mrta.core.resource_tree import ResourcePlanningTree
    from mrta.core.robot_tree import RoboticPlanningTree
    from mrta.core.solve import Solver, make_inference

    robot_tree = RoboticPlanningTree(chemlab, registry.create("allocator", "ortools"))
    solver = Solver(chemlab, make_inference(chemlab), robot_tree)
    tree = ResourcePlanningTree(chemlab, repair=solver.repair)
    r5 = robot_tree.fleet.ids.index("r5")
    at_home = tree.search()
    calls = tree.stats.repair_calls
    moved = tree.search(positions=((r5, "p1"),))  # the instrument handler already stands at p1
    assert tree.stats.repair_calls > calls

    def p5(plan):
        (record,) = [r.detail for r in plan.repairs if r.region == "p5"]
        return record

    before, after = p5(at_home), p5(moved)
    assert before.plan.robot_ids == after.plan.robot_ids == ("r5",)
    assert before.positions == () and after.positions == ((r5, "p1"),) and after.plan.starts == ("p1",)
    p1, p5c = chemlab.region("p1").center, chemlab.region("p5").center
    assert after.cost == pytest.approx(_hop(p1, p5c) / 0.8) and after.cost < before.cost
    calls = tree.stats.repair_calls
    assert tree.search().cost == at_home.cost and tree.stats.repair_calls == calls  # home again: the memo


# --- one meaning of "verified" (core/verdict.py), for solve and the live monitor ----------


def _chemlab_with(ltl: str, sets=()):
    from mrta.core.loader import world_from_toml

    from .conftest import CHEMLAB

    text = CHEMLAB.read_text().replace('ltl = "GF pi1 & GF pi2 & GF pi3 & GF pi4 & GF pi5"', f'ltl = "{ltl}"')
    world = world_from_toml(text, "chemlab-ltl")
    return apply_overrides(world, list(sets)) if sets else world


def test_a_region_the_verified_run_never_inspects_does_not_decide_solve_or_run(cli, tmp_path) -> None:
    # G(pi1 -> F pi2) & GF pi3 holds without ever inspecting p1: p1's shortage is noted, not a failure.
    import time

    from mrta.runtime import messages as m
    from mrta.runtime.bus import MemoryHub

    from .test_processes import Tap, build, running

    world = _chemlab_with("G(pi1 -> F pi2) & GF pi3", ["p3.water=16", "p3.reagent=16"])
    report = solve(world)
    doc = report_json(report)
    assert report.satisfied and doc["satisfied"] and not doc["failures"] and not doc["repairs"]
    assert "p1" in doc["unrequired"] and set(doc["thresholds"]) == {"p3"}
    assert check_report(world, doc) == []
    hub = MemoryHub()
    tap = Tap(hub, world.site.name)
    with running(build("monitor", world, hub, republish=60.0)):
        state = tap.wait(lambda x: isinstance(x, m.VerificationState))
        time.sleep(0.2)
        assert state.verified, state  # the monitor (mrta run) says the same on the same readings
    path = tmp_path / "world.toml"
    from .conftest import CHEMLAB

    path.write_text(
        CHEMLAB.read_text().replace("GF pi1 & GF pi2 & GF pi3 & GF pi4 & GF pi5", "G(pi1 -> F pi2) & GF pi3")
    )
    out = cli("solve", str(path))
    assert out.code == 0 and "never inspects it" in out.out and out.out.rstrip().endswith("satisfied"), out.out


def test_not_satisfied_always_says_why() -> None:
    # One region at a time: no run inspects p2 at every step and p1, p3 infinitely often.
    report = solve(_chemlab_with("GF pi1 & GF pi3 & G pi2"))
    assert not report.satisfied
    assert any("no accepting run" in f for f in report_json(report)["failures"])
    # A region on every run that cannot be restored is named, with the reason.
    stuck = solve(_chemlab_with("GF pi1", ["p7.water=0", "p6.wastewater=0"]))
    failures = report_json(stuck)["failures"]
    assert not stuck.satisfied and any("p1" in f for f in failures), failures
