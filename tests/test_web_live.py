"""End to end: ``companion run ci --sim --web 127.0.0.1:0`` in a child process, its page in chromium.

The page names the fleet, shows the network state and the running truth ratio; pause on the page stops
the companion's guidance to the relay on the MAVLink side (read back from the run's tlog: no guidance
message leaves between the pause and the resume) and resume restarts it. ``companion replay ci --web``
plays the offline replay in the page (pause / resume pause the playback), and ``companion replay ci --tlog
FILE --web`` a log recorded by a real run."""

from __future__ import annotations

import asyncio
import json
import re
import signal
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from web_support import browser_page, fleet_shown, kill_cli, start_cli

from companion.mavlink.dialect import mavlink as mav
from companion.mavlink.tlog import read_tlog

pytestmark = pytest.mark.timeout(180)
GUIDANCE_IDS = {
    mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
    mav.MAVLINK_MSG_ID_COMMAND_INT,
    mav.MAVLINK_MSG_ID_MISSION_ITEM_INT,
}


def _guidance_times(tlog: Path, relay: int) -> list[float]:
    """Wall times of the guidance messages the companion sent to the relay."""
    out = []
    for t, msg in read_tlog(tlog):
        if msg.get_msgId() not in GUIDANCE_IDS or getattr(msg, "target_system", None) != relay:
            continue
        if msg.get_msgId() == mav.MAVLINK_MSG_ID_COMMAND_INT and msg.command != mav.MAV_CMD_DO_REPOSITION:
            continue
        out.append(t)
    return out


async def _wait_text(page: Any, selector: str, text: str, timeout_ms: float = 60_000) -> None:
    await page.wait_for_function(
        "([s, t]) => (document.querySelector(s)?.textContent || '').includes(t)",
        arg=[selector, text],
        timeout=timeout_ms,
    )


async def test_live_page_and_pause_resume_on_the_wire(tmp_path: Path) -> None:
    tlog = tmp_path / "run.tlog"
    # at x25 (an hour of vehicle time at most: the test stops it with SIGINT, as Ctrl-C would, once done)
    args = ["run", "ci", "--sim", "--web", "127.0.0.1:0", "--speedup", "25",
            "--duration", "3600", "--no-console", "--tlog", str(tlog)]  # fmt: skip
    proc, url, lines, reader = await start_cli(args)
    try:
        async with browser_page(url) as (page, watch):
            await fleet_shown(page, {1: "relay", 2: "tracker", 3: "tracker", 4: "tracker"})
            assert "multi-hop" in await page.text_content("#banner-detail")
            await _wait_text(page, "#ratio", "(truth)")  # the running score, from the sim's truth
            await _wait_text(page, "#health", "engaged")  # the relay driver streams guidance
            assert not await page.is_disabled("#pause")
            await page.click("#pause")
            await _wait_text(page, "#control-result", "pause: done")
            t_paused = time.time()
            await asyncio.sleep(3.0)  # 75 s of vehicle time
            t_resume = time.time()
            await page.click("#resume")
            await _wait_text(page, "#control-result", "resume: done")
            await asyncio.sleep(2.0)
            assert watch.errors == [] or all("WebSocket" in e for e in watch.errors), watch.errors
            assert watch.off_machine() == []
        proc.send_signal(signal.SIGINT)
        await asyncio.wait_for(proc.wait(), 60)
        await reader
    finally:
        await kill_cli(proc, reader)
    assert proc.returncode == 0, "".join(lines[-20:])
    sent = _guidance_times(tlog, relay=1)
    before = [t for t in sent if t < t_paused - 0.5]
    during = [t for t in sent if t_paused + 0.5 < t < t_resume]
    after = [t for t in sent if t > t_resume]
    assert before, "no guidance before the pause?"
    assert during == [], f"{len(during)} guidance messages to the relay while paused"
    assert after, "guidance did not restart after resume"


async def _service_time(page: Any) -> float:
    text = await page.text_content("#clock") or ""
    m = re.search(r"service time ([0-9.]+) s", text)
    assert m, text
    return float(m.group(1))


