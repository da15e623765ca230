"""sim_vehicles autopilot protocol (pure, over real MAVLink 2 bytes): HEARTBEAT, commands and their
COMMAND_ACK results per personality, PX4 offboard entry and loss, params, streams, ping, signing."""

from __future__ import annotations

import math
import struct

import pytest
from sim_support import Gcs, ack_result, make_autopilot, of_type, texts

from companion.mavlink.dialect import mavlink as mav
from sim_vehicles import streams as st
from sim_vehicles.personalities import px4_custom_mode

A = mav.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize(
    ("autopilot", "kind", "mav_type", "mav_autopilot", "mode", "custom"),
    [
        ("ardupilot", "fixed_wing", 1, 3, "LOITER", 12),
        ("ardupilot", "multirotor", 2, 3, "LOITER", 5),
        ("ardupilot", "ground", 10, 3, "HOLD", 4),
        ("px4", "fixed_wing", 1, 12, "HOLD", px4_custom_mode(4, 3)),
        ("px4", "multirotor", 2, 12, "HOLD", 4 << 16 | 3 << 24),
    ],
)
def test_heartbeat_announces_type_autopilot_and_mode(
    autopilot: str, kind: str, mav_type: int, mav_autopilot: int, mode: str, custom: int
) -> None:
    ap = make_autopilot(autopilot, kind)
    hb = ap.heartbeat()
    assert (hb.type, hb.autopilot, hb.custom_mode) == (mav_type, mav_autopilot, custom)
    assert ap.mode.name == mode
    assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mav.MAV_STATE_ACTIVE
    disarmed = make_autopilot(autopilot, kind, armed=False).heartbeat()
    assert not disarmed.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert disarmed.system_status == mav.MAV_STATE_STANDBY


def test_ardupilot_set_mode_results() -> None:
    gcs = Gcs(make_autopilot("ardupilot"))
    assert gcs.set_mode("GUIDED") == A and gcs.ap.heartbeat().custom_mode == 15
    assert gcs.set_mode("RTL") == A and gcs.ap.mode.name == "RTL"
    flag = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert ack_result(gcs.command(mav.MAV_CMD_DO_SET_MODE, flag, 99)) == mav.MAV_RESULT_FAILED
    assert ack_result(gcs.command(mav.MAV_CMD_DO_SET_MODE, 0, 15)) == mav.MAV_RESULT_DENIED
    assert ack_result(gcs.command(mav.MAV_CMD_DO_SET_MODE, flag, math.nan)) == mav.MAV_RESULT_DENIED
    assert gcs.set_mode("AUTO") == mav.MAV_RESULT_FAILED  # no mission on a guided vehicle
    assert gcs.ap.mode.name == "RTL"  # refused changes leave the mode alone
    # SET_MODE message: acked with command id 11
    out = gcs.send(mav.MAVLink_set_mode_message(1, flag, 12), 2.0)
    assert (out[0].command, out[0].result) == (
        mav.MAVLINK_MSG_ID_SET_MODE,
        A,
    ) and gcs.ap.mode.name == "LOITER"


