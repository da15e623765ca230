"""Several relays on the operator page: the extras' ``network/links`` carries each relay's position, plan,
next guidance point and engagement (from a two_relays flight through the service's logic), the page's
truth score is the k-relay one, and the page in a real browser (Debian's chromium under Playwright) draws
each relay's plan and guidance point in its colour and lists each relay by system id."""

from __future__ import annotations

import asyncio
import json
from typing import Any

import numpy as np
import pytest
from web_support import browser_page, scripted_fleet

from companion.offline.profile import ProfileReplay
from companion.profiles import load_profile
from companion.service.bus import Bus
from companion.service.report import score_truth
from companion.web.extras import TruthScorer, links_payload
from companion.web.relays import drivers_of
from companion.web.server import WebServer

pytestmark = pytest.mark.timeout(300)
COLOURS = {1: (0x6B, 0x21, 0xA8), 11: (0xC0, 0x56, 0x21)}  # relays.js RELAY_COLOURS, in relay order


@pytest.fixture(scope="module")
def flown() -> ProfileReplay:
    r = ProfileReplay(load_profile("two_relays"), duration_s=240.0)
    r.run()
    return r


def test_links_carry_each_relays_plan_guidance_and_engagement(flown: ProfileReplay) -> None:
    r = flown
    r.drivers[1].operator_request_at("pause", "test", r.t_s)  # relay 1 paused: it sends nothing now
    links = links_payload(r.mission, r.t_s, drivers_of(r))
    rows = {row["sysid"]: row for row in links["relays"]}
    assert list(rows) == [1, 11]
    one, eleven = rows[1], rows[11]
    assert one["state"] == "paused" and one["guidance_m"] is None and one["mode"] == "GUIDED"
    assert eleven["state"] == "engaged" and eleven["guidance"] == "setpoint"
    target = r.drivers[11].last_target
    assert target is not None
    assert eleven["setpoints_sent"] > 100
    assert eleven["guidance_m"] == [round(target.x_m, 1), round(target.y_m, 1)]
    for sid, row in rows.items():
        assert row["plan_m"] == np.asarray(r.mission.paths[sid].points_m).round(1).tolist()
        st = r.mission.relay_state(r.t_s, sid)
        assert st is not None
        assert row["relay_m"] == [round(st.x_m, 1), round(st.y_m, 1)]
    assert rows[1]["plan_m"] != rows[11]["plan_m"]
    relays_linked = {a for a, _b, _p in links["links"] if a in (1, 11)}
    assert relays_linked == {1, 11}  # each relay's links to the trackers
    assert links["plan_m"] == rows[1]["plan_m"]  # the one-relay fields: the first relay's


def test_the_page_truth_score_is_the_k_relay_score(flown: ProfileReplay) -> None:
    r = flown
    p = r.profile
    trackers = [v.sysid for v in p.by_role("tracker")]
    sc = TruthScorer(p.radio.range_km * 1000.0, p.radio.mode, trackers, 1, (1, 11))
    steps = [(t, {s: xy[k] for s, xy in r.truth_xy.items()}) for k, t in enumerate(r.truth_t)]
    out = [*sc.steps(steps[:40]), *sc.steps(steps[40:])]  # in two batches, as the publisher feeds it
    ref = score_truth(r.truth(), p.radio.range_km * 1000.0, p.radio.mode, trackers=trackers, relays=(1, 11))
    assert out[-1]["connected_s"] == ref["connected_s"] and out[-1]["ideal_s"] == ref["ideal_s"]
    # k relays: a step the two relays connect and no single relay could is counted in the ideal too
    far = {2: (0.0, 0.0), 3: (130e3, 0.0), 1: (42.5e3, 0.0), 11: (87.5e3, 0.0)}
    k2 = TruthScorer(50e3, "multi", [2, 3], 1, (1, 11))
    first = k2.steps([(0.0, far), (2.0, far)])[0]
    assert first == {"t_s": 0.0, "connected": True, "ideal": True, "connected_s": 2.0, "ideal_s": 2.0,
                     "ratio": 1.0}  # fmt: skip
    one = TruthScorer(50e3, "multi", [2, 3], 1)
    assert one.steps([(0.0, far), (2.0, far)])[0]["ideal"] is False  # one relay: no placement connects them


