"""Several relays in the service's flight logic, without sockets: one driver and one engagement machine per
relay, a joint plan per slot for all of them, the operator rules per relay, and the k-relay report.

The profile replay (``companion replay``) drives the same flight host, mission and engagement machine as
the live service, so these runs are the service's logic flown offline; the live run over loopback is
tests/test_multirelay_live.py."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from companion.core.engine import RelayEngine
from companion.core.multirelay.network import connected_series_k
from companion.core.planner.scoring import connected_series
from companion.core.scenario import Chapter5Config, chapter5_scenario
from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.offline.profile import ProfileReplay
from companion.profiles import load_profile
from companion.service.drivers import make_relay_driver, relay_drivers
from companion.service.drivers.base import DriverStats
from companion.service.drivers.multi import MultiRelayDriver, combined_stats
from companion.service.drivers.pymavlink import PymavlinkDriver
from companion.service.report import Truth, report_table, score_truth
from companion.settings import make_engine, relay_sysids

pytestmark = pytest.mark.timeout(600)


def test_one_relay_profiles_keep_the_single_relay_engine_and_driver() -> None:
    p = load_profile("thesis_relay")
    assert type(make_engine(p)) is RelayEngine and relay_sysids(p) == (1,)
    d = make_relay_driver("pymavlink", relay_sysids(p))
    assert type(d) is PymavlinkDriver and relay_drivers(d, (1,)) == {1: d}


def test_k_relays_get_one_driver_each() -> None:
    d = make_relay_driver("pymavlink", (1, 11))
    assert isinstance(d, MultiRelayDriver)
    per = relay_drivers(d, (1, 11))
    assert list(per) == [1, 11] and len({id(x) for x in per.values()}) == 2
    assert all(isinstance(x, PymavlinkDriver) for x in per.values())


class _Seen:
    """A stand-in relay driver that records the operator commands it is given."""

    name = "seen"

    def __init__(self) -> None:
        self.commands: list[int] = []
        self.requests: list[str] = []

    def operator_command(self, msg: MAVLinkMessage) -> None:
        self.commands.append(int(msg.target_system))

    def operator_request(self, action: str, source: str) -> tuple[bool, str]:
        self.requests.append(action)
        return True, f"{action} ok"

    def stats(self) -> DriverStats:
        return DriverStats(state="engaged", setpoints_sent=len(self.commands))


def test_an_operator_command_reaches_only_the_relay_it_targets() -> None:
    a, b = _Seen(), _Seen()
    multi = MultiRelayDriver({1: a, 11: b})  # type: ignore[dict-item]
    loiter = mav.MAVLink_command_long_message(11, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 12, 0, 0, 0, 0, 0)
    multi.operator_command(loiter)
    assert (a.commands, b.commands) == ([], [11])
    everyone = mav.MAVLink_command_long_message(0, 0, mav.MAV_CMD_DO_SET_MODE, 0, 1, 12, 0, 0, 0, 0, 0)
    multi.operator_command(everyone)
    assert (a.commands, b.commands) == ([0], [11, 0])
    ok, text = multi.operator_request("pause", "test")
    assert ok and a.requests == b.requests == ["pause"] and text.count("pause ok") == 2
    st = multi.stats().as_dict()
    assert st["setpoints_sent"] == 3 and st["relays"]["11"]["setpoints_sent"] == 2


def test_combined_stats_join_differing_states() -> None:
    st = combined_stats({1: DriverStats(state="engaged", pauses=1), 11: DriverStats(state="paused")})
    assert st.state == "engaged/paused" and st.pauses == 1 and set(st.relays) == {1, 11}


def test_the_k_relay_score_is_the_benchs_network_and_ideal() -> None:
    """Two relays at fixed points among six trackers of scenario 3 (60 min): the report's score counts
    the k-relay network's connected steps, against the two-relay ideal, and the one-relay ideal beside."""
    tracks = chapter5_scenario(3, duration_s=3600.0, config=Chapter5Config.for_trackers(6))
    n_t = tracks.t_s.size
    relays = {1: np.tile([40e3, 0.0], (n_t, 1)), 11: np.tile([-40e3, 10e3], (n_t, 1))}
    pos = {i + 2: tracks.pos_m[i] for i in range(6)}
    roles = {**{s: "tracker" for s in pos}, 1: "relay", 11: "relay"}
    truth = Truth(tracks.t_s, {**pos, **relays}, roles)
    sc = score_truth(truth, 50e3, "multi", relays=(1, 11))
    stacked = np.stack([relays[1], relays[11]])
    conn = connected_series_k(tracks.pos_m, stacked, 50e3, "multi")[:-1]
    assert sc["connected_s"] == pytest.approx(np.count_nonzero(conn) * 2.0)
    one = score_truth(truth, 50e3, "multi", relay=1)  # relay 1 alone, the single-relay scorer
    assert one["connected_s"] == np.count_nonzero(
        connected_series(tracks.pos_m, relays[1], 50e3, "multi")[:-1]) * 2.0  # fmt: skip
    assert sc["relays"] == 2 and sc["connected_s"] >= one["connected_s"]  # a second relay never hurts
    assert sc["ideal_one_s"] == one["ideal_s"] and sc["ideal_s"] >= sc["ideal_one_s"]
    assert sc["ideal_lower_s"] <= sc["ideal_s"] and 0 < sc["connected_s"] < sc["ideal_s"]
    assert sc["ratio"] == pytest.approx(sc["connected_s"] / sc["ideal_s"])


