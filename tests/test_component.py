"""The component handler alone (no sockets): every request answered or counted, never an exception."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.component.catalog import companion_params
from companion.component.handler import Component
from companion.component.params import INT32, REAL32, ParamSpec, ParamTable
from companion.component.protocol_version import MSG_ID, unpack
from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.profiles import load_profile

OWN = (1, 191)


def _wire(msg: MAVLinkMessage, src: tuple[int, int] = (255, 190)) -> MAVLinkMessage:
    """Through real bytes, as the service receives it (header, source ids)."""
    out = MavCodec(*src).decode(MavCodec(*src).encode(msg))
    assert len(out) == 1
    return out[0]


def _component(applied: list[tuple[str, float]] | None = None, refuse: str = "") -> Component:
    def apply(name: str, value: float) -> str:
        if applied is not None:
            applied.append((name, value))
        return refuse

    table = ParamTable(companion_params(load_profile("ci")), apply)
    ops: list[str] = []

    def operator(action: str, source: str) -> tuple[bool, str]:
        ops.append(action)
        return (action == "pause", "done" if action == "pause" else "not engaged")

    comp = Component(
        OWN,
        table,
        operator=operator,
        heartbeat=lambda: mav.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3),
        boot_us=lambda: 5_000_000,
        wall_s=lambda: 1.7e9,
        uid=42,
    )
    comp.ops = ops  # type: ignore[attr-defined]
    return comp


def _cmd(command: int, *p: float, target: tuple[int, int] = OWN) -> MAVLinkMessage:
    params = [*p, *([0.0] * (7 - len(p)))]
    return _wire(mav.MAVLink_command_long_message(target[0], target[1], command, 0, *params))


def test_ping_broadcast_and_targeted_are_answered_to_the_sender() -> None:
    c = _component()
    for target in ((0, 0), OWN):
        msg = _wire(mav.MAVLink_ping_message(123456, 7, *target))
        assert c.wants(msg)
        (reply,) = c.handle(msg).messages
        assert reply.get_type() == "PING"
        assert (reply.time_usec, reply.seq, reply.target_system, reply.target_component) == (
            123456,
            7,
            255,
            190,
        )
    assert not c.wants(_wire(mav.MAVLink_ping_message(1, 1, 1, 1)))  # the autopilot's
    assert not c.wants(_wire(mav.MAVLink_ping_message(1, 1, 9, 0)))  # another system


def test_timesync_request_answered_reply_ignored() -> None:
    c = _component()
    req = _wire(mav.MAVLink_timesync_message(0, 99))
    (reply,) = c.handle(req).messages
    assert reply.tc1 == 5_000_000_000 and reply.ts1 == 99
    assert not c.wants(_wire(mav.MAVLink_timesync_message(5, 99)))


def test_every_command_is_acked_unknown_ones_unsupported() -> None:
    c = _component()
    for command in (31999, 0, 65535, mav.MAV_CMD_COMPONENT_ARM_DISARM):
        reply = c.handle(_cmd(command))
        ack = reply.messages[0]
        assert ack.get_type() == "COMMAND_ACK" and ack.command == command
        assert ack.result == mav.MAV_RESULT_UNSUPPORTED
        assert (ack.target_system, ack.target_component) == (255, 190)
    # broadcast commands are the autopilot's: not ours to ACK (no double ACK)
    assert not c.wants(_cmd(31999, target=(1, 0)))
    assert c.counts["unsupported"] == 4


def test_command_int_is_acked_too() -> None:
    c = _component()
    msg = _wire(mav.MAVLink_command_int_message(1, 191, 0, 31000, 0, 0, 0, 0, 0, 0, 0, 0, 0))
    assert c.wants(msg)
    assert c.handle(msg).messages[0].result == mav.MAV_RESULT_UNSUPPORTED


@pytest.mark.parametrize(
    ("mid", "expect"),
    [
        (mav.MAVLINK_MSG_ID_HEARTBEAT, "HEARTBEAT"),
        (mav.MAVLINK_MSG_ID_SYSTEM_TIME, "SYSTEM_TIME"),
        (mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, "AUTOPILOT_VERSION"),
        (MSG_ID, "PROTOCOL_VERSION"),
    ],
)
def test_request_message_accepted_then_the_message(mid: int, expect: str) -> None:
    reply = _component().handle(_cmd(mav.MAV_CMD_REQUEST_MESSAGE, float(mid)))
    ack, msg = reply.messages
    assert ack.result == mav.MAV_RESULT_ACCEPTED and msg.get_type() == expect


def test_request_message_bad_ids() -> None:
    c = _component()
    assert c.handle(_cmd(mav.MAV_CMD_REQUEST_MESSAGE, 395.0)).messages[0].result == mav.MAV_RESULT_UNSUPPORTED
    for bad in (-1.0, 1.5, math.nan, math.inf, 2.0**30):
        reply = c.handle(_cmd(mav.MAV_CMD_REQUEST_MESSAGE, bad))
        assert [m.result for m in reply.messages] == [mav.MAV_RESULT_DENIED] and reply.texts


def test_autopilot_version_says_mavlink2_and_c_cast() -> None:
    v = _component().autopilot_version()
    assert v.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert v.capabilities & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert v.uid == 42


def test_protocol_version_packs_as_message_300() -> None:
    frame = MavCodec(*OWN).encode(_component().handle(_cmd(mav.MAV_CMD_REQUEST_PROTOCOL_VERSION)).messages[1])
    assert frame[0] == 0xFD and int.from_bytes(frame[7:10], "little") == MSG_ID
    assert unpack(frame[10 : 10 + frame[1]]) == (200, 200, 200)


def test_pause_continue_goes_to_the_operator_hook() -> None:
    c = _component()
    ack = c.handle(_cmd(mav.MAV_CMD_DO_PAUSE_CONTINUE, 0.0)).messages[0]
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    reply = c.handle(_cmd(mav.MAV_CMD_DO_PAUSE_CONTINUE, 1.0))
    assert reply.messages[0].result == mav.MAV_RESULT_DENIED and "not engaged" in reply.texts[0][0]
    assert c.handle(_cmd(mav.MAV_CMD_DO_PAUSE_CONTINUE, 7.0)).messages[0].result == mav.MAV_RESULT_DENIED
    assert c.ops == ["pause", "resume"]  # type: ignore[attr-defined]


def test_param_list_has_every_index_and_count_and_short_names() -> None:
    c = _component()
    msgs = c.handle(_wire(mav.MAVLink_param_request_list_message(1, 0))).messages
    n = len(c.params)
    assert n >= 7
    assert sorted(m.param_index for m in msgs) == list(range(n)) and {m.param_count for m in msgs} == {n}
    assert all(len(m.param_id) <= 16 for m in msgs)
    names = {m.param_id: m for m in msgs}
    assert names["RLY_RANGE_M"].param_type == REAL32 and names["RLY_MODE"].param_type == INT32
    assert any("RANGE" in name for name in names)


def test_param_read_by_name_and_index_and_unknown() -> None:
    c = _component()
    by_name = c.handle(_wire(mav.MAVLink_param_request_read_message(1, 191, b"RLY_MODE", -1))).messages[0]
    by_index = c.handle(_wire(mav.MAVLink_param_request_read_message(1, 191, b"", by_name.param_index)))
    assert by_index.messages[0].param_id == "RLY_MODE"
    for bad in (
        mav.MAVLink_param_request_read_message(1, 191, b"NOPE", -1),
        mav.MAVLink_param_request_read_message(1, 191, b"", 999),
    ):
        reply = c.handle(_wire(bad))
        assert not reply.messages and reply.texts
    assert c.counts["param_unknown"] == 2
    # to component 0 an unknown name is the autopilot's: not ours
    assert not c.wants(_wire(mav.MAVLink_param_request_read_message(1, 0, b"SYSID_THISMAV", -1)))
    assert c.wants(_wire(mav.MAVLink_param_request_read_message(1, 0, b"RLY_MODE", -1)))


def test_param_set_good_value_applied_bad_values_echo_the_old_one() -> None:
    applied: list[tuple[str, float]] = []
    c = _component(applied)
    old = c.params.get("RLY_RANGE_M")

    def pset(name: bytes, value: float, ptype: int = REAL32) -> MAVLinkMessage:
        return _wire(mav.MAVLink_param_set_message(1, 191, name, value, ptype))

    for value, ptype in ((-1.0, REAL32), (math.nan, REAL32), (math.inf, REAL32), (5e6, REAL32), (10.0, 99)):
        reply = c.handle(pset(b"RLY_RANGE_M", value, ptype))
        assert reply.messages[0].param_value == old and "refused" in reply.texts[0][0]
    reply = c.handle(pset(b"RLY_RANGE_M", old / 100))
    assert reply.messages[0].param_value == pytest.approx(old / 100) and applied == [
        ("RLY_RANGE_M", old / 100)
    ]
    mode = c.params.get("RLY_MODE")
    for bad in (0.5, 2.0, -1.0):  # not an integer / out of the enumeration
        assert c.handle(pset(b"RLY_MODE", bad, INT32)).messages[0].param_value == mode
    assert not c.handle(pset(b"NO_SUCH", 1.0)).messages
    assert c.counts["param_refused"] == 8 and c.counts["param_set"] == 1


def test_param_set_refused_by_the_service_keeps_the_value() -> None:
    c = _component(refuse="tasking is not configured")
    reply = c.handle(_wire(mav.MAVLink_param_set_message(1, 191, b"RLY_TASK_EN", 1.0, INT32)))
    assert reply.messages[0].param_value == 0.0 and "not configured" in reply.texts[0][0]


def test_param_table_rejects_bad_definitions_and_files() -> None:
    with pytest.raises(ValueError, match="16"):
        ParamSpec("A_NAME_LONGER_THAN_16", REAL32, 0, 1, 0)
    table = ParamTable([ParamSpec("X", INT32, 0, 3, 1)])
    with pytest.raises(ValueError, match="unknown"):
        table.load({"Y": 1})
    with pytest.raises(ValueError, match="range"):
        table.load({"X": 9})
    table.load({"X": 2})
    assert table.get("X") == 2.0


_FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=32)
_U8 = st.integers(0, 255)


@settings(max_examples=300, deadline=None)
@given(
    kind=st.sampled_from(["long", "int", "set", "read", "ping", "timesync"]),
    command=st.integers(0, 65535),
    values=st.lists(_FLOATS, min_size=7, max_size=7),
    name=st.binary(max_size=16),
    ptype=_U8,
    index=st.integers(-32768, 32767),
    target=st.tuples(st.sampled_from([0, 1, 7]), st.sampled_from([0, 1, 191])),
)
def test_any_request_is_answered_or_counted_never_raises(
    kind: str,
    command: int,
    values: list[float],
    name: bytes,
    ptype: int,
    index: int,
    target: tuple[int, int],
) -> None:
    c = _component()
    ts, tc = target
    if kind == "long":
        msg = mav.MAVLink_command_long_message(ts, tc, command, 0, *values)
    elif kind == "int":
        msg = mav.MAVLink_command_int_message(ts, tc, 0, command, 0, 0, *values[:4], 0, 0, values[6])
    elif kind == "set":
        msg = mav.MAVLink_param_set_message(ts, tc, name, values[0], ptype)
    elif kind == "read":
        msg = mav.MAVLink_param_request_read_message(ts, tc, name, index)
    elif kind == "ping":
        msg = mav.MAVLink_ping_message(abs(index), abs(index), ts, tc)
    else:
        msg = mav.MAVLink_timesync_message(0, index)
    wire = _wire(msg)
    if not c.wants(wire):
        return
    reply = c.handle(wire)
    assert reply.messages or reply.texts  # answered, or at least told
    if kind in ("long", "int"):
        assert reply.messages[0].get_type() == "COMMAND_ACK" and reply.messages[0].command == command
    for m in reply.messages:  # everything it answers can be packed
        MavCodec(*OWN).encode(m)
