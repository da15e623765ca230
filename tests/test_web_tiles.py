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
TILE_RGB = (255, 0, 255)  # a colour nothing else on the map has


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

    assert page_info(SimpleNamespace(profile=p, relay_sysid=1))["tile_url"] == url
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


@pytest.fixture(name="tile_server")
def tile_server_fixture() -> Iterator[tuple[str, list[str]]]:
    """A tile server on 127.0.0.1 (any free port): every GET gets a magenta PNG; the paths are recorded."""
    body, paths = _png(TILE_RGB), []

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # the stdlib's name
            paths.append(self.path)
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


def _tile_of(lat_deg: float, lon_deg: float, z: int) -> tuple[int, int]:
    n = 2**z
    lat = math.radians(lat_deg)
    return int((lon_deg + 180.0) / 360.0 * n), int((1.0 - math.asinh(math.tan(lat)) / math.pi) / 2.0 * n)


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
            tiles: set[tuple[int, int, int]] = set()
            for path in paths:
                zxy = path.removeprefix("/tiles/").removesuffix(".png").split("/")
                tiles.add((int(zxy[0]), int(zxy[1]), int(zxy[2])))
            zooms = {t[0] for t in tiles}
            assert len(zooms) == 1, zooms  # one zoom for one view
            z = zooms.pop()
            # the scripted fleet spans ~10 km on a 900 px map: tiles of ~256 px are zoom 12-13 at 47 deg
            assert 10 <= z <= 15, z
            assert (z, *_tile_of(*ORIGIN, z)) in tiles  # the tile under the origin
            assert len(tiles) <= 64
            # and they are drawn: the tiles' colour fills most of the map canvas
            await asyncio.sleep(1.0)
            shot = await page.locator("#map").screenshot()
            import matplotlib.image as mpimg
            import numpy as np

            px = (mpimg.imread(io.BytesIO(shot), format="png")[:, :, :3] * 255).round().astype(int)
            share = float(np.mean(np.all(np.abs(px - np.array(TILE_RGB)) <= 8, axis=2)))
            assert share > 0.5, share
            assert watch.errors == [] and watch.off_machine() == []
    finally:
        web.stop()
        await asyncio.wait_for(task, 10)
