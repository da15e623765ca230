"""The page's optional map tiles (``web.tile_url``): the template check, the CSP, and in chromium the page
asking a tile server on 127.0.0.1 (started here) for the tiles about the origin and drawing them."""

from __future__ import annotations

import asyncio
import io
import math
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest
from conftest import assert_usage_error, wait_for
from web_support import browser_page, scripted_fleet

from companion.cli import main
from companion.errors import ProfileError
from companion.profiles import load_profile, parse_profile
from companion.service.bus import Bus
from companion.web.app import CSP, content_policy
from companion.web.tiles import check_tile_url, tile_source

pytestmark = pytest.mark.timeout(120)
ORIGIN = (47.397742, 8.545594)  # the ci profile's
TILE_RGB = (255, 0, 255)  # colours nothing else on the map has: every tile, and the one under the origin
ORIGIN_TILE_RGB = (0, 255, 0)


def test_tile_templates() -> None:
    good = "https://tiles.example.org:8443/osm/{z}/{x}/{y}.png?key=abc"
    assert check_tile_url(good) == good
    assert tile_source(good) == "https://tiles.example.org:8443"
    for bad, why in (
        ("ftp://host/{z}/{x}/{y}.png", "http(s)"),
        ("http:///{z}/{x}/{y}.png", "http(s)"),
        ("host/{z}/{x}/{y}.png", "http(s)"),
        ("http://host/{z}/{x}.png", "lacks {y}"),
        ("http://host/tiles.png", "lacks {z}, {x}, {y}"),
        ("http://{s}.host/{z}/{x}/{y}.png", "unknown placeholder {s}"),
        ("http://host/{z}/{x}/{y}/{key}.png", "unknown placeholder {key}"),
        ("http://host/{z/{x}/{y}.png", "braces"),
        ("http://host/{z}/{x}/{y}.png tail", "white space"),
    ):
        with pytest.raises(ValueError) as exc:
            check_tile_url(bad)
        assert why in str(exc.value), (bad, str(exc.value))


def test_profile_key_and_content_policy(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = load_profile("ci").model_dump(mode="json")
    assert parse_profile(base).web.tile_url is None  # no key: no tiles, the CSP stays 'self' only
    assert content_policy(None) == CSP and "http" not in CSP
    url = "http://127.0.0.1:9/{z}/{x}/{y}.png"
    p = parse_profile({**base, "web": {"tile_url": url}})
    assert p.web.tile_url == url
    assert "img-src 'self' data: http://127.0.0.1:9;" in content_policy(url)
    assert "connect-src 'self'" in content_policy(url)  # images only: nothing else may leave the machine
    # the key reaches the page's facts of a live run and of a replay
    from types import SimpleNamespace

    from companion.web.live import page_info
    from companion.web.replay import replay_info

    fake = SimpleNamespace(profile=p, relay_sysid=1, mission=SimpleNamespace(relay_sysids=(1,)))
    assert page_info(fake)["tile_url"] == url
    assert replay_info(p, 1)["tile_url"] == url and replay_info(parse_profile(base), 1)["tile_url"] is None
    with pytest.raises(ProfileError, match=r"web\.tile_url: .*lacks \{x\}"):
        parse_profile({**base, "web": {"tile_url": "http://h/{z}/{y}.png"}}, "bad.yaml")
    # the CLI: one line naming the file and the key, exit 2
    text = (Path(__file__).parent.parent / "mission_profiles" / "ci.yaml").read_text()
    bad = tmp_path / "bad_tiles.yaml"
    bad.write_text(text + '\nweb:\n  tile_url: "gopher://tiles/{z}/{x}/{y}"\n')
    code = main(["replay", str(bad), "--duration", "5", "--quiet"])
    assert_usage_error(code, capsys.readouterr().err, "bad_tiles.yaml", "web.tile_url", "http(s)")


def _png(rgb: tuple[int, int, int]) -> bytes:
    import matplotlib.image as mpimg
    import numpy as np

    buf = io.BytesIO()
    mpimg.imsave(buf, np.full((256, 256, 3), np.array(rgb, dtype=np.uint8)), format="png")
    return buf.getvalue()


def _tile_of(lat_deg: float, lon_deg: float, z: int) -> tuple[int, int]:
    x, y = _tile_xy(lat_deg, lon_deg, z)
    return int(x), int(y)


def _tile_xy(lat_deg: float, lon_deg: float, z: int) -> tuple[float, float]:
    """Web-mercator tile coordinates (fractional) of a point at zoom ``z``."""
    n = 2**z
    lat = math.radians(lat_deg)
    return (lon_deg + 180.0) / 360.0 * n, (1.0 - math.asinh(math.tan(lat)) / math.pi) / 2.0 * n


@pytest.fixture(name="tile_server")
def tile_server_fixture() -> Iterator[tuple[str, list[str]]]:
    """A tile server on 127.0.0.1 (any free port): /tiles/z/x/y.png is a green PNG for the tile under the
    origin, magenta for any other; the paths asked for are recorded."""
    magenta, origin_body, paths = _png(TILE_RGB), _png(ORIGIN_TILE_RGB), []

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # the stdlib's name
            paths.append(self.path)
            zxy = [int(v) for v in self.path.removeprefix("/tiles/").removesuffix(".png").split("/")]
            body = origin_body if (zxy[0], *_tile_of(*ORIGIN, zxy[0])) == tuple(zxy) else magenta
            self.send_response(200)
            self.send_header("Content-Type", "image/png")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args: object) -> None:
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}", paths
    finally:
        server.shutdown()
        server.server_close()
        thread.join(10)


