"""Bad values never enter: NaN, ±inf, negative amounts and absurd magnitudes are refused at
every boundary (site file, command line, sensor API, bus decoder, simulator)."""

from __future__ import annotations

import math
import re
import time

import pytest

from mrta.core.errors import BadValueError, WorldError
from mrta.core.loader import world_from_toml
from mrta.core.world import MAX_MAGNITUDE, value_problem
from mrta.runtime import messages as m
from mrta.runtime.bus import MemoryBus, MemoryHub
from mrta.runtime.sensor import Sensor

from .conftest import CHEMLAB

CHEMLAB_TEXT = CHEMLAB.read_text()
NAN, INF = float("nan"), float("inf")


@pytest.mark.parametrize(
    ("value", "non_negative", "refused"),
    [
        (NAN, False, True),
        (INF, False, True),
        (-INF, False, True),
        (1e308, False, True),
        (-MAX_MAGNITUDE * 10, False, True),
        (-1.0, True, True),
        (-1.0, False, False),
        (0.0, True, False),
        (MAX_MAGNITUDE, True, False),
        (7, True, False),
    ],
)
def test_value_problem_refuses_nan_inf_absurd_and_negative_amounts(value, non_negative, refused):
    assert (value_problem(value, non_negative=non_negative) is not None) == refused


# --- the site file ------------------------------------------------------------------------

WATER_AT_P1 = "resources = { water = 3.0, instruments = 20 }"


@pytest.mark.parametrize(
    ("old", "new", "where", "why"),
    [
        (WATER_AT_P1, WATER_AT_P1.replace("3.0", "nan"), "(p1).resources.water", "nan is not a number"),
        (WATER_AT_P1, WATER_AT_P1.replace("3.0", "inf"), "(p1).resources.water", "not finite"),
        (WATER_AT_P1, WATER_AT_P1.replace("3.0", "-inf"), "(p1).resources.water", "not finite"),
        (WATER_AT_P1, WATER_AT_P1.replace("3.0", "1e308"), "(p1).resources.water", "beyond the bound"),
        (WATER_AT_P1, WATER_AT_P1.replace("3.0", "-1e9"), "(p1).resources.water", "negative"),
        ("thresholds = { water = 8.0 }", "thresholds = { water = nan }", "(p1).thresholds.water", "nan"),
        ("verification_cost = 1.0", "verification_cost = inf", "environment.verification_cost", "not finite"),
    ],
)
def test_world_loader_refuses_bad_numbers_naming_file_table_and_field(old, new, where, why):
    assert old in CHEMLAB_TEXT
    with pytest.raises(WorldError) as info:
        world_from_toml(CHEMLAB_TEXT.replace(old, new, 1), "site.toml")
    message = str(info.value)
    assert message.startswith("site.toml: ") and where in message and why in message


def test_world_loader_refuses_a_nan_anywhere_in_a_robot():
    text = CHEMLAB_TEXT.replace("position = [0.5, 0.5]\nspeed = 1.2", "position = [0.5, 0.5]\nspeed = nan", 1)
    assert text != CHEMLAB_TEXT
    with pytest.raises(WorldError, match=r"robots\[0\] \(r1\)\.speed: nan is not a number"):
        world_from_toml(text, "site.toml")


def test_world_check_and_overrides_exit_2_with_one_line(cli, tmp_path):
    bad = tmp_path / "world.toml"
    bad.write_text(CHEMLAB_TEXT.replace(WATER_AT_P1, WATER_AT_P1.replace("3.0", "nan")))
    result = cli("world", "check", str(bad))
    assert result.code == 2 and "Traceback" not in result.err
    assert result.err.count("\n") == 1 and "resources.water: nan is not a number" in result.err
    for flag, value in (("--set", "p1.water=nan"), ("--set", "p1.water=-2"), ("--threshold", "p1.water=inf")):
        result = cli("world", "check", str(CHEMLAB), flag, value)
        assert result.code == 2 and result.err.count("\n") == 1 and value in result.err, result.err


# --- the command line: mrta publish -------------------------------------------------------


