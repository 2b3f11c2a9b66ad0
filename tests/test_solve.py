"""The offline loop on chemlab with the real Inference Module, checked independently."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from mrta.core.inference import Inference
from mrta.core.loader import apply_overrides
from mrta.core.solve import report_json, solve

CHECKER = Path("/work/shared/tools/check_solve.py")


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


def test_independent_checker_accepts_the_json(doc, python) -> None:
    done = subprocess.run([python, str(CHECKER)], input=json.dumps(doc), capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stdout + done.stderr
    broken = dict(doc, repairs=[dict(doc["repairs"][0], visits=list(reversed(doc["repairs"][0]["visits"])))])
    done = subprocess.run([python, str(CHECKER)], input=json.dumps(broken), capture_output=True, text=True, timeout=60)
    assert done.returncode == 1  # the checker can fail: reversed visits violate the formula


def test_allocation_infeasibility_is_fed_back_to_inference(chemlab) -> None:
    world = apply_overrides(chemlab, ["p1.water=0"], ["p1.water=30"])  # 30 L: the site has it, the fleet carries 15
    calls = []

    class Recording(Inference):
        def infer(self, state, region, feedback=(), rejected=()):
            calls.append((region, tuple(feedback), tuple(rejected)))
            return super().infer(state, region, feedback=feedback, rejected=rejected)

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