def test_px4_offboard_needs_a_setpoint_stream_and_falls_back_to_hold() -> None:
    ap = make_autopilot("px4", "multirotor", up_m=100.0)
    gcs = Gcs(ap)
    assert gcs.set_mode("OFFBOARD", 1.0) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    mask = 0b110111111000  # position only
    lat, lon = 399_000_000, 328_000_000
    sp = mav.MAVLink_set_position_target_global_int_message(
        0, 1, 1, 6, mask, lat, lon, 100.0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    for k in range(5):  # 4 Hz stream before the switch
        gcs.send(sp, 2.0 + 0.25 * k)
    assert ap.stats.setpoints_signal_only == 5
    assert gcs.set_mode("OFFBOARD", 3.1) == A
    for k in range(8):
        gcs.send(sp, 3.25 + 0.25 * k)
    t_last = 3.25 + 0.25 * 7
    ap.vehicle.advance_to(t_last + 0.9)
    assert ap.poll(t_last + 0.9) == [] and ap.mode.name == "OFFBOARD"
    ap.vehicle.advance_to(t_last + 1.1)
    out = ap.poll(t_last + 1.1)  # COM_OF_LOSS_T = 1 s
    assert ap.mode.name == "HOLD" and ap.stats.failsafes == 1
    assert "offboard lost" in texts([o.msg for o in out])[0]
    # a stale stream cannot re-enter
    assert gcs.set_mode("OFFBOARD", t_last + 2.0) == mav.MAV_RESULT_TEMPORARILY_REJECTED


def test_px4_offboard_loss_action_follows_com_obl_rc_act() -> None:
    ap = make_autopilot("px4", "multirotor", up_m=100.0)
    gcs = Gcs(ap)
    gcs.send(
        mav.MAVLink_param_set_message(
            1, 1, b"COM_OBL_RC_ACT", struct.unpack("<f", struct.pack("<i", 3))[0], mav.MAV_PARAM_TYPE_INT32
        ),
        0.5,
    )
    assert ap.settings.offboard_loss_action == 3
    sp = mav.MAVLink_set_position_target_global_int_message(
        0, 1, 1, 6, 0b110111000111, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0
    )
    gcs.send(sp, 1.0)
    assert gcs.set_mode("OFFBOARD", 1.1) == A
    ap.vehicle.advance_to(2.5)
    ap.poll(2.5)
    assert ap.mode.name == "RTL"


def test_arming_and_disarming_in_the_air() -> None:
    for autopilot, refused in (
        ("ardupilot", mav.MAV_RESULT_FAILED),
        ("px4", mav.MAV_RESULT_TEMPORARILY_REJECTED),
    ):
        gcs = Gcs(make_autopilot(autopilot))
        assert ack_result(gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)) == A  # already armed: accepted
        out = gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        assert ack_result(out) == refused and gcs.ap.armed and texts(out)
        assert ack_result(gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)) == A
        assert not gcs.ap.armed and not gcs.ap.vehicle.airborne
        assert ack_result(gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.5)) == mav.MAV_RESULT_UNSUPPORTED


def test_disarmed_vehicle_arms_and_takes_off() -> None:
    ap = make_autopilot("px4", "multirotor", armed=False, up_m=100.0)
    gcs = Gcs(ap)
    assert ack_result(gcs.command(mav.MAV_CMD_NAV_TAKEOFF, t_s=1.0)) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert ack_result(gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, t_s=2.0)) == A
    assert ack_result(gcs.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, math.nan, t_s=3.0)) == A
    assert ap.mode.name == "TAKEOFF"
    ap.vehicle.advance_to(60.0)
    ap.poll(60.0)
    assert ap.vehicle.up_m == pytest.approx(100.0) and ap.mode.name == "HOLD"  # PX4: takeoff ends in HOLD
    copter = Gcs(make_autopilot("ardupilot", "multirotor", armed=False))
    copter.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack_result(copter.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 30)) == mav.MAV_RESULT_FAILED
    copter.set_mode("GUIDED")
    assert ack_result(copter.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 30)) == A
    copter.ap.vehicle.advance_to(30.0)
    assert copter.ap.vehicle.up_m == pytest.approx(30.0)


def test_unknown_and_wrong_target_commands() -> None:
    gcs = Gcs(make_autopilot())
    assert ack_result(gcs.command(31999)) == mav.MAV_RESULT_UNSUPPORTED
    out = gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196, target=42)
    assert of_type(out, "COMMAND_ACK") == [] and gcs.ap.armed
    assert gcs.ap.stats.wrong_target == 1 and "system 42" in texts(out)[0]
    assert ack_result(gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=0)) == A  # broadcast is ours


def test_request_message_and_capabilities() -> None:
    gcs = Gcs(make_autopilot("px4"))
    out = gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack_result(out) == A
    (version,) = of_type(out, "AUTOPILOT_VERSION")
    caps = version.capabilities
    for bit in (
        mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
        mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
        mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
        mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
        mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT,
    ):
        assert caps & bit
    assert version.flight_sw_version >> 24 == 1
    out = gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION)
    (home,) = of_type(out, "HOME_POSITION")
    assert (home.latitude, home.longitude) == (399_000_000, 328_000_000)
    assert of_type(gcs.command(mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1), "AUTOPILOT_VERSION")
    assert ack_result(gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, 9999)) == mav.MAV_RESULT_UNSUPPORTED
    assert ack_result(gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, math.inf)) == mav.MAV_RESULT_DENIED
    assert of_type(gcs.command(mav.MAV_CMD_GET_HOME_POSITION), "HOME_POSITION")


