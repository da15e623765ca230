"""The page's server: a uvicorn server on the service's own event loop, fed by a Bus subscription.

>>> web = WebServer(bus, "127.0.0.1:0", operator=svc.operator_request, info={...})  # EndpointError if bad
>>> web.bind()                    # the socket, now (so port 0 is known and a busy port fails at start-up)
>>> print(web.url)                # http://127.0.0.1:PORT/  (with ?token=... when bound elsewhere)
>>> task = tg.create_task(web.run())   # serves until stop(); no threads
>>> web.stop(); await task        # graceful: uvicorn closes the WebSockets (1012) and returns

Flow: ``bind()`` subscribes to :data:`TOPICS` on the Bus (``bus_queue`` messages each, drop oldest: the
flight loop's ``publish`` never waits) and pump tasks fold every message into
:class:`~companion.web.state.LiveState` at once; each WebSocket client is sent the latest snapshot at
most ``push_hz`` times per wall second (:mod:`companion.web.app`). uvicorn's own signal handlers are not
installed: SIGINT / SIGTERM belong to the service, which calls :meth:`stop`. The page's files are served
from memory (no file I/O, no thread pool).
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import logging
import secrets
import socket
from collections.abc import Callable
from typing import Any

import uvicorn

from companion.errors import EndpointError
from companion.service.bus import Bus, BusClosed, Subscription
from companion.web.app import OperatorHook, PageApp
from companion.web.state import LiveState

log = logging.getLogger("companion.web")
LOOPBACK = ("127.0.0.1", "::1")
#: what the page subscribes to: not ``relay/plan`` (the extras' ``network/links`` carries the path in ENU;
#: ``relay/plan``'s geodetic conversion would cost the flight loop ~2 ms a plan) nor
#: ``vehicle/+/estimate`` (built at every status tick while wanted; ``web/estimates`` brings them at the
#: page's rate): see :mod:`companion.web.extras`
TOPICS = ("service/#", "vehicle/+/state", "network/#", "ilp/#", "truth/#", "web/#")
STOP_WALL_S = 1


def parse_address(text: str, flag: str = "--web") -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:PORT`` for IPv6) -> (host, port); EndpointError naming the flag otherwise."""
    form = "expected HOST:PORT, e.g. 127.0.0.1:8080 (port 0: any free port)"
    host, sep, port_text = text.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not sep or not host or not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise EndpointError(f"{flag} {text!r}: {form}")
    try:
        ipaddress.ip_address(host)
    except ValueError:
        if host != "localhost":
            raise EndpointError(f"{flag} {text!r}: the host must be an IP address or localhost") from None
        host = "127.0.0.1"
    return host, int(port_text)


class _Server(uvicorn.Server):
    """uvicorn without its signal handlers (the service owns SIGINT / SIGTERM)."""

    @contextlib.contextmanager
    def capture_signals(self) -> Any:
        yield


class WebServer:
    """See the module docstring. ``info``: static facts for the page (profile, origin, range, roles)."""

    def __init__(
        self,
        bus: Bus,
        address: str,
        *,
        operator: OperatorHook | None = None,
        info: dict[str, Any] | None = None,
        push_hz: float = 3.0,
        bus_queue: int = 8192,
        token: str | None = None,
        on_feed: Callable[[str], None] | None = None,
    ) -> None:
        self.host, self.port = parse_address(address)
        self.bus = bus
        self.token = (
            token if token is not None else (None if self.host in LOOPBACK else secrets.token_urlsafe(18))
        )
        self.state = LiveState()
        self.state.info.update(info or {})
        self.page = PageApp(self.state, operator=operator, token=self.token, push_hz=push_hz)
        self.bus_queue = bus_queue
        self._sock: socket.socket | None = None
        self._server: _Server | None = None
        self._stopping = False
        self._subs: list[Subscription] = []

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        tail = f"?token={self.token}" if self.token else ""
        return f"http://{host}:{self.port}/{tail}"

    def bind(self) -> None:
        """Bind and listen now; EndpointError naming the address when it cannot."""
        if self._sock is not None:
            return
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((self.host, self.port))
            sock.listen(64)
            sock.setblocking(False)
        except OSError as exc:
            sock.close()
            raise EndpointError(
                f"--web {self.host}:{self.port}: cannot listen: {exc.strerror or exc}"
            ) from exc
        self._sock = sock
        self.port = int(sock.getsockname()[1])
        if not self._subs:  # subscribe now: what is published before run() starts is not lost
            self._subs = self._subscribe()

    def stop(self) -> None:
        """Ask the server to finish (graceful; the run task returns within about ``STOP_WALL_S``)."""
        self._stopping = True
        self.page.closing = True
        if self._server is not None:
            self._server.should_exit = True

    def _subscribe(self) -> list[Subscription]:
        return [self.bus.subscribe(t, maxsize=self.bus_queue) for t in TOPICS]

    async def _pump_one(self, sub: Subscription) -> None:
        feed = self.state.feed
        try:
            while True:
                topic, payload = await sub.get()
                feed(topic, payload)
                while (item := sub.get_nowait()) is not None:  # drain what is queued in one pass
                    feed(*item)
        except BusClosed:
            pass
        finally:
            sub.unsubscribe()

    async def _pump(self) -> None:
        subs, self._subs = self._subs or self._subscribe(), []
        async with asyncio.TaskGroup() as tg:
            for sub in subs:
                tg.create_task(self._pump_one(sub))

    async def run(self) -> None:
        self.bind()
        assert self._sock is not None
        config = uvicorn.Config(
            self.page.asgi,
            lifespan="off",
            log_config=None,
            access_log=False,
            ws="websockets-sansio",
            timeout_graceful_shutdown=STOP_WALL_S,
            ws_ping_interval=None,
        )
        self._server = _Server(config)
        if self._stopping:
            self._server.should_exit = True
        pump = asyncio.create_task(self._pump(), name="web-pump")
        try:
            await self._server.serve(sockets=[self._sock])
        finally:
            pump.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await pump
            if self._sock is not None:
                self._sock.close()
                self._sock = None