def _operator_mode(replay: ProfileReplay, sysid: int, custom_mode: int) -> None:
    """A ground station (255/190) sets ``sysid``'s mode: the sim autopilot takes it as from the wire."""
    ap = replay.sim.by_sysid(sysid)
    msg = mav.MAVLink_command_long_message(sysid, 1, mav.MAV_CMD_DO_SET_MODE, 0,
                                           mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode, 0, 0, 0, 0, 0)
    MavCodec(255, 190).encode(msg)
    replay._replies(ap, [o.msg for o in ap.handle(msg, replay.t_s)])


def _setpoints(replay: ProfileReplay) -> dict[int, int]:
    return {sid: d.stats().setpoints_sent for sid, d in replay.drivers.items()}


def test_two_relays_are_planned_jointly_and_an_operator_takes_one() -> None:
    """two_relays offline: both relays engaged and guided from one joint plan per slot; at 100 s the
    operator puts relay 1 (ArduPlane) in LOITER: its machine pauses and it is sent nothing more, while
    relay 11 (PX4 multicopter) keeps being guided and both stay in the plan."""
    replay = ProfileReplay(load_profile("two_relays"), duration_s=200.0)
    taken: dict[int, int] | None = None
    plans_at_takeover = 0
    for t in replay.steps():
        if taken is None and t >= 100.0:
            _operator_mode(replay, 1, 12)  # ArduPlane LOITER
            taken = _setpoints(replay)
            plans_at_takeover = replay.mission.counts["plans"]
    assert taken is not None and min(taken.values()) > 50, taken
    after = _setpoints(replay)
    states = {sid: d.machine.state for sid, d in replay.drivers.items()}
    assert states == {1: "paused", 11: "engaged"}, states
    assert after[1] - taken[1] <= 10  # only until the next HEARTBEAT (1 s) shows LOITER: 5 fixes a second
    assert after[11] - taken[11] > 300  # 100 s at 4 Hz, and the relay's fixes
    assert replay.mission.counts["plans"] - plans_at_takeover >= 45  # joint plans go on for both
    assert set(replay.mission.plans) == {1, 11}
    rep: dict[str, Any] = replay.report(None, plots=False)
    assert rep["relays"] == 2 and rep["ratio"] is not None and rep["ideal_one_s"] is not None
    per = rep["per_relay"]
    assert per["1"]["state"] == "paused" and per["1"]["pauses"] == 1 and per["11"]["state"] == "engaged"
    assert per["1"]["engagements"] == per["11"]["engagements"] == 1
    assert rep["setpoints_sent"] == per["1"]["setpoints_sent"] + per["11"]["setpoints_sent"]
    net = replay.mission.network(replay.t_s)
    assert {1, 11} <= set(net.nodes) and net.connected is not None
    from rich.console import Console

    console = Console(width=140, record=True)
    console.print(report_table(rep))
    text = console.export_text()
    assert "relay 11" in text and "ideal one relay" in text


