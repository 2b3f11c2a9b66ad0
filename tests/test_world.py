"""World model: loading, CheckResource (1), fleets, overrides, and every bad input a user can write."""

from __future__ import annotations

from pathlib import Path

import pytest

from mrta.core.errors import OverrideError, WorldError
from mrta.core.fleet import fleet_of
from mrta.core.loader import apply_overrides, load_world, world_from_toml

from .conftest import CHEMLAB, WAREHOUSE

CHEMLAB_TEXT = CHEMLAB.read_text()


def test_chemlab_loads_with_paper_numbering(chemlab):
    names = {r.id: r.name for r in chemlab.regions}
    assert names["p1"] == "Instrument Room"
    assert names["p2"] == "Reagent Preparation Room"
    assert names["p3"] == "Main Laboratory"
    assert names["p4"] == "Analytical Chemistry Laboratory"
    assert names["p5"] == "Organic Chemistry Laboratory"
    assert names["p6"] == "Wastewater Treatment Area"
    assert names["p7"] == "Water Reservoir"
    assert chemlab.standby_region is not None
    assert chemlab.environment.propositions == {f"pi{i}": f"p{i}" for i in range(1, 6)}
    assert chemlab.capability_for("water") == "carry_water"


def test_check_resource_follows_the_sign_convention_of_equation_1(chemlab):
    p1 = chemlab.region("p1")  # water >= 8, holds 3
    assert not p1.check_resource()
    assert p1.violations() == {"water": 5.0}
    assert p1.check_resource({"water": 8.0})
    p2 = chemlab.region("p2")  # water <= 10, holds 14
    assert p2.violations() == {"water": -4.0}
    assert p2.check_resource({"water": 10.0, "reagent": 1})
    p7 = chemlab.region("p7")  # no thresholds at all
    assert p7.check_resource({"water": 0.0})


def test_zero_threshold_means_no_requirement():
    world = world_from_toml(
        CHEMLAB_TEXT.replace("thresholds = { instruments = 4 }", "thresholds = { instruments = 0 }")
    )
    assert world.region("p5").check_resource()


def test_fleet_arrays_cover_every_robot_and_capability(chemlab):
    fleet = fleet_of(chemlab)
    assert len(fleet) == 7
    assert fleet.column("carry_water").sum() == 15.0
    assert fleet.capabilities_of(fleet.ids.index("r6")) == {
        "carry_water": 3.0,
        "carry_reagent": 4.0,
        "carry_instruments": 2.0,
    }
    assert fleet_of(chemlab) is fleet  # built once per world


def test_generated_fleets_are_seeded_and_reproducible():
    a, b = fleet_of(load_world(WAREHOUSE)), fleet_of(load_world(WAREHOUSE))
    assert len(a) == 46
    assert a.ids == b.ids
    assert (a.capabilities == b.capabilities).all()
    assert (a.positions == b.positions).all()
    lo, hi = a.column("carry_parcels")[:40].min(), a.column("carry_parcels")[:40].max()
    assert 3 <= lo <= hi <= 8


def test_includes_merge_arrays(tmp_path: Path):
    main = CHEMLAB_TEXT.replace("[site]", 'include = ["more.toml"]\n\n[site]', 1)
    (tmp_path / "world.toml").write_text(main)
    (tmp_path / "more.toml").write_text(
        '[[robots]]\nid = "extra"\nposition = [0.0, 0.0]\ncapabilities = { carry_water = 1.0 }\n'
    )
    world = load_world(tmp_path)
    assert "extra" in fleet_of(world).ids


def test_overrides_replace_readings_and_thresholds(chemlab):
    world = apply_overrides(chemlab, ["p4.reagent=1"], ["p4.water=0"])
    assert world.region("p4").resources["reagent"] == 1
    assert world.region("p4").violations() == {"reagent": 4.0}


@pytest.mark.parametrize(
    ("sets", "thresholds", "message"),
    [
        (["p4.reagent"], [], "expected REGION.RESOURCE=VALUE"),
        (["p99.water=1"], [], "unknown region 'p99'"),
        (["p1.gold=1"], [], "unknown resource 'gold'"),
        (["p1.water=abc"], [], "'abc' is not a number"),
        ([], ["p7.reagent=3"], "p7 holds no reagent"),
    ],
)
def test_bad_overrides_say_what_is_wrong(chemlab, sets, thresholds, message):
    with pytest.raises(OverrideError, match=message):
        apply_overrides(chemlab, sets, thresholds)


# --- bad input: each case exits 2 from `mrta world check` with a precise message ---------------

