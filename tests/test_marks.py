"""Loop marks (companion.service.marks): the DEBUG_VECT codec, the feed, the replay's plan runner, and a
live run over loopback that writes them and a replay that follows them."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from service_support import FakeVehicle, free_udp_port, open_peer, wait_for

from companion.commands.options import RunOptions
from companion.core.engine import RelayPlan
from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import mavlink as mav
from companion.mavlink.tlog import read_tlog
from companion.offline.tlog import TlogReplay
from companion.profiles import parse_profile
from companion.service.marks import (
    APPLIED,
    BEGAN,
    KINDS,
    STALE,
    LogPlanRunner,
    Mark,
    MarkFeed,
    loop_mark,
    read_mark,
)
from companion.service.plan_runner import PlanOutcome
from companion.service.service import Service


@settings(max_examples=200, deadline=None)
@given(kind=st.sampled_from(sorted(KINDS)), t_s=st.floats(0.0, 1e7), number=st.integers(0, 2**24))
def test_a_mark_survives_the_wire(kind: int, t_s: float, number: int) -> None:
    """Encoded by the companion's codec and decoded from the bytes: the kind, the number, and the service
    time to the microsecond it is carried in."""
    codec = MavCodec(1, 191)
    (msg,) = MavCodec(255, 190).decode(codec.encode(loop_mark(kind, t_s, number)))
    mark = read_mark(msg)
    assert mark is not None and mark.kind == kind and mark.number == number
    assert abs(mark.t_s - t_s) <= 0.5e-6 + 4 * math.ulp(max(t_s, 1.0))  # rounded to whole microseconds


def test_other_debug_vectors_are_not_marks() -> None:
    codec = MavCodec(1, 191)
    others = [mav.MAVLink_debug_vect_message(b"plan", 5, 0.0, 1.0, 0.0),  # another name
              mav.MAVLink_debug_vect_message(b"mark", 5, 7.0, 1.0, 0.0),  # no such kind
              mav.MAVLink_debug_vect_message(b"mark", 5, 0.5, 1.0, 0.0),
              mav.MAVLink_named_value_float_message(5, b"mark", 0.0)]  # fmt: skip
    for msg in others:
        (back,) = MavCodec(255, 190).decode(codec.encode(msg))
        assert read_mark(back) is None, msg


def _plan() -> tuple[RelayPlan, ...]:
    return ()


def test_the_feed_hands_out_only_the_mark_that_comes_next() -> None:
    feed = MarkFeed()
    feed.pending.extend([Mark(STALE, 1.0, 0), Mark(BEGAN, 2.0, 1)])
    assert feed.take_began() is None  # a stale check comes first: no plan here
    assert feed.take(STALE) == Mark(STALE, 1.0, 0) and feed.take_began() == 2.0 and not feed.pending
    assert feed.counts == {"marks_stale": 1, "marks_began": 1}


def test_the_log_runner_applies_where_the_applied_mark_is() -> None:
    """In line live (the applied mark next): handed back at once, stamped with the mark; on a worker (the
    mark later): held until the replay reaches it; a plan never applied live is counted at the end, and so
    is an applied mark with no plan."""
    feed = MarkFeed()
    runner = LogPlanRunner(feed)
    got: list[PlanOutcome] = []
    feed.pending.append(Mark(APPLIED, 10.25, 1))
    runner.submit(10.0, _plan, got.append)
    assert [o.t_s for o in got] == [10.25] and not feed.pending
    runner.submit(12.0, _plan, got.append)  # no mark pending: held
    assert len(got) == 1
    runner.apply_next(13.5)
    assert [o.t_s for o in got] == [10.25, 13.5]
    runner.apply_next(14.0)  # nothing held
    runner.submit(16.0, _plan, got.append)
    runner.finish()
    assert feed.counts["marks_unmatched"] == 2 and len(got) == 2


def test_a_failing_plan_is_handed_back_at_once() -> None:
    feed = MarkFeed()
    runner = LogPlanRunner(feed)
    got: list[PlanOutcome] = []

    def boom() -> tuple[RelayPlan, ...]:
        raise RuntimeError("planner bug")

    runner.submit(3.0, boom, got.append)
    assert len(got) == 1 and isinstance(got[0].error, RuntimeError) and got[0].t_s == 3.0
    runner.finish()
    assert feed.counts["marks_unmatched"] == 0


async def test_a_live_run_marks_its_plans_and_a_stale_vehicle_and_the_replay_follows(tmp_path: Path) -> None:
    """Over UDP on 127.0.0.1 with hand-driven vehicles at x5: the tlog holds a ``began`` and an
    ``applied`` mark for every plan (in line: one right after the other) and a ``stale`` mark once tracker
    3 has been silent for the stale timeout; the replay of that log plans exactly the live plans and finds
    tracker 3 stale once, where the mark says."""
    port, log = free_udp_port(), tmp_path / "live.tlog"
    profile = parse_profile({"name": "marks", "origin": {"lat_deg": 47.397742, "lon_deg": 8.545594,
                                                         "alt_m": 488.0},
                             "vehicles": [{"sysid": 1, "role": "relay"}, {"sysid": 2, "role": "tracker"},
                                          {"sysid": 3, "role": "tracker"}]})  # fmt: skip
    opts = RunOptions(profile=profile, mavlink=[f"udpin:127.0.0.1:{port}"], speedup=5.0, console=False,
                      tlog=str(log))  # fmt: skip
    svc = Service(opts)
    run = asyncio.create_task(svc.run())
    await wait_for(lambda: svc.started, 5)
    peers = {s: await open_peer(s, 1) for s in (1, 2, 3)}
    fleet = {s: FakeVehicle(p, ("127.0.0.1", port)) for s, p in peers.items()}
    try:
        for k in range(40):  # 4 s of wall time, 20 s of vehicle time; tracker 3 silent after 1 s of wall
            for sid, v in fleet.items():
                if sid != 3 or k < 10:
                    v.heartbeat()
                    v.position(10_000 + 500 * k, lat_e7=473977418 + 300 * sid * k)
            await asyncio.sleep(0.1)
        assert await wait_for(lambda: svc.fleet.counts["stale"] == 1, 5)
    finally:
        svc.stop()
        live = await asyncio.wait_for(run, 20)
        for p in peers.values():
            p.close()
    marks = [(m.kind, m.t_s) for _, msg in read_tlog(log) if (m := read_mark(msg)) is not None]
    kinds = [k for k, _ in marks]
    assert live["plans"] > 3 and kinds.count(BEGAN) == kinds.count(APPLIED) == live["plans"]
    pairs = [marks[i : i + 2] for i, k in enumerate(kinds) if k == BEGAN]
    assert all(p[1] == (APPLIED, p[0][1]) for p in pairs), pairs  # in line: applied at its own time
    (t_stale,) = [t for k, t in marks if k == STALE]
    assert t_stale > svc.fleet.stale_after_s
    replay = TlogReplay(profile, log)
    replay.run()
    rep = replay.report(plots=False)
    # its fleet is the recording service's at the log's speed-up (the timeouts, the offset window)
    fleet_of = {"live": svc.fleet, "replay": replay.fleet}
    windows = {k: f.get(2).timebase.window_s for k, f in fleet_of.items()}  # type: ignore[union-attr]
    assert windows["replay"] == pytest.approx(windows["live"], rel=1e-4) and windows["live"] == 150.0
    assert replay.fleet.stale_after_s == pytest.approx(svc.fleet.stale_after_s, rel=1e-4)
    assert rep["tlog"]["plans_at"] == "marks" and rep["plans"] == live["plans"]
    assert rep["counters"]["fleet"]["stale"] == 1 and rep["tlog"]["marks_stale"] == 1