async def test_page_draws_tiles_from_the_profiles_server(tile_server: tuple[str, list[str]]) -> None:
    from companion.web.server import WebServer

    base, paths = tile_server
    bus = Bus()
    info = {"profile": "scripted", "mode": "single", "origin": {"lat_deg": ORIGIN[0], "lon_deg": ORIGIN[1]},
            "tile_url": base + "/tiles/{z}/{x}/{y}.png"}  # fmt: skip
    web = WebServer(bus, "127.0.0.1:0", info=info)
    web.bind()
    task = asyncio.create_task(web.run())
    try:
        scripted_fleet(bus, 10.0)
        async with browser_page(web.url) as (page, watch):
            await page.wait_for_function("document.querySelector('#banner').dataset.state === 'connected'",
                                         timeout=20_000)  # fmt: skip
            assert await wait_for(lambda: paths, 30.0, 0.1), "the page asked the tile server for nothing"

            def asked() -> set[tuple[int, int, int]]:
                out = set()
                for path in list(paths):
                    zxy = path.removeprefix("/tiles/").removesuffix(".png").split("/")
                    out.add((int(zxy[0]), int(zxy[1]), int(zxy[2])))
                return out

            z = next(iter(asked()))[0]
            # the scripted fleet spans ~3.5 km on a 900 px map: ~256 px tiles are zoom 15 at 47 deg
            assert 13 <= z <= 16, z
            under_origin = (z, *_tile_of(*ORIGIN, z))
            assert await wait_for(lambda: under_origin in asked(), 30.0, 0.1), (under_origin, asked())
            await asyncio.sleep(1.0)  # the rest of the view's tiles
            tiles = asked()
            assert {t[0] for t in tiles} == {z}  # one zoom for one view
            assert len(tiles) <= 64
            # and they are drawn: the tiles' colours fill most of the map canvas, and the green one (under the
            # origin) is where the origin is, its east edge where the web-mercator maths puts it
            await asyncio.sleep(1.0)
            geo = await page.evaluate("""() => {
                const c = document.getElementById("map"), k = c.clientWidth / c.width;
                const sx = c.width / (view.x1 - view.x0);
                return {k, sx, left: c.clientLeft, top: c.clientTop,
                        ox: -view.x0 * sx, oy: c.height + view.y0 * sx};
            }""")
            import matplotlib.image as mpimg
            import numpy as np

            shot = await page.locator("#map").screenshot()
            px = (mpimg.imread(io.BytesIO(shot), format="png")[:, :, :3] * 255).round().astype(int)

            def colour_at(dx_px: float, dy_px: float) -> tuple[int, ...]:
                x = round(geo["left"] + (geo["ox"] + dx_px) * geo["k"])
                y = round(geo["top"] + (geo["oy"] + dy_px) * geo["k"])
                return tuple(int(v) for v in px[y, x])

            def near(a: tuple[int, ...], b: tuple[int, ...]) -> bool:
                return max(abs(u - v) for u, v in zip(a, b, strict=True)) <= 8

            share = float(np.mean(np.all(np.abs(px - np.array(TILE_RGB)) <= 8, axis=2)))
            share += float(np.mean(np.all(np.abs(px - np.array(ORIGIN_TILE_RGB)) <= 8, axis=2)))
            assert share > 0.5, share
            # the origin tile's east and north edges, in canvas pixels from the origin (the relay sits on the
            # origin: look 30 px south of it and 20 px west, clear of its symbol, links and labels)
            fx, fy = _tile_xy(*ORIGIN, z)
            tile_px = 2 * math.pi * 6378137.0 * math.cos(math.radians(ORIGIN[0])) / 2**z * geo["sx"]
            east_px, north_px = (math.floor(fx) + 1 - fx) * tile_px, (fy - math.floor(fy)) * tile_px
            assert east_px > 12 and 12 < north_px < tile_px - 40, (east_px, north_px, tile_px)
            probes = [(east_px - 6, 30, ORIGIN_TILE_RGB), (east_px + 6, 30, TILE_RGB),
                      (-20, -north_px + 6, ORIGIN_TILE_RGB), (-20, -north_px - 6, TILE_RGB)]  # fmt: skip
            for dx, dy, rgb in probes:
                assert near(colour_at(dx, dy), rgb), (dx, dy, colour_at(dx, dy), rgb)
            assert watch.errors == [] and watch.off_machine() == []
    finally:
        web.stop()
        await asyncio.wait_for(task, 10)
