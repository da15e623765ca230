"""The live host's stale / back notices: a starved service sees vehicles flap stale and back; after one
notice per vehicle the next ones within STALE_NOTICE_EVERY_S of wall time are held (counted), and a
vehicle still stale when the interval has passed is announced then. Without a wall clock (the offline
replays) every notice is said."""

from __future__ import annotations

from companion.core.frames import GeoPoint, LocalFrame
from companion.profiles import parse_profile
from companion.service.fleet import Fleet, FleetEvent, FleetVehicle
from companion.service.host import STALE_NOTICE_EVERY_S, FlightHost
from companion.service.mission import Mission
from companion.service.report import Recorder
from companion.settings import make_engine, radio_range_m


def _host(wall: list[float] | None) -> tuple[FlightHost, list[str]]:
    vehicles = [{"sysid": 1, "role": "relay"}, {"sysid": 2, "role": "tracker"}]
    p = parse_profile({"name": "notices", "origin": {"lat_deg": 47.0, "lon_deg": 8.0, "alt_m": 0.0},
                       "vehicles": vehicles})  # fmt: skip
    m = Mission(make_engine(p), LocalFrame(GeoPoint(47.0, 8.0, 0.0)), Fleet({1: "relay", 2: "tracker"}),
                relay_sysid=1, range_m=radio_range_m(p), mode=p.radio.mode, altitude_m=1000.0)  # fmt: skip
    said: list[str] = []
    host = FlightHost(m, Recorder(), None, lambda text, _sev: said.append(text), record_period_s=1.0,
                      stale_after_s=5.0, wall_s=None if wall is None else (lambda: wall[0]))  # fmt: skip
    return host, said


def _flap(host: FlightHost, v: FleetVehicle, t_s: float) -> None:
    v.stale = True
    host.on_fleet_event(FleetEvent("stale", v, t_s))
    v.stale = False
    host.on_fleet_event(FleetEvent("back", v, t_s + 1.0))


def test_flapping_is_said_once_per_interval_and_back_pairs_with_a_said_stale() -> None:
    wall = [100.0]
    host, said = _host(wall)
    v = FleetVehicle(2, "tracker")
    for k in range(5):  # five flaps within one interval: one stale + back pair said
        wall[0] = 100.0 + k
        _flap(host, v, 10.0 * k)
    assert said == ["Tracker 2 stale: silent 5s, estimate coasts", "Tracker 2 back"]
    assert host.counts["fleet_stale_held"] == 4 and host.counts["fleet_stale"] == 5
    wall[0] = 100.0 + STALE_NOTICE_EVERY_S + 0.1  # the next interval: said again
    _flap(host, v, 100.0)
    assert said[2:] == ["Tracker 2 stale: silent 5s, estimate coasts", "Tracker 2 back"]


def test_a_held_stale_that_lasts_is_announced_once_the_interval_has_passed() -> None:
    wall = [0.0]
    host, said = _host(wall)
    v = FleetVehicle(2, "tracker")
    _flap(host, v, 0.0)
    wall[0] = 2.0
    v.stale = True
    host.on_fleet_event(FleetEvent("stale", v, 10.0))  # held: within the interval
    host.record(11.0)
    assert said == ["Tracker 2 stale: silent 5s, estimate coasts", "Tracker 2 back"]
    wall[0] = STALE_NOTICE_EVERY_S + 0.5  # still stale: now said, once
    host.record(12.0)
    host.record(13.0)
    assert said[2:] == ["Tracker 2 stale: silent 5s, estimate coasts"]
    v.stale = False
    host.on_fleet_event(FleetEvent("back", v, 14.0))
    assert said[3:] == ["Tracker 2 back"]


def test_without_a_wall_clock_every_notice_is_said() -> None:
    host, said = _host(None)
    v = FleetVehicle(2, "tracker")
    for k in range(3):
        _flap(host, v, 10.0 * k)
    assert len(said) == 6 and host.counts["fleet_stale_held"] == 0
