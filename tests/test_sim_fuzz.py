"""Fuzz the sim vehicle's receive path: random bytes, damaged frames and well-formed messages with hostile
field values never raise, never corrupt the state, and a rejected input leaves the plan unchanged."""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as hs
from sim_support import make_autopilot

from companion.mavlink.codec import MavCodec, PeerCodecs
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from sim_vehicles.autopilot import Autopilot
from sim_vehicles.motion import Loiter, PosVel, Velocity

pytestmark = pytest.mark.timeout(120)
FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

floats = hs.one_of(
    hs.floats(allow_nan=True, allow_infinity=True, width=32),
    hs.sampled_from([0.0, 1.0, -1.0, 21196.0, 1e9, -1e9, math.nan, math.inf]),
)
int32 = hs.integers(-(2**31), 2**31 - 1)
uint8 = hs.integers(0, 255)
uint16 = hs.integers(0, 65535)
commands = hs.one_of(
    hs.sampled_from([400, 176, 22, 192, 178, 20, 21, 512, 520, 511, 510, 410, 0, 16, 31000]), uint16
)


def assert_sane(ap: Autopilot) -> None:
    tr = ap.vehicle.truth()
    for value in (tr.x_m, tr.y_m, tr.up_m, tr.vx_mps, tr.vy_mps, tr.speed_mps, ap.vehicle.target_up_m):
        assert math.isfinite(value)
    plan = ap.vehicle.plan
    if isinstance(plan, Loiter | Velocity | PosVel):
        assert all(math.isfinite(getattr(plan, f)) for f in ("x_m", "y_m") if hasattr(plan, f))
    assert ap.mode in ap.p.modes(ap.kind).values()
    assert 20.0 <= ap.vehicle.cruise_mps <= 40.0 or ap.kind != "fixed_wing"


@given(data=hs.binary(max_size=600), autopilot=hs.sampled_from(["ardupilot", "px4"]))
@FUZZ
def test_random_bytes_never_raise(data: bytes, autopilot: str) -> None:
    ap = make_autopilot(autopilot)
    codecs = PeerCodecs(1, 1)
    for msg in codecs.decode(data, ("127.0.0.1", 1)):
        ap.handle(msg, 1.0)
    assert_sane(ap)


@given(
    cut=hs.integers(0, 60),
    flips=hs.lists(hs.tuples(hs.integers(0, 59), uint8), max_size=4),
    cmd=commands,
    params=hs.lists(floats, min_size=7, max_size=7),
)
@FUZZ
def test_damaged_command_frames_are_dropped_or_handled(
    cut: int, flips: list[tuple[int, int]], cmd: int, params: list[float]
) -> None:
    ap = make_autopilot("ardupilot")
    frame = bytearray(MavCodec(255, 190).encode(mav.MAVLink_command_long_message(1, 1, cmd, 0, *params)))
    for pos, value in flips:
        if pos < len(frame):
            frame[pos] = value
    codec = MavCodec(1, 1)
    msgs = codec.decode(bytes(frame[: max(1, len(frame) - cut)]))
    for msg in msgs:
        ap.handle(msg, 2.0)
    if flips or cut:
        assert len(msgs) <= 1
    assert_sane(ap)


def _roundtrip(msg: MAVLinkMessage) -> MAVLinkMessage:
    (decoded,) = MavCodec(1, 1).decode(MavCodec(255, 190).encode(msg))
    return decoded


def _plan_key(ap: Autopilot) -> tuple[object, float, str]:
    return ap.vehicle.plan, ap.vehicle.target_up_m, ap.mode.name


def _command_long(ts: int, c: int, p: list[float]) -> MAVLinkMessage:
    return mav.MAVLink_command_long_message(ts, 1, c, 0, *p)


def _command_int(f: int, c: int, p: list[float], x: int, y: int, z: float) -> MAVLinkMessage:
    return mav.MAVLink_command_int_message(1, 1, f, c, 0, 0, *p, x, y, z)


def _setpoint(f: int, m: int, la: int, lo: int, alt: float, v: list[float]) -> MAVLinkMessage:
    return mav.MAVLink_set_position_target_global_int_message(0, 1, 1, f, m, la, lo, alt, *v)


def _mission_item(f: int, c: int, cur: int, mt: int, x: int, y: int, z: float) -> MAVLinkMessage:
    return mav.MAVLink_mission_item_int_message(1, 1, 0, f, c, cur, 0, 0, 0, 0, 0, x, y, z, mt)


PARAM_NAMES = [
    b"AIRSPEED_CRUISE",
    b"AIRSPEED_MIN",
    b"WP_LOITER_RAD",
    b"COM_OF_LOSS_T",
    b"FW_R_LIM",
    b"MPC_XY_VEL_MAX",
    b"ROLL_LIMIT_DEG",
    b"NOPE",
]
hostile = hs.one_of(
    hs.builds(
        _command_long, hs.sampled_from([0, 1, 1, 2]), commands, hs.lists(floats, min_size=7, max_size=7)
    ),
    hs.builds(_command_int, uint8, commands, hs.lists(floats, min_size=4, max_size=4), int32, int32, floats),
    hs.builds(_setpoint, uint8, uint16, int32, int32, floats, hs.lists(floats, min_size=8, max_size=8)),
    hs.builds(_mission_item, uint8, commands, uint8, uint8, int32, int32, floats),
    hs.builds(
        lambda n, v, t: mav.MAVLink_param_set_message(1, 1, n, v, t),
        hs.sampled_from(PARAM_NAMES),
        floats,
        uint8,
    ),
    hs.builds(lambda b, c: mav.MAVLink_set_mode_message(1, b, c), uint8, hs.integers(0, 2**32 - 1)),
    hs.builds(lambda s, r, on: mav.MAVLink_request_data_stream_message(1, 1, s, r, on), uint8, uint16, uint8),
)


@given(
    autopilot=hs.sampled_from(["ardupilot", "px4"]),
    kind=hs.sampled_from(["fixed_wing", "multirotor"]),
    guided_first=hs.booleans(),
    items=hs.lists(hostile, min_size=1, max_size=12),
)
@FUZZ
def test_hostile_messages_keep_the_last_valid_plan(
    autopilot: str, kind: str, guided_first: bool, items: list[MAVLinkMessage]
) -> None:
    ap = make_autopilot(autopilot, kind, up_m=500.0)
    t = 1.0
    if guided_first and autopilot == "ardupilot":
        ap.set_mode(ap.p.mode(kind, "GUIDED"), t)
    for raw in items:
        t += 0.3
        ap.vehicle.advance_to(t)  # timeouts and expiring velocities change the plan on their own:
        ap.poll(t)  # let them happen first, so only the message can change it below
        before = _plan_key(ap)
        rejected = ap.stats.setpoints_rejected
        out = [o.msg for o in ap.handle(_roundtrip(raw), t)]
        acks = [m for m in out if m.get_type() in ("COMMAND_ACK", "MISSION_ACK")]
        refused = any(
            (m.get_type() == "COMMAND_ACK" and m.result != mav.MAV_RESULT_ACCEPTED)
            or (m.get_type() == "MISSION_ACK" and m.type != mav.MAV_MISSION_ACCEPTED)
            for m in acks
        )
        if refused or ap.stats.setpoints_rejected > rejected:
            assert _plan_key(ap) == before, f"{raw.get_type()} was refused but changed the plan"
        assert_sane(ap)
    ap.vehicle.advance_to(t + 60.0)
    assert_sane(ap)
