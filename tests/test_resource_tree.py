"""Tree^M (Alg. 1): Example 2's partition, the three pruning rules, cost (2), branch-local repairs."""

from __future__ import annotations

import pytest

from mrta.core.loader import apply_overrides
from mrta.core.resource_tree import Repair, ResourcePlanningTree, assume_restored, next_stage, partition


def test_example_2_stage_partition(chemlab) -> None:
    ok = apply_overrides(chemlab, ["p1.water=9", "p2.water=5"])
    tree = ResourcePlanningTree(ok, formula="GF pi1 & GF pi2", suffix_cycles=2)
    plan = tree.search()
    assert plan.satisfied and len(plan.path) == 7
    assert plan.stages == {"pre": [0, 1, 2], "suf1": [3, 4], "suf2": [5, 6]}
    assert [n.stage for n in plan.path] == ["pre", "pre", "suf1", "suf1", "suf2", "suf2", "end"]
    accepting = tree.automaton.accepting
    assert plan.path[2].state in accepting and plan.path[-1].state in accepting  # prefix reaches acceptance
    for stage in ("suf1", "suf2"):  # each suffix cycle inspects both regions
        regions = {plan.path[i].region for i in plan.stages[stage]}
        assert regions == {"p1", "p2"}
    assert plan.cost == pytest.approx(6 * ok.environment.verification_cost)  # (2) with nothing broken
    assert plan.repairs == ()


def test_stage_rule_and_partition_helpers() -> None:
    assert [next_stage(g, True, 2) for g in range(4)] == [1, 2, 3, 3]
    assert next_stage(1, False, 2) == 1
    assert partition([0, 0, 1, 2], 2) == {"pre": [0, 1, 2], "suf1": [3], "suf2": []}


def test_pruning_rules_all_fire_and_no_state_repeats_in_a_stage(chemlab) -> None:
    tree = ResourcePlanningTree(chemlab, repair=assume_restored(chemlab, 2.0))
    plan = tree.search()
    assert plan.satisfied
    assert tree.stats.pruned_repeated > 0  # (iii)
    assert tree.stats.pruned_cost > 0  # (i)
    assert plan.path[-1].stage == "end" and sum(n.stage == "end" for n in plan.path) == 1  # (ii)
    for stage in ("pre", "suf1", "suf2"):
        states = [n.state for n in plan.path if n.stage == stage]
        assert len(states) == len(set(states))


def test_cost_accumulates_verification_and_repair_costs(chemlab) -> None:
    tree = ResourcePlanningTree(chemlab, repair=assume_restored(chemlab, 10.0), verification_cost=0.5)
    plan = tree.search()
    steps = len(plan.path) - 1
    assert len(plan.repairs) == 5  # p1..p5 all broken, each repaired once on the branch
    assert plan.cost == pytest.approx(steps * 0.5 + 5 * 10.0)
    costs = [n.cost for n in plan.path]
    assert costs == sorted(costs)


def test_repairs_memoised_and_local_to_the_branch(chemlab) -> None:
    calls: list[str] = []

    def repair(state, region):
        calls.append(region)
        return assume_restored(chemlab, 1.0)(state, region)

    tree = ResourcePlanningTree(chemlab, repair=repair)
    before = chemlab.initial_state()
    plan = tree.search(before)
    assert before == chemlab.initial_state()  # the caller's state is never touched
    assert len(calls) == len(set(calls)) == 5  # same region, same values: asked once
    assert plan.final["p1"]["water"] == 8.0 and plan.final["p2"]["water"] == 10.0
    # Repairs run at expansion, so one search asks each once; a second search is all memo.
    assert tree.stats.repair_calls == 5
    again = tree.search(before)
    assert len(calls) == 5 and tree.stats.repair_memo_hits >= 5
    assert again.cost == plan.cost


def test_pending_mode_reports_the_violations_on_the_path(chemlab) -> None:
    plan = ResourcePlanningTree(chemlab, repair=assume_restored(chemlab, 3.0)).search()
    pending = plan.violations
    assert all(r.pending for _, r in pending)
    assert {r.region for _, r in pending} == {"p1", "p2", "p3", "p4", "p5"}
    for index, repair in pending:
        assert plan.path[index].region == repair.region


def test_without_repairs_a_broken_site_is_not_satisfied(chemlab) -> None:
    plan = ResourcePlanningTree(chemlab).search()
    assert not plan.satisfied and plan.failures


def test_unrepairable_region_prunes_the_branch(chemlab) -> None:
    def repair(state, region):
        if region == "p3":
            return None
        return assume_restored(chemlab, 1.0)(state, region)

    tree = ResourcePlanningTree(chemlab, repair=repair)
    assert not tree.search().satisfied and tree.stats.pruned_unrepaired > 0

    def bad(state, region):
        return Repair(region=region, cost=1.0, changes={})  # claims a repair but restores nothing

    assert not ResourcePlanningTree(chemlab, repair=bad).search().satisfied


def test_robot_positions_follow_the_branch_and_key_the_memo(chemlab) -> None:
    """Alg. 1 line 9: a repair starts from where earlier repairs on *its* branch left the robots."""
    import dataclasses

    from mrta.core.resource_tree import involved_key

    calls: list[tuple[object, tuple[tuple[int, str], ...]]] = []

    def repair(state, region, positions):
        calls.append((involved_key(chemlab, state, region), positions))
        base = assume_restored(chemlab, 1.0)(state, region)
        assert base is not None
        robot = int(region[1:])  # the repair at p<k> sends robot k there
        return dataclasses.replace(base, pending=False, detail=positions, moved=((robot, region),))

    tree = ResourcePlanningTree(chemlab, repair=repair)
    assert tree.repair_reads_positions
    plan = tree.search()
    assert plan.satisfied and len(plan.repairs) == 5
    where: dict[int, str] = {}
    for r in plan.repairs:  # along the chosen branch, each repair sees the earlier repairs' moves
        assert r.detail == tuple(sorted(where.items()))
        where.update(r.moved)
    assert plan.positions == tuple(sorted(where.items())) and len(where) == 5
    # Siblings are independent: a repair asked with the fleet at home is a child of the root
    # (repairs run at expansion, so only the root children that get popped are repaired).
    home = {key[0] for key, positions in calls if positions == ()}
    assert plan.repairs[0].region in home
    first = plan.path[plan.repaired_at[0]]
    assert all(n.region is None for n in plan.path[1 : plan.repaired_at[0]]) and first.region in home
    # Never twice for the same positions (memo keyed on them: see the next test for a
    # region asked again with the robots standing elsewhere).
    assert len(calls) == len(set(calls))
    assert tree.stats.repair_calls == len(calls)


def test_searches_from_given_positions_never_share_memo_entries(chemlab) -> None:
    seen: list[tuple[tuple[int, str], ...]] = []

    def repair(state, region, positions):
        seen.append(positions)
        return assume_restored(chemlab, 1.0)(state, region)

    tree = ResourcePlanningTree(chemlab, repair=repair)
    tree.search()
    first = len(seen)
    tree.search(positions=((0, "p6"),))  # same resources, r1 standing at p6: asked afresh
    assert len(seen) > first and all(p == ((0, "p6"),) for p in seen[first:])
    again = len(seen)
    tree.search()  # back home: everything from the memo
    assert len(seen) == again
