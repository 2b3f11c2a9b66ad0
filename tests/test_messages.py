"""Messages on the wire: round trips, schema evolution, and hostile payloads."""

from __future__ import annotations

import msgspec
import pytest

from mrta.runtime import messages as m


def _all_messages() -> list[m._Msg]:
    issue = m.IssueData(region="p1", deficits={"water": 5.0}, readings={"water": 3.0}, thresholds={"water": 8.0})
    return [
        m.ResourceReading(region="p1", resource="water", amount=2.5, unit="L", seq=3, epoch=1765800000000),
        m.Disturbance(region="p1", resource="water", amount=-1.0, mode="add"),
        m.Violation(id="v1", region="p1", issue=issue, state={"p1": {"water": 3.0}}),
        m.VerificationState(verified=False, suffix_cycles=2, violated=["p1"]),
        m.VerifiedTask(id="t1", violation_id="v1", region="p1", formula="F(p7 & F p1)", issue=issue),
        m.TaskFailed(task_id="t1", detail="needs carry_water 5, the fleet has 3"),
        m.FailSafe(violation_id="v1", region="p1", standby="p0", history=["F p1: bypass"]),
        m.AllocationPlan(task_id="t1", region="p1", visits=["p7", "p1"], robots=["r1"], issue=issue),
        m.PlanAck(task_id="t1", revision=1, status="ended", executing=1),
        m.RobotState(robot="r1", status="moving", position=(1.0, 2.0)),
        m.ExecutionProgress(
            task_id="t1", status="completed", readings=[m.ResourceReading(region="p1", resource="water", amount=8.0)]
        ),
        m.RobotFailure(robot="r1", reason="battery"),
        m.RobotLeg(robot="r1", leg="t1:0:0:p7", region="p7", path=[m.Waypoint(x=1.0, y=2.0)], then=["p1"]),
        m.RobotReport(status="moving", position=(1.0, 2.0), heading=-3.0, cargo={"water": 2.0}),
        m.SupervisorCommand(action="standby", region="p0"),
        m.HumanInterventionRequest(region="p1", message="help"),
        m.Heartbeat(process="monitor", dropped=2),
        m.Receipt(
            region="p1",
            by="sensor",
            heard={"water": 1.5},
            refused={"reagent": m.Refusal(sent=2.0, why="no reagent at p1")},
        ),
        m.Health(processes={"monitor": m.ProcessHealth(alive=True)}, stuck=["allocate: task t1 made no progress"]),
    ]


@pytest.mark.parametrize("message", _all_messages(), ids=lambda x: type(x).__name__)
def test_round_trip(message):
    decoder = m.Decoder()
    stamped = m.stamp(message, "test")
    assert decoder.decode(m.encode(stamped)) == stamped
    assert decoder.dropped_total == 0


def test_every_message_kind_is_in_the_union():
    kinds = {type(x) for x in _all_messages()}
    assert kinds == set(m.Message.__args__)


def test_issue_data_mirrors_core_issue(chemlab):
    from mrta.core.issue import describe

    issue = describe(chemlab, chemlab.initial_state(), "p3")
    assert m.IssueData.of(issue).to_issue() == issue


class ResourceReadingV2(msgspec.Struct, frozen=True, kw_only=True, tag_field="kind", tag="ResourceReading"):
    """What a newer sender might put on the wire: one more field, same tag."""

    schema: int = 2
    sent: float = 0.0
    source: str = ""
    region: str
    resource: str
    amount: float
    unit: str = ""
    seq: int = 0
    confidence: float = 0.9


def test_old_decoder_reads_a_newer_message_with_an_extra_field():
    payload = msgspec.msgpack.encode(ResourceReadingV2(region="p1", resource="water", amount=2.0))
    decoded = m.Decoder().decode(payload)
    assert isinstance(decoded, m.ResourceReading)
    assert (decoded.region, decoded.amount, decoded.schema) == ("p1", 2.0, 2)


def test_new_decoder_reads_an_older_message_missing_new_fields():
    # An older ResourceReading had no ``unit`` and no ``seq``: they take their defaults.
    old = {"kind": "ResourceReading", "schema": 0, "region": "p1", "resource": "water", "amount": 1.0}
    decoded = m.Decoder().decode(msgspec.msgpack.encode(old))
    assert isinstance(decoded, m.ResourceReading) and decoded.unit == "" and decoded.seq == 0


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"\xc1garbage", "undecodable"),
        (b"", "undecodable"),
        (msgspec.msgpack.encode({"kind": "NoSuchKind", "x": 1}), "invalid"),
        (msgspec.msgpack.encode({"kind": "ResourceReading", "region": "p1"}), "invalid"),
        (msgspec.msgpack.encode({"kind": "ResourceReading", "region": 3, "resource": "w", "amount": "x"}), "invalid"),
        (msgspec.msgpack.encode([1, 2, 3]), "invalid"),
        (b"\x00" * (m.MAX_SIZE + 1), "oversized"),
    ],
)
def test_malformed_payload_is_counted_and_dropped(payload, reason):
    decoder = m.Decoder()
    assert decoder.decode(payload, "mrta/x/resource/p1") is None
    assert decoder.dropped == {reason: 1}
    assert decoder.received == 1
