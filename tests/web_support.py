"""Helpers for the operator-page tests: Debian's chromium under Playwright, a recorder of every request,
the CLI in a child process with its page URL, and scripted Bus payloads (a relay, two trackers, a target)
that can partition."""

from __future__ import annotations

import asyncio
import contextlib
import re
import sys
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import urlsplit

from companion.service.bus import Bus

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


@dataclass
class PageWatch:
    """Every request URL the page made, every JS error and console error."""

    requests: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)

    def off_machine(self) -> list[str]:
        return [
            u
            for u in self.requests
            if urlsplit(u).scheme not in ("data", "about") and urlsplit(u).hostname != "127.0.0.1"
        ]


@contextlib.asynccontextmanager
async def browser_page(url: str) -> AsyncIterator[tuple[Any, PageWatch]]:
    """A headless chromium page opened at ``url``; requests off 127.0.0.1 are recorded and aborted."""
    from playwright.async_api import async_playwright

    watch = PageWatch()
    async with async_playwright() as p:
        browser = await p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = await browser.new_page(viewport={"width": 1500, "height": 1000})

            async def route(r: Any) -> None:
                watch.requests.append(r.request.url)
                host = urlsplit(r.request.url).hostname
                await (r.continue_() if host == "127.0.0.1" else r.abort())

            await page.route("**/*", route)
            page.on("request", lambda req: watch.requests.append(req.url))
            page.on("websocket", lambda ws: watch.requests.append(ws.url.replace("ws://", "http://", 1)))
            page.on("pageerror", lambda exc: watch.errors.append(f"pageerror: {exc}"))
            page.on(
                "console", lambda m: watch.errors.append(f"console: {m.text}") if m.type == "error" else None
            )
            await page.goto(url)
            yield page, watch
        finally:
            await browser.close()


async def start_cli(
    args: list[str],
) -> tuple[asyncio.subprocess.Process, str, list[str], asyncio.Task[None]]:
    """``python -m companion ARGS`` in a child; its page URL (from the start-up line on stderr), the stderr
    lines so far (kept up to date) and the task that reads them (a full pipe would stall the child)."""
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "companion",
        *args,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    lines: list[str] = []
    url: asyncio.Future[str] = asyncio.get_running_loop().create_future()

    async def drain() -> None:
        assert proc.stderr is not None
        while line := (await proc.stderr.readline()).decode():
            lines.append(line)
            m = re.search(r"page (http://127\.0\.0\.1:\d+/)", line)
            if m and not url.done():
                url.set_result(m.group(1))
        if not url.done():
            url.set_exception(AssertionError("no page URL on stderr:\n" + "".join(lines)))

    async def drain_stdout() -> None:
        assert proc.stdout is not None
        while await proc.stdout.read(65536):
            pass

    async def drain_both() -> None:
        await asyncio.gather(drain(), drain_stdout())

    reader = asyncio.create_task(drain_both())
    try:
        return proc, await asyncio.wait_for(url, 60), lines, reader
    except BaseException:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        raise


async def kill_cli(proc: asyncio.subprocess.Process, reader: asyncio.Task[None]) -> None:
    """The end of a :func:`start_cli` child in a test's ``finally``: killed if still running, reader off."""
    if proc.returncode is None:
        proc.kill()
        await proc.wait()
    reader.cancel()


async def fleet_shown(page: Any, roles: dict[int, str], timeout_ms: float = 60_000) -> None:
    """The page's vehicle table names each system id with its role, and the banner has a state."""
    for sysid, role in roles.items():
        await page.wait_for_selector(f'#vehicles tr[data-sysid="{sysid}"][data-role="{role}"]',
                                     timeout=timeout_ms)  # fmt: skip
    await page.wait_for_function(
        "['connected', 'partitioned'].includes(document.querySelector('#banner').dataset.state)",
        timeout=timeout_ms,
    )


def scripted_fleet(bus: Bus, t_s: float, *, partitioned: bool = False) -> None:
    """Publish one status tick of a small scripted fleet: relay 1, trackers 2 and 3, target 101.

    ``partitioned``: tracker 3 is 9 km from the relay (range 3 km) and the network estimate says so."""
    far = 9000.0 if partitioned else 1500.0
    pos = {1: (0.0, 0.0), 2: (-1200.0, 400.0), 3: (far, 200.0), 101: (-1000.0, 600.0)}
    roles = {1: "relay", 2: "tracker", 3: "tracker", 101: "target"}
    estimates: list[dict[str, Any]] = []
    for sysid, role in roles.items():
        bus.publish(
            f"vehicle/{sysid}/state",
            {
                "sysid": sysid,
                "role": role,
                "autopilot": "ardupilot",
                "mav_type": "multirotor",
                "mode": "GUIDED",
                "armed": True,
                "stale": False,
                "boots": 1,
            },
            retain=True,
        )
        x, y = pos[sysid]
        estimates.append({
            "t_s": t_s, "sysid": sysid, "role": role, "x_m": x, "y_m": y, "vx_mps": 5.0, "vy_mps": 0.0,
            "lat_deg": 0.0, "lon_deg": 0.0, "alt_m": 50.0, "stale": False, "estimated": role == "tracker",
        })  # fmt: skip
    bus.publish("web/estimates", {"t_s": t_s, "estimates": estimates})  # as companion.web.extras does
    p3 = 0.0 if partitioned else 0.97
    bus.publish(
        "network",
        {
            "t_s": t_s,
            "mode": "single",
            "range_m": 3000.0,
            "probability": 0.4 if partitioned else 0.95,
            "connected": not partitioned,
            "nodes": [2, 3, 1],
            "edges": [[2, 1]] if partitioned else [[2, 1], [3, 1]],
        },
    )
    bus.publish(
        "network/links",
        {
            "t_s": t_s,
            "links": [[1, 2, 0.99], [1, 3, p3]],
            "radius_m": {"2": 150.0, "3": 150.0},
            "relay_m": [0.0, 0.0],
            "guidance_m": [100.0, 50.0],
            "plan_m": [[0.0, 0.0], [100.0, 50.0], [200.0, 80.0]],
        },
    )
    bus.publish(
        "relay/plan",
        {
            "t_s": t_s,
            "algorithm": "hybrid",
            "speed_mps": 10.0,
            "yaw_rad": 0.0,
            "probability": 0.95,
            "latency_ms": 3.0,
            "path": [],
            "path_m": [[0.0, 0.0], [100.0, 50.0], [200.0, 80.0]],
        },
    )
    bus.publish(
        "service/status",
        {
            "state": "online",
            "profile": "scripted",
            "t_s": t_s,
            "speedup": 1.0,
            "plans": int(t_s),
            "messages_in": 10 * int(t_s),
        },
        retain=True,
    )