@pytest.mark.parametrize(
    ("kind", "amount", "extra", "says"),
    [
        ("resource", "nan", [], "nan is not a number"),
        ("resource", "inf", [], "not finite"),
        ("resource", "-1", [], "negative"),
        ("resource", "1e308", [], "beyond the bound"),
        ("disturbance", "-5", ["--mode", "set"], "negative"),
        ("disturbance", "-inf", ["--mode", "add"], "not finite"),
    ],
)
def test_mrta_publish_refuses_bad_amounts_before_connecting(cli, kind, amount, extra, says):
    # An unreachable router: were the value not refused first, this would wait and exit 1.
    args = ["publish", kind, "--world", str(CHEMLAB), "--region", "p1", "--resource", "water"]
    started = time.monotonic()
    result = cli(*args, f"--amount={amount}", *extra, "--connect", "tcp/127.0.0.1:9", "--connect-timeout", "30")
    assert result.code == 2 and result.err.count("\n") == 1 and says in result.err, result.err
    assert "--amount" in result.err and "Traceback" not in result.err
    assert time.monotonic() - started < 20  # refused at once, not after the connect timeout


# --- the sensor API ------------------------------------------------------------------------


def test_sensor_api_raises_a_clear_error_and_publishes_nothing():
    hub = MemoryHub()
    heard: list[bytes] = []
    MemoryBus(hub).subscribe("mrta/chemlab/**", lambda s: heard.append(s.payload))
    sensor = Sensor("chemlab", bus=MemoryBus(hub), wait=0)  # no consumer here to confirm
    for bad in (NAN, INF, -INF, -0.5, 1e12):
        with pytest.raises(BadValueError, match="reading of water at p1"):
            sensor.publish("p1", "water", bad)
    with pytest.raises(ValueError, match="disturbance of water at p1: -3 is negative"):  # also a ValueError
        sensor.disturb("p1", "water", -3.0, mode="set")
    with pytest.raises(BadValueError, match="nan"):
        sensor.disturb("p1", "water", NAN, mode="add")
    hub.flush()
    assert heard == []
    sensor.publish("p1", "water", 2.5)
    sensor.disturb("p1", "water", -3.0, mode="add")  # taking some away is a change, not an amount
    hub.flush()
    assert len(heard) == 2


# --- the bus decoder -----------------------------------------------------------------------

ISSUE = m.IssueData(region="p1", deficits={"water": 5.0}, readings={"water": 3.0}, thresholds={"water": 8.0})


@pytest.mark.parametrize(
    ("message", "field"),
    [
        (m.ResourceReading(region="p1", resource="water", amount=NAN), "ResourceReading.amount"),
        (m.ResourceReading(region="p1", resource="water", amount=INF), "ResourceReading.amount"),
        (m.ResourceReading(region="p1", resource="water", amount=-1.0), "ResourceReading.amount"),
        (m.ResourceReading(region="p1", resource="water", amount=1e308), "ResourceReading.amount"),
        (m.Disturbance(region="p1", resource="water", amount=NAN, mode="add"), "Disturbance.amount"),
        (m.Disturbance(region="p1", resource="water", amount=-2.0, mode="set"), "Disturbance.amount"),
        (
            m.VerificationState(verified=True, suffix_cycles=2, readings={"p1": {"water": NAN}}),
            "VerificationState.readings.p1.water",
        ),
        (
            m.Violation(id="v1", region="p1", issue=m.IssueData(region="p1", deficits={"water": -INF})),
            "Violation.issue.deficits.water",
        ),
        (
            m.ExecutionProgress(
                task_id="t1",
                status="completed",
                readings=[m.ResourceReading(region="p1", resource="water", amount=-4.0)],
            ),
            "ExecutionProgress.readings[0].amount",
        ),
        (m.RobotState(robot="r1", position=(NAN, 0.0)), "RobotState.position[0]"),
        (m.Heartbeat(process="sim", uptime=INF), "Heartbeat.uptime"),
    ],
)
def test_decoder_drops_bad_values_counted_with_their_reason(message, field, caplog):
    decoder = m.Decoder(log_every=0.0)
    assert decoder.decode(m.encode(m.stamp(message, "test")), "mrta/chemlab/x") is None
    assert decoder.dropped == {"bad-value": 1}
    assert field in caplog.text