def _two_relays(bus: Bus, t_s: float, states: dict[int, str], guidance: dict[int, Any]) -> None:
    scripted_fleet(bus, t_s)
    state = {"sysid": 11, "role": "relay", "autopilot": "px4", "mav_type": "quadrotor", "mode": "OFFBOARD",
             "armed": True, "stale": False, "boots": 1}  # fmt: skip
    bus.publish("vehicle/11/state", state, retain=True)
    bus.publish("network/links", {
        "t_s": t_s, "links": [[1, 2, 0.99], [11, 3, 0.9]], "radius_m": {"2": 150.0, "3": 150.0},
        "relay_m": [0.0, 0.0], "guidance_m": guidance[1], "plan_m": [[0.0, 0.0], [600.0, -400.0]],
        "relays": [
            {"sysid": 1, "relay_m": [0.0, 0.0], "plan_m": [[0.0, 0.0], [600.0, -400.0], [1200.0, -800.0]],
             "guidance_m": guidance[1], "state": states[1], "mode": "GUIDED", "guidance": "reposition",
             "setpoints_sent": 120},
            {"sysid": 11, "relay_m": [-800.0, -600.0], "plan_m": [[-800.0, -600.0], [-1400.0, -900.0]],
             "guidance_m": guidance[11], "state": states[11], "mode": "OFFBOARD", "guidance": "setpoint",
             "setpoints_sent": 80},
        ],
    })  # fmt: skip


async def _drawn(page: Any) -> dict[int, Any]:
    """What the page says it drew for each relay, and the canvas pixels near its guidance point and plan."""
    got = await page.evaluate("""() => {
        const c = document.getElementById("map"), ctx = c.getContext("2d");
        const drawn = JSON.parse(c.dataset.relays || "[]");
        const near = (p) => p
            ? Array.from(ctx.getImageData(Math.round(p[0]) - 1, Math.round(p[1]) - 1, 3, 3).data) : null;
        return drawn.map((d) => ({...d, at_guidance: near(d.guidance_px), at_plan: near(d.plan_px)}));
    }""")
    return {d["sysid"]: d for d in got}


def _has(pixels: list[int] | None, rgb: tuple[int, int, int], tol: int = 12) -> bool:
    """Some pixel of a 3 x 3 RGBA patch within ``tol`` of ``rgb``."""
    assert pixels is not None
    return any(max(abs(pixels[i + c] - rgb[c]) for c in range(3)) <= tol for i in range(0, len(pixels), 4))


async def _rows(page: Any) -> list[list[str]]:
    js = "rs => rs.map(r => [r.dataset.sysid, ...Array.from(r.cells, c => c.textContent)])"
    out: list[list[str]] = await page.eval_on_selector_all("#relays tbody tr", js)
    return out


async def test_the_page_draws_and_lists_each_relay() -> None:
    bus = Bus()
    web = WebServer(bus, "127.0.0.1:0", info={"profile": "two", "mode": "multi", "relays": [1, 11]})
    web.bind()
    task = asyncio.create_task(web.run())
    try:
        _two_relays(bus, 10.0, {1: "engaged", 11: "paused"}, {1: [600.0, -400.0], 11: None})
        async with browser_page(web.url) as (page, watch):
            await page.wait_for_selector('#relays tr[data-sysid="11"][data-state="paused"]', timeout=20_000)
            assert await page.is_visible("#relays-panel")
            rows = await _rows(page)
            assert [r[:4] for r in rows] == [["1", "\u25c6 1", "engaged", "GUIDED"],
                                             ["11", "\u25c6 11", "paused", "OFFBOARD"]]  # fmt: skip
            assert rows[0][-1] == "0.60, -0.40 km" and rows[1][-1] == "none"
            drawn = await _drawn(page)
            assert set(drawn) == {1, 11} and drawn[11]["guidance_px"] is None  # paused: no guidance point
            at = drawn[1]["at_guidance"]
            assert _has(at, COLOURS[1]) and not _has(at, COLOURS[11])
            for sid in (1, 11):  # each plan in its relay's colour
                assert drawn[sid]["colour"] == "#{:02x}{:02x}{:02x}".format(*COLOURS[sid])
                assert _has(drawn[sid]["at_plan"], COLOURS[sid]), (sid, drawn[sid])
            # relay 11 resumes, relay 1 is taken: the page follows
            _two_relays(bus, 12.0, {1: "paused", 11: "engaged"}, {1: None, 11: [-1100.0, -750.0]})
            await page.wait_for_selector('#relays tr[data-sysid="11"][data-state="engaged"]', timeout=20_000)
            drawn = await _drawn(page)
            assert drawn[1]["guidance_px"] is None and _has(drawn[11]["at_guidance"], COLOURS[11])
            assert (await _rows(page))[1][-1] == "-1.10, -0.75 km"
            assert watch.errors == [] and watch.off_machine() == []
        # one relay: no relays table (the one-relay page as before)
        bus2 = Bus()
        web2 = WebServer(bus2, "127.0.0.1:0", info={"profile": "one", "mode": "single"})
        web2.bind()
        task2 = asyncio.create_task(web2.run())
        try:
            scripted_fleet(bus2, 5.0)
            async with browser_page(web2.url) as (page, watch):
                await page.wait_for_selector('#vehicles tr[data-sysid="1"]', timeout=20_000)
                assert not await page.is_visible("#relays-panel")
                assert json.loads(await page.get_attribute("#map", "data-relays") or "[]") == []
                assert watch.errors == []
        finally:
            web2.stop()
            await asyncio.wait_for(task2, 10)
    finally:
        web.stop()
        await asyncio.wait_for(task, 10)
