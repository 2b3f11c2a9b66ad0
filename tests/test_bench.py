"""``mrta bench`` smoke test on the smallest points (never asserting on wall time)."""

from __future__ import annotations

import json

import pytest

from mrta.runtime.bench import paper


def test_bench_smallest_points_json(cli) -> None:
    out = cli("bench", "robots", "--points", "6", "--repeat", "1", "--json")
    assert out.code == 0, out.err
    (point,) = json.loads(out.out)["points"]
    assert point["sweep"] == "robots" and point["size"] == 6
    assert point["paper_s"] == 2.638 and point["satisfied"] and point["repairs"] >= 1
    assert point["median_s"] > 0 and point["speedup"] > 0


def test_bench_table_and_monolithic_baseline(cli) -> None:
    out = cli("bench", "regions", "--points", "1", "--repeat", "1", "--baseline", "monolithic")
    assert out.code == 0, out.err
    assert "regions" in out.out and "0.330" in out.out and "monolithic" in out.out


def test_generated_worlds_break_what_the_paper_says() -> None:
    assert paper.robots_world(60).robot_count == 60
    w = paper.resources_world(20)
    assert len(w.region("p7").violations()) == 20 and w.robot_count == 30
    assert [r for r in ("p1", "p2", "p3") if paper.regions_world(3).region(r).violations()] == ["p1", "p2", "p3"]


def test_real_valued_robots_sweep_goes_through_the_ilp():
    import numpy as np

    from mrta.core.fleet import fleet_of
    from mrta.runtime.bench import paper

    world = paper.robots_world(60, integer=False)
    caps = fleet_of(world).capabilities
    assert not np.allclose(caps, np.round(caps))  # no whole numbers, hence no classes of alike robots
    point = paper.run_point("robots-real", 60, repeat=1, memory=False)
    assert point.satisfied
    assert point.paper == paper.PAPER["robots"][60]
    assert point.ilps > 0
    # Each repair's allocation went to the solver, not to the exact class enumeration
    # (which whole-number fleets take) nor to the trivial "nothing needed" answer.
    from mrta.core.solve import solve

    solvers = {record.plan.solver for record in solve(world).repairs}
    assert solvers and not any(s.endswith((":exact-classes", ":trivial")) for s in solvers), solvers


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.timeout(120)
def test_latency_benchmark_runs_end_to_end_over_a_real_router():
    from mrta.runtime.bench import latency as latency_bench

    result = latency_bench.run(20)
    assert result["n"] == 20
    assert 0 < result["median_ms"] <= result["p99_ms"] <= result["max_ms"]