def test_decoder_lets_good_values_through_times_costs_and_signed_changes_included():
    decoder = m.Decoder()
    good = [
        m.ResourceReading(region="p1", resource="water", amount=0.0),
        m.Disturbance(region="p1", resource="water", amount=-2.0, mode="add"),
        m.Violation(id="v1", region="p1", issue=ISSUE, state={"p1": {"water": 3.0}}, detected=time.time()),
        m.RobotState(robot="r1", position=(-12.5, 3.0), sim_time=1e7),
        m.Heartbeat(process="sim", uptime=12.0),
    ]
    for message in good:
        assert decoder.decode(m.encode(m.stamp(message, "test"))) is not None, message
    assert decoder.dropped_total == 0


# --- the simulator -------------------------------------------------------------------------


def test_a_nan_disturbance_never_enters_the_simulated_site(chemlab):
    from tests.test_processes import Tap, build, running

    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    sim = build("sim", chemlab, hub, speedup=400.0)
    with running(sim):
        bad = m.Disturbance(region="p1", resource="water", amount=NAN, mode="set")
        tap.bus.publish(tap.keys.disturbance("p1", "test"), m.encode(m.stamp(bad, "test")))
        # Straight into the handler too, as if a decoder had let it through: still refused.
        sim.post(
            lambda: sim.on_disturbance(
                m.Disturbance(region="p1", resource="water", amount=INF), tap.keys.disturbance("p1", "test")
            )
        )
        # Taking away more than is there leaves nothing, not a negative amount.
        tap.publish(
            tap.keys.disturbance("p1", "test"), m.Disturbance(region="p1", resource="water", amount=-50.0, mode="add")
        )
        tap.wait(lambda x: isinstance(x, m.ResourceReading) and x.region == "p1" and x.amount == 0.0)
        assert sim.decoder.dropped["bad-value"] == 1
        held = [a for region in sim.engine.amounts().values() for a in region.values()]
        assert all(math.isfinite(a) and a >= 0 for a in held)


@pytest.mark.parametrize(
    ("event", "where"),
    [
        ({"kind": "disturbance", "at": 1.0, "region": "p1", "resource": "water", "delta": NAN}, "events[0].delta"),
        ({"kind": "disturbance", "at": INF, "region": "p1", "resource": "water", "delta": 1.0}, "events[0].at"),
        ({"kind": "robot_failure", "at": NAN, "robot": "r1"}, "events[0].at"),
    ],
)
def test_a_scenario_file_cannot_feed_the_simulator_a_bad_number(event, where):
    from mrta.runtime.pybullet_sim.scenario import ScenarioError, scenario_from_dict

    with pytest.raises(ScenarioError, match=rf"s\.toml: {re.escape(where)}: "):
        scenario_from_dict({"events": [event]}, "s.toml")


def test_float_rounding_below_zero_is_not_a_bad_value():
    # 0.3 - 0.1 - 0.2 is -2.8e-17: a repair's bookkeeping must never lose its message.
    rounding = 0.3 - 0.1 - 0.2
    assert rounding < 0 and value_problem(rounding, non_negative=True) is None
    progress = m.ExecutionProgress(task_id="t1", status="completed", removed={"water": rounding})
    assert m.Decoder().decode(m.encode(progress)) is not None


@pytest.mark.parametrize("non_negative", [False, True])
def test_the_fast_table_check_agrees_with_the_one_by_one_check(non_negative):
    from mrta.core.world import all_good

    pool = [0.0, 1.5, -2.0, 7, NAN, INF, -INF, 1e308, -1e12, MAX_MAGNITUDE, -1e-12]
    tables = [[a, b, c] for a in pool for b in pool[:4] for c in pool[::3]] + [[]]
    for values in tables:
        one_by_one = all(value_problem(v, non_negative=non_negative) is None for v in values)
        assert all_good(values, non_negative=non_negative) == one_by_one, values
