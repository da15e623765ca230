"""The retained vehicle state is republished on every mode, armed, stale or boot change, not otherwise,
and marked offline (stale) when the service stops."""

from __future__ import annotations

from companion.mavlink.dialect import mavlink as mav
from companion.service.fleet import Fleet
from companion.service.telemetry import VehicleStates

PLANE, APM = mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_ARDUPILOTMEGA
ARMED = mav.MAV_MODE_FLAG_SAFETY_ARMED | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def test_state_follows_mode_armed_and_stale_changes() -> None:
    fleet = Fleet({1: "relay"}, stale_after_s=5.0)
    states = VehicleStates()
    fleet.heartbeat(1, PLANE, APM, ARMED, 12, 4, 0.0)  # LOITER, armed
    (first,) = states.changed(fleet)
    assert first[0] == "vehicle/1/state" and first[1]["mode"] == "LOITER" and first[1]["armed"] is True
    fleet.heartbeat(1, PLANE, APM, ARMED, 12, 4, 1.0)
    assert states.changed(fleet) == []  # nothing changed: nothing published
    fleet.heartbeat(1, PLANE, APM, ARMED, 15, 4, 2.0)  # GUIDED
    assert [p["mode"] for _, p in states.changed(fleet)] == ["GUIDED"]
    fleet.heartbeat(1, PLANE, APM, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 15, 4, 3.0)  # disarmed
    assert [p["armed"] for _, p in states.changed(fleet)] == [False]
    fleet.check_stale(20.0)
    assert [p["stale"] for _, p in states.changed(fleet)] == [True]
    (off,) = states.offline(fleet)
    assert off[1]["service_online"] is False and off[1]["stale"] is True and off[1]["mode"] == "GUIDED"