async def test_replay_plays_in_the_page_and_pauses(tmp_path: Path) -> None:
    report = tmp_path / "replay.json"
    args = ["replay", "ci", "--web", "127.0.0.1:0", "--web-speed", "60", "--duration", "3600",
            "--report", str(report), "--quiet"]  # fmt: skip
    proc, url, lines, reader = await start_cli(args)
    try:
        async with browser_page(url) as (page, watch):
            await _wait_text(page, "#clock", "replay at x60")
            await page.wait_for_selector('#vehicles tr[data-sysid="1"][data-role="relay"]', timeout=60_000)
            await _wait_text(page, "#ratio", "(truth)")
            await page.click("#pause")
            await _wait_text(page, "#control-result", "pause: done - replay paused at")
            await asyncio.sleep(0.6)  # the paused tick's state reaches the page
            t_paused = await _service_time(page)
            await asyncio.sleep(1.5)  # 90 s of replay time, were it playing
            assert await _service_time(page) == t_paused
            await page.click("#resume")
            await _wait_text(page, "#control-result", "resume: done")
            await page.wait_for_function(
                "(t) => parseFloat((document.querySelector('#clock').textContent"
                " .match(/service time ([0-9.]+)/) || [0, 0])[1]) > t",
                arg=t_paused,
                timeout=60_000,
            )
            assert watch.errors == [] and watch.off_machine() == []
        proc.send_signal(signal.SIGINT)  # ends the replay early; the report covers what was played
        await asyncio.wait_for(proc.wait(), 60)
        await reader
    finally:
        await kill_cli(proc, reader)
    assert proc.returncode == 0, "".join(lines[-20:])
    assert report.exists() and (tmp_path / "replay_connectivity.png").exists()


@pytest.mark.timeout(420)  # a live run to record, the log replayed twice (once at x10 in the page)
async def test_tlog_replay_plays_in_the_page(tmp_path: Path) -> None:
    """A log recorded by a real ``companion run ci --sim`` replayed with ``--web``: the page names the
    fleet, shows the banner and updates; the replay reports what the same log replayed unpaced reports."""
    from companion.offline.tlog import replay_tlog
    from companion.profiles import load_profile

    log, report = tmp_path / "live.tlog", tmp_path / "paced.json"
    rec = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "companion", "run", "ci", "--sim", "--duration", "120", "--speedup", "25",
        "--tlog", str(log), "--no-console",
        stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    _, err = await asyncio.wait_for(rec.communicate(), 150)
    assert rec.returncode == 0, err.decode()[-2000:]
    plain = await asyncio.to_thread(replay_tlog, load_profile("ci"), log, plots=False)
    args = ["replay", "ci", "--tlog", str(log), "--web", "127.0.0.1:0", "--web-speed", "10", "--web-hold",
            "--report", str(report), "--quiet", "--no-plots"]  # fmt: skip
    proc, url, lines, reader = await start_cli(args)
    try:
        async with browser_page(url) as (page, watch):
            await _wait_text(page, "#clock", "tlog replay at x10")
            assert "log live.tlog" in (await page.text_content("#profile") or "")
            await fleet_shown(page, {1: "relay", 2: "tracker", 3: "tracker", 4: "tracker"})
            assert "multi-hop" in (await page.text_content("#banner-detail") or "")
            t_seen = await _service_time(page)
            await page.wait_for_function(  # it updates: the replay's time moves on in the page
                "(t) => parseFloat((document.querySelector('#clock').textContent"
                " .match(/service time ([0-9.]+)/) || [0, 0])[1]) > t",
                arg=t_seen,
                timeout=60_000,
            )
            await _wait_text(page, "#health", "setpoints")  # the dry relay driver's guidance, counted
            # no truth in a log: the network on the logged fixes, counted as the replay goes
            await _wait_text(page, "#ratio", "no truth in a log; on the reported fixes: connected")
            await _wait_text(page, "#clock", "offline", timeout_ms=120_000)  # played to the end, held
            assert watch.errors == [] and watch.off_machine() == []
        proc.send_signal(signal.SIGINT)  # ends the hold
        await asyncio.wait_for(proc.wait(), 60)
        await reader
    finally:
        await kill_cli(proc, reader)
    assert proc.returncode == 0, "".join(lines[-20:])
    rep = json.loads(report.read_text())
    assert rep["tlog"]["speedup_source"] == "companion" and rep["truth_known"] is False
    # paced or not, the same replay: the same messages, plans and guidance
    for key in ("messages_in", "plans", "setpoints_sent", "duration_s"):
        assert rep[key] == plain[key], (key, rep[key], plain[key])
    assert rep["guidance_agreement"] == plain["guidance_agreement"]
    assert rep["guidance_agreement"]["compared"] > 0


def test_an_unusable_log_is_one_line_before_a_page(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from conftest import assert_usage_error

    from companion.cli import main
    from companion.mavlink.codec import MavCodec
    from companion.mavlink.tlog import TlogWriter

    garbage = tmp_path / "garbage.tlog"
    garbage.write_bytes(bytes(range(256)) * 8)
    gcs_only = tmp_path / "gcs.tlog"
    with TlogWriter(gcs_only) as w:
        gcs = MavCodec(255, 190)
        for k in range(5):
            hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)
            w.write(gcs.encode(hb), 1.7e9 + k)
    for log, needle in ((garbage, "not a usable tlog"), (gcs_only, "no usable GLOBAL_POSITION_INT")):
        code = main(["replay", "ci", "--tlog", str(log), "--web", "127.0.0.1:0", "--quiet"])
        line = assert_usage_error(code, capsys.readouterr().err, str(log), needle)
        assert "page" not in line  # said before a page was served (no start-up line)