BAD_INPUTS = {
    "unknown key": (("speed = 1.2", "sped = 1.2"), "robots[0].sped: unknown key 'sped'"),
    "wrong type": (("center = [2.0, 9.0]", 'center = "north"'), "regions[1].center: expected `array`, got `str`"),
    "threshold on a resource the region cannot hold": (
        ("thresholds = { instruments = 4 }", "thresholds = { instruments = 4, wastewater = 1 }"),
        "regions[5] (p5).thresholds.wastewater: threshold on 'wastewater', which the region cannot hold",
    ),
    "proposition bound to a missing region": (
        ('pi5 = "p5" }', 'pi5 = "p42" }'),
        "environment.propositions.pi5: bound to unknown region 'p42'",
    ),
    "LTL that does not parse": (
        ('ltl = "GF pi1 & GF pi2 & GF pi3 & GF pi4 & GF pi5"', 'ltl = "GF pi1 & (GF pi2"'),
        "environment.ltl: cannot parse",
    ),
    "LTL naming unknown propositions": (
        ('ltl = "GF pi1 & GF pi2 & GF pi3 & GF pi4 & GF pi5"', 'ltl = "GF pi1 & GF pi9"'),
        "environment.ltl: 'GF pi1 & GF pi9' names unknown proposition pi9",
    ),
    "duplicate region id": (('id = "p7"', 'id = "p6"'), "regions[7].id: duplicate id 'p6'"),
    "duplicate robot id": (('id = "r2"', 'id = "r1"'), "robots[1].id: duplicate id 'r1'"),
    "negative capability": (
        ("capabilities = { carry_water = 4.0 }", "capabilities = { carry_water = -4.0 }"),
        "robots[0] (r1).capabilities.carry_water: capability -4.0 is negative",
    ),
    "unknown capability": (
        ("capabilities = { carry_water = 4.0 }", "capabilities = { carry_beer = 4.0 }"),
        "no resource is moved by 'carry_beer'",
    ),
    "supplier of a missing region": (('region = "p7"', 'region = "p77"'), "suppliers[0].region: unknown region 'p77'"),
    "not TOML at all": (("[site]", "[site"), "not valid TOML"),
    "missing required key": (
        ('ltl = "GF pi1 & GF pi2 & GF pi3 & GF pi4 & GF pi5"\n', ""),
        "environment.ltl: required key",
    ),
    "negative amount": (("resources = { water = 4.0 }", "resources = { water = -4.0 }"), "amount -4.0 is negative"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_world_exits_2_with_a_message_naming_file_and_field(case, tmp_path: Path, cli):
    (old, new), message = BAD_INPUTS[case]
    assert old in CHEMLAB_TEXT, f"test fixture out of date: {old!r}"
    file = tmp_path / "bad.toml"
    file.write_text(CHEMLAB_TEXT.replace(old, new, 1))
    result = cli("world", "check", str(file))
    assert result.code == 2
    assert result.out == ""
    assert str(file) in result.err
    assert message in result.err
    assert "Traceback" not in result.err
    with pytest.raises(WorldError):
        load_world(file)


def test_valid_world_check_prints_a_summary_and_exits_0(cli):
    result = cli("world", "check", str(CHEMLAB))
    assert result.code == 0, result.err
    assert "Instrument Room" in result.out
    assert "BROKEN: water short by 5" in result.out
    assert "7 (3 water_carrier" in result.out
    assert len(result.out.splitlines()) < 40  # one screen


def test_missing_file_and_usage_errors_exit_2(cli, tmp_path: Path):
    assert cli("world", "check", str(tmp_path / "nope.toml")).code == 2
    assert cli("world", "check").code == 2
    assert cli("world", "check", str(CHEMLAB), "--set", "p1.water").code == 2


def test_obstacle_over_a_region_centre_is_rejected(tmp_path: Path, cli):
    file = tmp_path / "walls.toml"
    file.write_text(CHEMLAB_TEXT + '\n[[obstacles]]\nname = "crate"\nmin = [1.0, 8.0]\nmax = [3.0, 10.0]\n')
    result = cli("world", "check", str(file))
    assert result.code == 2
    assert "obstacles[4]: covers the centre of region p1" in result.err


# --- a site that loads but cannot work (core/world_check.py) -------------------------------


def test_world_check_refuses_an_environment_ltl_with_no_run_one_region_at_a_time(tmp_path: Path, cli):
    file = tmp_path / "unsat.toml"
    file.write_text(CHEMLAB_TEXT.replace("GF pi1 & GF pi2 & GF pi3 & GF pi4 & GF pi5", "GF pi1 & GF pi3 & G pi2"))
    result = cli("world", "check", str(file))
    assert result.code == 2 and result.out == ""
    assert f"{file}: environment.ltl:" in result.err and "no accepting run" in result.err
    assert "Traceback" not in result.err


def test_world_check_refuses_a_threshold_no_robot_can_carry(tmp_path: Path, cli):
    import re

    file = tmp_path / "noinstruments.toml"
    file.write_text(re.sub(r"\[\[robots\]\]\nid = \"r[56]\"\n(?:[^\[\n].*\n)*", "", CHEMLAB_TEXT))
    result = cli("world", "check", str(file))
    assert result.code == 2 and result.out == ""
    assert f"{file}: regions[5] (p5).thresholds.instruments: no robot can carry instruments" in result.err


def test_world_check_warns_where_no_supplier_can_reach_a_threshold(tmp_path: Path, cli):
    block = '[[suppliers]]\nregion = "p2"\nresource = "reagent"\n'
    assert block in CHEMLAB_TEXT
    file = tmp_path / "noreagent.toml"
    file.write_text(CHEMLAB_TEXT.replace(block, '[[suppliers]]\nregion = "p2"\nresource = "water"\n'))
    result = cli("world", "check", str(file))
    assert result.code == 0, result.err
    assert "regions[3] (p3).thresholds.reagent: no supplier or converter of reagent" in result.out
    short = cli("world", "check", str(CHEMLAB), "--threshold", "p1.water=60")
    assert short.code == 0 and "can give only 36 L now" in short.out
