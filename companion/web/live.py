"""``--web HOST:PORT`` on a live run: what :mod:`companion.service.runtime` calls (three lines there).

>>> svc.web = make_web(svc, "127.0.0.1:0")  # in before_run; binds now (EndpointError naming the address)
>>> svc.web.url                              # for the start-up banner
>>> svc.web.spawn(tg)                        # in spawn_optional: the server and the extras publisher
>>> await svc.web.stop()                     # in before_stop: graceful, at most ~STOP_WALL_S

The operator hook is ``svc.operator_request(action, source)`` when the service has one, else the relay
driver's ``operator_request``; without either the page's controls are disabled (and say so).
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from typing import Any

from companion.errors import EndpointError
from companion.web.extras import ExtrasPublisher, TruthScorer
from companion.web.server import STOP_WALL_S, WebServer

DEFAULT_ADDRESS = "127.0.0.1:8765"


def operator_hook(svc: Any) -> Any:
    """The service's pause / resume hook, or None."""
    for owner in (svc, getattr(svc, "driver", None)):
        hook = getattr(owner, "operator_request", None)
        if callable(hook):
            return hook
    return None


def page_info(svc: Any) -> dict[str, Any]:
    p = svc.profile
    return {
        "profile": p.name,
        "kind": "live",
        "mode": p.radio.mode,
        "range_m": p.radio.range_km * 1000.0,
        "origin": {"lat_deg": p.origin.lat_deg, "lon_deg": p.origin.lon_deg},
        "relay": svc.relay_sysid,
        "relays": list(svc.mission.relay_sysids),
        "roles": {str(v.sysid): v.role for v in p.vehicles},
        "tile_url": p.web.tile_url,
    }


@dataclass
class LiveWeb:
    """The page of a live run: its server, the extras publisher and their tasks."""

    server: WebServer
    extras: ExtrasPublisher
    tasks: list[asyncio.Task[None]] = field(default_factory=list)

    @property
    def url(self) -> str:
        return self.server.url

    def spawn(self, tg: asyncio.TaskGroup) -> None:
        self.tasks = [tg.create_task(self.server.run(), name="web"),
                      tg.create_task(self.extras.run(), name="web-extras")]  # fmt: skip

    async def stop(self) -> None:
        self.server.stop()
        if self.tasks:
            await asyncio.wait(self.tasks[:1], timeout=STOP_WALL_S + 0.5)
        for t in self.tasks:
            t.cancel()  # no-op for a task that returned


def make_web(svc: Any, address: str, *, fallback_port: bool = False) -> LiveWeb:
    """The page of ``svc``, bound. ``fallback_port``: when the (default) port is taken, any free one (the
    demo's default; a port the user asked for is an error instead)."""
    web = WebServer(svc.bus, address, operator=operator_hook(svc), info=page_info(svc))
    try:
        web.bind()
    except EndpointError:
        if not fallback_port:
            raise
        web = WebServer(svc.bus, f"{web.host}:0", operator=operator_hook(svc), info=page_info(svc))
        web.bind()
    p = svc.profile
    trackers = [v.sysid for v in p.by_role("tracker")]

    def truth() -> tuple[str, float] | None:
        if svc.truth_path and svc.truth_offset_s is not None:
            return str(svc.truth_path), float(svc.truth_offset_s)
        return None

    extras = ExtrasPublisher(
        svc, svc.bus, svc.clock.now_s, truth=truth,
        scorer=TruthScorer(p.radio.range_km * 1000.0, p.radio.mode, trackers, svc.relay_sysid,
                           svc.mission.relay_sysids),
        watched=lambda: web.page.clients > 0,  # the demo serves the page by default: free when unwatched
    )  # fmt: skip
    return LiveWeb(web, extras)
