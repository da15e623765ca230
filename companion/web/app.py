"""The Starlette app of the operator's page: static files, one WebSocket of state, the operator hook.

Routes::

    GET  /                 the page (companion/web/static/index.html)
    GET  /static/NAME      its scripts and style sheet (shipped in the package, read once at start-up and
                           served from memory; nothing from elsewhere)
    GET  /api/state        the current snapshot (JSON; the same object the WebSocket pushes)
    WS   /ws               pushes the snapshot at most ``push_hz`` times a second of wall time, and only
                           when it changed (latest wins: a slow browser gets fewer, newer snapshots; the
                           flight loop never waits on it - the Bus subscription in front drops oldest)
    POST /api/operator     {"action": "pause" | "resume"} -> {"ok": bool, "text": str}: calls the
                           operator hook ``operator(action, "web")`` (503 when the run has none)

Access: when a token is set (the page is bound to an address other than 127.0.0.1 / ::1), ``/api/*`` and
``/ws`` need it, as ``?token=`` or the ``X-Companion-Token`` header (the page passes on the ``?token=`` it
was opened with); a wrong or missing token is 401 (WebSocket close 1008). A request whose ``Origin`` is not
the page's own host is refused (403; WebSocket close 1008), so another web site open in the operator's
browser cannot drive the controls. Every response carries a Content-Security-Policy of 'self' only (plus,
for images only, the tile server of the profile's ``web.tile_url`` when it has one: see
:mod:`companion.web.tiles`).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import secrets
from collections.abc import Callable
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from starlette.applications import Starlette
from starlette.requests import HTTPConnection, Request
from starlette.responses import JSONResponse, Response
from starlette.routing import Route, WebSocketRoute
from starlette.types import ASGIApp, Receive, Scope, Send
from starlette.websockets import WebSocket, WebSocketDisconnect

from companion.web.state import LiveState

STATIC_DIR = Path(__file__).with_name("static")
OperatorHook = Callable[[str, str], tuple[bool, str]]
ACTIONS = ("pause", "resume")
CSP = "default-src 'self'; img-src 'self' data:; style-src 'self'; script-src 'self'; connect-src 'self'"


def content_policy(tile_url: str | None) -> str:
    """:data:`CSP`, with the tile server of ``tile_url`` (a checked template) allowed as an image source."""
    if not tile_url:
        return CSP
    from companion.web.tiles import tile_source

    return CSP.replace("img-src 'self' data:", f"img-src 'self' data: {tile_source(tile_url)}")


SEND_TIMEOUT_S = 5.0
STATIC_FILES = {
    "index.html": "text/html",
    "app.js": "text/javascript",
    "tiles.js": "text/javascript",
    "relays.js": "text/javascript",
    "style.css": "text/css",
}


def _finite(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    tolist = getattr(value, "tolist", None)
    return _finite(tolist()) if callable(tolist) else value


def to_json(obj: Any) -> str:
    """Strict JSON (NaN / inf as null, numpy values as numbers)."""
    try:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError):
        return json.dumps(_finite(obj), separators=(",", ":"), allow_nan=False, default=str)


class _SecurityHeaders:
    def __init__(self, app: ASGIApp, csp: str = CSP) -> None:
        self.app = app
        self.csp = csp.encode()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        async def send_with_headers(message: Any) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                headers.append((b"content-security-policy", self.csp))
                headers.append((b"x-content-type-options", b"nosniff"))
                headers.append((b"cache-control", b"no-store"))
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_with_headers)


class PageApp:
    """Holds the state and the hook; :attr:`asgi` is the Starlette app (see the module docstring)."""

    def __init__(
        self,
        state: LiveState,
        *,
        operator: OperatorHook | None = None,
        token: str | None = None,
        push_hz: float = 3.0,
        wall_s: Callable[[], float] | None = None,
    ) -> None:
        self.state = state
        self.operator = operator
        self.token = token
        self.push_period_s = 1.0 / push_hz
        self._wall_s = wall_s or (lambda: asyncio.get_running_loop().time())
        self._cache: tuple[int, str] | None = None
        self.clients = 0
        self.sent = 0
        self.closing = False
        self.operator_calls: list[tuple[str, bool, str]] = []
        #: the page's three files, read once (served from memory: no file I/O, no thread pool, on the loop)
        self.files = {name: ((STATIC_DIR / name).read_bytes(), kind) for name, kind in STATIC_FILES.items()}
        self.state.info["controls"] = {"available": operator is not None, "token_required": token is not None}
        routes = [
            Route("/", self._index),
            Route("/api/state", self._api_state),
            Route("/api/operator", self._api_operator, methods=["POST"]),
            WebSocketRoute("/ws", self._ws),
            Route("/static/{name}", self._static),
        ]
        csp = content_policy(self.state.info.get("tile_url"))
        self.asgi: ASGIApp = _SecurityHeaders(Starlette(routes=routes), csp)

    # --- access -----------------------------------------------------------------------------------------
    def _authorised(self, conn: HTTPConnection) -> bool:
        if self.token is None:
            return True
        given = conn.query_params.get("token") or conn.headers.get("x-companion-token") or ""
        return secrets.compare_digest(given.encode(), self.token.encode())

    @staticmethod
    def _same_origin(conn: HTTPConnection) -> bool:
        origin = conn.headers.get("origin")
        if origin is None or origin == "null":
            return origin is None
        return urlsplit(origin).netloc == conn.headers.get("host", "")

    def encoded(self) -> str:
        """The snapshot as JSON, re-encoded only when the state moved (shared by every client)."""
        v = self.state.version
        if self._cache is None or self._cache[0] != v:
            self._cache = (v, to_json(self.state.snapshot(self._wall_s())))
        return self._cache[1]

    # --- routes -----------------------------------------------------------------------------------------
    async def _index(self, request: Request) -> Response:
        return Response(self.files["index.html"][0], media_type="text/html")

    async def _static(self, request: Request) -> Response:
        hit = self.files.get(request.path_params["name"])
        if hit is None:
            return Response("not found", status_code=404, media_type="text/plain")
        return Response(hit[0], media_type=hit[1])

    async def _api_state(self, request: Request) -> Response:
        if not self._authorised(request):
            return JSONResponse({"error": "token required"}, status_code=401)
        return Response(self.encoded(), media_type="application/json")

    async def _api_operator(self, request: Request) -> Response:
        if not self._same_origin(request):
            return JSONResponse({"ok": False, "text": "cross-origin request refused"}, status_code=403)
        if not self._authorised(request):
            return JSONResponse({"ok": False, "text": "token required"}, status_code=401)
        try:
            body = await request.json()
        except (ValueError, UnicodeDecodeError):
            body = None
        action = body.get("action") if isinstance(body, dict) else None
        if action not in ACTIONS:
            return JSONResponse(
                {"ok": False, "text": f"action must be one of {', '.join(ACTIONS)}"}, status_code=400
            )
        if self.operator is None:
            return JSONResponse({"ok": False, "text": "no operator controls in this run"}, status_code=503)
        try:
            ok, text = self.operator(action, "web")
        except Exception as exc:  # the hook's failure is the operator's answer, not a crash of the page
            ok, text = False, f"{action} failed: {exc}"
        self.operator_calls.append((action, bool(ok), str(text)))
        del self.operator_calls[:-50]
        return JSONResponse({"ok": bool(ok), "text": str(text)})

    async def _ws(self, ws: WebSocket) -> None:
        if not self._same_origin(ws) or not self._authorised(ws):
            await ws.close(code=1008)
            return
        await ws.accept()
        self.clients += 1
        gone = asyncio.Event()

        async def drain() -> None:  # notice the browser leaving (we only send)
            with contextlib.suppress(WebSocketDisconnect, RuntimeError):
                while (await ws.receive())["type"] != "websocket.disconnect":
                    pass
            gone.set()

        reader = asyncio.create_task(drain())
        last = -1
        try:
            while not gone.is_set() and not self.closing:
                if self.state.version != last:
                    last = self.state.version
                    await asyncio.wait_for(ws.send_text(self.encoded()), SEND_TIMEOUT_S)
                    self.sent += 1
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(gone.wait(), self.push_period_s)
        except (WebSocketDisconnect, RuntimeError, TimeoutError, OSError):
            pass
        finally:
            self.clients -= 1
            reader.cancel()
            if not gone.is_set():
                with contextlib.suppress(Exception):
                    await ws.close(code=1001)
