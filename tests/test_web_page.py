"""The operator's page in a real browser (Debian's chromium under Playwright), fed scripted Bus payloads."""

from __future__ import annotations

import asyncio
import json
import urllib.error
import urllib.request
from typing import Any

import pytest
from web_support import browser_page, scripted_fleet

from companion.errors import EndpointError
from companion.service.bus import Bus
from companion.web.server import WebServer, parse_address

pytestmark = pytest.mark.timeout(120)


async def _http(
    url: str, data: bytes | None = None, headers: dict[str, str] | None = None
) -> tuple[int, Any]:
    def go() -> tuple[int, Any]:
        req = urllib.request.Request(url, data=data, headers=headers or {})
        try:
            with urllib.request.urlopen(req, timeout=10) as r:
                return r.status, json.loads(r.read())
        except urllib.error.HTTPError as exc:
            return exc.code, json.loads(exc.read() or b"null")

    return await asyncio.get_running_loop().run_in_executor(None, go)


async def _wait_text(page: Any, selector: str, text: str) -> None:
    await page.wait_for_function(
        "([s, t]) => (document.querySelector(s)?.textContent || '').includes(t)",
        arg=[selector, text],
        timeout=20_000,
    )


async def test_page_names_the_fleet_updates_and_flips_on_partition() -> None:
    bus = Bus()
    calls: list[tuple[str, str]] = []

    def operator(action: str, source: str) -> tuple[bool, str]:
        calls.append((action, source))
        return True, f"guidance {action}d"

    web = WebServer(bus, "127.0.0.1:0", operator=operator, info={"profile": "scripted", "mode": "single"})
    web.bind()
    task = asyncio.create_task(web.run())
    try:
        scripted_fleet(bus, 10.0)
        async with browser_page(web.url) as (page, watch):
            await _wait_text(page, "#banner-state", "CONNECTED")
            assert "single-hop" in await page.text_content("#banner-detail")
            assert "3.0 km" in await page.text_content("#banner-detail")
            rows = await page.eval_on_selector_all(
                "#vehicles tbody tr", "rs => rs.map(r => [r.cells[0].textContent, r.cells[1].textContent])"
            )
            assert ["1", "relay"] in rows and ["2", "tracker"] in rows and ["3", "tracker"] in rows
            assert ["101", "target"] in rows
            # it updates: a later tick shows the new service time
            scripted_fleet(bus, 42.0)
            await _wait_text(page, "#clock", "42.0 s")
            # the scripted scenario partitions the network: the banner flips
            scripted_fleet(bus, 44.0, partitioned=True)
            await _wait_text(page, "#banner-state", "PARTITIONED")
            assert await page.get_attribute("#banner", "data-state") == "partitioned"
            # back together
            scripted_fleet(bus, 46.0)
            await _wait_text(page, "#banner-state", "CONNECTED")
            # the operator controls go through the hook
            await page.click("#pause")
            await _wait_text(page, "#control-result", "guidance paused")
            await page.click("#resume")
            await _wait_text(page, "#control-result", "guidance resumed")
            assert calls == [("pause", "web"), ("resume", "web")]
            assert watch.errors == []
            assert watch.requests, "the page made no request?"
            assert watch.off_machine() == []
    finally:
        web.stop()
        await asyncio.wait_for(task, 10)


async def test_token_guards_state_and_controls_and_the_page_passes_it() -> None:
    bus = Bus()
    calls: list[str] = []
    web = WebServer(bus, "127.0.0.1:0", operator=lambda a, s: (calls.append(a) is None, "ok"), token="s3cret")
    web.bind()
    task = asyncio.create_task(web.run())
    base = f"http://127.0.0.1:{web.port}"
    try:
        scripted_fleet(bus, 5.0, partitioned=True)
        assert (await _http(base + "/api/state"))[0] == 401
        status, body = await _http(base + "/api/state?token=s3cret")
        assert status == 200 and body["network"]["connected"] is False
        post = json.dumps({"action": "pause"}).encode()
        assert (await _http(base + "/api/operator", post, {"Content-Type": "application/json"}))[0] == 401
        # another site open in the operator's browser may not drive the controls, token or not
        evil = {
            "Content-Type": "application/json",
            "Origin": "http://evil.example",
            "X-Companion-Token": "s3cret",
        }
        assert (await _http(base + "/api/operator", post, evil))[0] == 403
        bad = json.dumps({"action": "land"}).encode()
        assert (await _http(base + "/api/operator?token=s3cret", bad))[0] == 400
        assert calls == []
        async with browser_page(web.url) as (page, watch):
            assert web.url.endswith("?token=s3cret")
            await _wait_text(page, "#banner-state", "PARTITIONED")
            await page.click("#pause")
            await _wait_text(page, "#control-result", "pause: done")
            assert calls == ["pause"]
            assert watch.errors == [] and watch.off_machine() == []
    finally:
        web.stop()
        await asyncio.wait_for(task, 10)


async def test_without_a_hook_the_controls_are_disabled_and_the_api_says_so() -> None:
    bus = Bus()
    web = WebServer(bus, "127.0.0.1:0")
    web.bind()
    task = asyncio.create_task(web.run())
    try:
        status, body = await _http(f"http://127.0.0.1:{web.port}/api/operator",
                                   json.dumps({"action": "resume"}).encode())  # fmt: skip
        assert status == 503 and "no operator" in body["text"]
        scripted_fleet(bus, 1.0)
        async with browser_page(web.url) as (page, watch):
            await _wait_text(page, "#banner-state", "CONNECTED")
            assert await page.is_disabled("#pause") and await page.is_disabled("#resume")
            assert watch.errors == []
    finally:
        web.stop()
        await asyncio.wait_for(task, 10)


def test_addresses_and_tokens() -> None:
    assert parse_address("127.0.0.1:0") == ("127.0.0.1", 0)
    assert parse_address("[::1]:8080") == ("::1", 8080)
    assert parse_address("localhost:80") == ("127.0.0.1", 80)
    for bad in ("8080", "127.0.0.1:", "127.0.0.1:99999", "example.com:80", ":80", "1.2.3.4:x"):
        with pytest.raises(EndpointError, match="--web"):
            parse_address(bad)
    assert WebServer(Bus(), "127.0.0.1:0").token is None
    exposed = WebServer(Bus(), "0.0.0.0:0")  # not bound: only the token rule is checked
    assert exposed.token and len(exposed.token) >= 20 and f"token={exposed.token}" in exposed.url


async def test_a_busy_port_is_one_clear_error() -> None:
    first = WebServer(Bus(), "127.0.0.1:0")
    first.bind()
    try:
        with pytest.raises(EndpointError, match=f"--web 127.0.0.1:{first.port}: cannot listen"):
            WebServer(Bus(), f"127.0.0.1:{first.port}").bind()
    finally:
        first.stop()
        await first.run()  # stops at once (should_exit set before serving) and closes the socket