def test_message_intervals_and_data_streams() -> None:
    ap = make_autopilot("ardupilot")
    gcs = Gcs(ap)
    gpi = st.GLOBAL_POSITION_INT
    assert ap.streams.interval(gpi) == pytest.approx(0.2)
    assert ack_result(gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 100_000)) == A
    assert ap.streams.interval(gpi) == pytest.approx(0.1) and ap.streams.changed == [gpi]
    (mi,) = of_type(gcs.command(mav.MAV_CMD_GET_MESSAGE_INTERVAL, gpi), "MESSAGE_INTERVAL")
    assert mi.interval_us == 100_000
    assert (
        ack_result(gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, -1)) == A
        and ap.streams.interval(gpi) is None
    )
    assert ack_result(gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 0)) == A
    assert ap.streams.interval(gpi) == pytest.approx(0.2)
    out = gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 12345, 1000)
    assert ack_result(out) == mav.MAV_RESULT_DENIED and texts(out)
    assert ack_result(gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, -7)) == mav.MAV_RESULT_DENIED
    gcs.send(mav.MAVLink_request_data_stream_message(1, 1, mav.MAV_DATA_STREAM_POSITION, 2, 1), 2.0)
    assert ap.streams.interval(gpi) == pytest.approx(0.5)
    gcs.send(mav.MAVLink_request_data_stream_message(1, 1, mav.MAV_DATA_STREAM_ALL, 0, 0), 2.0)
    assert ap.streams.interval(st.ATTITUDE) is None and ap.streams.interval(st.HEARTBEAT) == 1.0
    px4 = make_autopilot("px4")
    Gcs(px4).send(mav.MAVLink_request_data_stream_message(1, 1, 0, 1, 1), 1.0)
    assert px4.streams.interval(gpi) == pytest.approx(0.2)  # PX4 ignores the legacy request


def test_parameters_list_read_set_and_encoding() -> None:
    ap = make_autopilot("ardupilot")
    gcs = Gcs(ap)
    values = gcs.send(mav.MAVLink_param_request_list_message(1, 1), 1.0)
    names = [v.param_id for v in values]
    assert {"SYSID_THISMAV", "AIRSPEED_CRUISE", "AIRSPEED_MIN", "AIRSPEED_MAX", "ROLL_LIMIT_DEG"} <= set(
        names
    )
    assert [v.param_index for v in values] == list(range(len(values)))
    assert all(v.param_count == len(values) for v in values)
    (sysid,) = gcs.send(mav.MAVLink_param_request_read_message(1, 1, b"SYSID_THISMAV", -1), 1.0)
    assert (sysid.param_value, sysid.param_type) == (1.0, mav.MAV_PARAM_TYPE_INT32)  # C cast on ArduPilot
    (by_index,) = gcs.send(
        mav.MAVLink_param_request_read_message(1, 1, b"", names.index("AIRSPEED_MAX")), 1.0
    )
    assert by_index.param_id == "AIRSPEED_MAX" and by_index.param_value == 40.0
    out = gcs.send(
        mav.MAVLink_param_set_message(1, 1, b"AIRSPEED_CRUISE", 35.0, mav.MAV_PARAM_TYPE_REAL32), 1.0
    )
    assert out[0].param_value == 35.0 and ap.vehicle.cruise_mps == 35.0
    # refused values leave the parameter (and the vehicle) unchanged and say why
    for bad in (math.nan, 500.0, 10.0):  # NaN, above range, below AIRSPEED_MIN
        out = gcs.send(
            mav.MAVLink_param_set_message(1, 1, b"AIRSPEED_CRUISE", bad, mav.MAV_PARAM_TYPE_REAL32),
            2.0 + bad if math.isfinite(bad) else 9.0,
        )
        assert of_type(out, "PARAM_VALUE")[0].param_value == 35.0
    assert ap.vehicle.cruise_mps == 35.0 and ap.stats.rejected["bad parameter value"] == 3
    out = gcs.send(
        mav.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, mav.MAV_PARAM_TYPE_REAL32), 20.0
    )
    assert of_type(out, "PARAM_VALUE") == [] and "NO_SUCH_PARAM" in texts(out)[0]
    roll = gcs.send(mav.MAVLink_param_request_read_message(1, 1, b"ROLL_LIMIT_DEG", -1), 21.0)[0].param_value
    assert math.radians(roll) == pytest.approx(
        math.atan(35.0 * ap.vehicle.limits.max_turn_rate_rps / 9.80665), rel=1e-5
    )