def test_each_relay_keeps_its_own_guidance_override() -> None:
    """relay 1 told MISSION_ITEM_INT, relay 11 left to its family (PX4 multicopter: setpoints)."""
    from companion.profiles import apply_overrides
    from companion.settings import relay_guidance

    p = apply_overrides(load_profile("two_relays"), {"vehicles.0.guidance": "mission_item"})
    assert relay_guidance(p) == {1: "mission_item", 11: "auto"}
    replay = ProfileReplay(p, duration_s=40.0)
    replay.run()
    kinds = {sid: d.stats().guidance for sid, d in replay.drivers.items()}
    assert kinds == {1: "mission_item", 11: "setpoint"}, kinds


def _mission_with_fixes(relays: dict[int, tuple[float, float]], trackers: dict[int, tuple[float, float]],
                        mode: str = "multi") -> Any:  # fmt: skip
    """A two-relay Mission (two_relays' engine) with one fix per vehicle at t = 0 (ENU m, east 20 m/s)."""
    from companion.core.frames import GeoPoint, LocalFrame
    from companion.profiles import apply_overrides
    from companion.service.fleet import Fix, Fleet
    from companion.service.mission import Mission

    p = apply_overrides(load_profile("two_relays"), {"radio.mode": mode})
    roles = {**{s: "relay" for s in relays}, **{s: "tracker" for s in trackers}}
    fleet = Fleet(roles)
    mission = Mission(make_engine(p), LocalFrame(GeoPoint(47.0, 8.0, 0.0)), fleet,
                      relay_sysids=tuple(relays), range_m=50e3, mode=mode, altitude_m=1000.0)  # fmt: skip
    for sid, (x, y) in {**relays, **trackers}.items():
        fleet.heartbeat(sid, mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 15, 4, 0.0)
        v = fleet.get(sid)
        assert v is not None
        v.fix = Fix(0.0, x, y, 1000.0, 20.0, 0.0, 47.0, 8.0, 1000.0)
        if sid in trackers:
            mission.observe_tracker(sid, v.fix)
    return mission


def test_the_k_relay_network_links_relays_and_needs_both() -> None:
    """Trackers at 0 and 130 km, R = 50 km: neither relay alone reaches both, the two relays (45 km apart,
    each 42.5 km from its tracker) connect them through their relay-relay link, in both modes."""
    relays = {1: (42.5e3, 0.0), 11: (87.5e3, 0.0)}
    trackers = {2: (0.0, 0.0), 3: (130e3, 0.0)}
    for mode in ("multi", "single"):
        m = _mission_with_fixes(relays, trackers, mode)
        net = m.network(0.0)
        assert net.connected is True, mode
        assert set(net.nodes) == {1, 11, 2, 3}
        assert {frozenset(e) for e in net.edges} == {frozenset(e) for e in ((2, 1), (1, 11), (3, 11))}
        far = _mission_with_fixes({1: (42.5e3, 0.0), 11: (100e3, 0.0)}, trackers, mode)
        assert far.network(0.0).connected is False


def test_a_joint_plan_needs_every_relay_and_follows_a_range_change() -> None:
    m = _mission_with_fixes({1: (10e3, 0.0), 11: (-10e3, 0.0)}, {2: (0.0, 0.0), 3: (30e3, 0.0)})
    paths = m.plan_if_due(0.0)
    assert paths is not None and set(paths) == {1, 11} and m.counts["plans"] == 1
    assert m.plan_payload() is not None and set(m.plan_payload()["relays"]) == {"1", "11"}
    m.reconfigure(range_m=80e3, mode="single", algorithm="hybrid")  # RLY_ALGO names one-relay planners
    assert m.plan_if_due(2.0) is not None
    assert m.multi is not None and m.multi.config.planner.range_m == 80e3 and m.mode == "single"
    assert m.multi.planner.name == "joint" and m.counts["reconfigure_algorithm_ignored"] == 1
    v = m.fleet.get(11)
    v.fix = None  # relay 11 lost its fix (a reboot): no joint plan without it
    assert m.plan_if_due(4.0) is None and m.counts["plan_skipped_no_relay"] == 1
