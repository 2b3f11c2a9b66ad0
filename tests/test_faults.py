"""The fault matrix of issue 9: each fault injected at the first plan of a real chemlab run.

Every row starts ``mrta run examples/chemlab --until-verified`` (its own router, the
supervisor and the four processes, each an OS process), injects one fault when the
allocator logs its first plan, and asserts that the run still ends verified, with the
final readings of a fault-free run (the chemlab ends exactly at its thresholds, so a
second repair of any region shows), every region repaired once or sent to the fail-safe.
``sigkill-run`` asserts instead that no child of the killed ``mrta run`` is left.
The harness is ``mrta.runtime.bench.faults`` (also behind ``mrta bench faults``).
"""

from __future__ import annotations

import pytest

from mrta.runtime.bench import faults as fault_bench

pytestmark = [pytest.mark.slow, pytest.mark.integration]


@pytest.fixture(scope="module")
def baseline() -> fault_bench.Outcome:
    outcome = fault_bench.run_once(None)
    assert outcome.verified, outcome.tail()
    return outcome


@pytest.fixture(scope="module")
def broken() -> set[str]:
    return fault_bench.broken_regions()


@pytest.mark.parametrize("name", list(fault_bench.FAULTS))
def test_the_run_survives(name: str, baseline: fault_bench.Outcome, broken: set[str]) -> None:
    outcome = fault_bench.run_once(fault_bench.FAULTS[name])
    assert outcome.injected, outcome.tail()
    found = fault_bench.problems(outcome, baseline, broken)
    assert not found, "\n".join([*found, "--- last lines of mrta run ---", outcome.tail()])


def test_a_summary_with_a_second_repair_is_caught(baseline: fault_bench.Outcome, broken: set[str]) -> None:
    # The checks can fail: a repeated repair and changed readings are both reported.
    twice = fault_bench.Outcome("sigkill-monitor", 0, True, True, final={**baseline.final, "p1": {"water": 13.0}})
    twice.completed = {**baseline.completed, "p1": 2}
    found = fault_bench.problems(twice, baseline, broken)
    assert any("differ" in f for f in found) and any("twice" in f for f in found)
    still_broken = {**baseline.final, "p3": {"water": 8.0, "reagent": 8.0}}
    lost = fault_bench.Outcome("sigkill-sim", 1, False, True, final=still_broken, completed={"p1": 1})
    assert fault_bench.problems(lost, baseline, broken)
    assert lost.lost(broken, baseline) == 1 and lost.lost(broken) == len(broken) - 1