def test_px4_packs_integer_parameters_bytewise() -> None:
    ap = make_autopilot("px4", sysid=7)
    gcs = Gcs(ap)
    (v,) = gcs.send(mav.MAVLink_param_request_read_message(7, 1, b"MAV_SYS_ID", -1), 1.0)
    assert struct.unpack("<i", struct.pack("<f", v.param_value))[0] == 7
    raw = struct.unpack("<f", struct.pack("<i", 42))[0]
    (v,) = gcs.send(mav.MAVLink_param_set_message(7, 1, b"MAV_SYS_ID", raw, mav.MAV_PARAM_TYPE_INT32), 1.0)
    assert ap.settings.sysid_param == 42 and ap.sysid == 7  # takes effect after a reboot only


def test_ping_and_timesync_are_answered() -> None:
    ap = make_autopilot()
    gcs = Gcs(ap)
    (pong,) = gcs.send(mav.MAVLink_ping_message(123456, 9, 0, 0), 5.0)
    assert (pong.time_usec, pong.seq, pong.target_system, pong.target_component) == (123456, 9, 255, 190)
    assert gcs.send(mav.MAVLink_ping_message(1, 1, 255, 190), 5.0) == []  # a response, not a request
    (ts,) = gcs.send(mav.MAVLink_timesync_message(0, 777), 5.0)
    assert ts.ts1 == 777 and ts.tc1 == ap.boot_us(5.0) * 1000 > 0
    assert gcs.send(mav.MAVLink_timesync_message(5, 777), 5.0) == []


def test_signing_drops_unsigned_and_foreign_commands_but_answers_telemetry_requests() -> None:
    key, other = bytes(range(32)), bytes(range(1, 33))
    ap = make_autopilot(signing=True)
    unsigned = Gcs(ap, vehicle_key=key)
    out = unsigned.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196, t_s=1.0)
    assert of_type(out, "COMMAND_ACK") == [] and ap.armed
    assert ap.stats.unsigned_dropped == 1 and "unsigned COMMAND_LONG" in texts(out)[0]
    assert of_type(unsigned.send(mav.MAVLink_param_request_list_message(1, 1), 1.5), "PARAM_VALUE")
    foreign = Gcs(ap, key=other, vehicle_key=key)
    assert of_type(foreign.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196, t_s=2.0), "COMMAND_ACK") == []
    assert ap.stats.unsigned_dropped == 2
    signed = Gcs(ap, key=key, vehicle_key=key)
    assert ack_result(signed.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196, t_s=5.0)) == A
    assert not ap.armed
    # STATUSTEXT about drops is rate-limited (one per 2 s of vehicle time), the count is not
    for k in range(10):
        unsigned.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, t_s=6.0 + 0.01 * k)
    assert ap.stats.unsigned_dropped == 12 and ap.stats.statustext_suppressed >= 9


def test_time_boot_ms_follows_vehicle_time_and_boot_offset() -> None:
    ap = make_autopilot()
    ap.boot_t_s = -17.5
    msg = ap.telemetry(st.GLOBAL_POSITION_INT, 10.0)
    assert msg is not None and msg.time_boot_ms == 27_500
    sys_time = ap.telemetry(st.SYSTEM_TIME, 12.0)
    assert sys_time is not None and sys_time.time_boot_ms == 29_500
    assert sys_time.time_unix_usec == round((ap.unix0_s + 12.0) * 1e6)
