"""The optional map tiles of the operator's page (``web.tile_url`` in the profile).

Without a tile URL the page draws its local km grid only and makes no request off the machine. With one,
e.g. ``http://tiles.example/{z}/{x}/{y}.png`` (a slippy-map / XYZ template in web-mercator tiles), it draws
the tiles under the grid: the page picks the zoom whose tiles are ~256 px wide at the origin's latitude and
places each tile by its corners' WGS84 east/north about the profile's origin (``static/app.js``,
``drawTiles``). Tiles are decoration: a tile that fails to load is left out and not asked for again.

This module is pure (no I/O): :func:`check_tile_url` validates a template (the profile's validator calls
it), :func:`tile_source` is the origin the page's Content-Security-Policy must allow images from.
"""

from __future__ import annotations

import re
import string
from urllib.parse import urlsplit

PLACEHOLDERS = ("z", "x", "y")
_FORMATTER = string.Formatter()


def check_tile_url(url: str) -> str:
    """``url`` when it is an http(s) template with ``{z}``, ``{x}`` and ``{y}`` and no other placeholder;
    ValueError saying what is wrong otherwise."""
    form = "expected an http(s) URL template with {z}, {x} and {y}, e.g. http://host/{z}/{x}/{y}.png"
    try:
        fields = [name for _, name, _, _ in _FORMATTER.parse(url) if name is not None]
    except ValueError:
        raise ValueError(f"unbalanced braces; {form}") from None
    parts = urlsplit(url)
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise ValueError(f"not an http(s) URL with a host; {form}")
    if re.search(r"\s", url):
        raise ValueError(f"contains white space; {form}")
    missing = [f"{{{p}}}" for p in PLACEHOLDERS if p not in fields]
    if missing:
        raise ValueError(f"lacks {', '.join(missing)}; {form}")
    other = sorted({f"{{{f}}}" for f in fields if f not in PLACEHOLDERS})
    if other:
        raise ValueError(f"unknown placeholder {', '.join(other)}; {form}")
    if "{" in parts.netloc:
        raise ValueError(f"a placeholder in the host; {form}")
    return url


def tile_source(url: str) -> str:
    """``scheme://host[:port]`` of a (checked) template: what the page's CSP ``img-src`` allows."""
    parts = urlsplit(url)
    return f"{parts.scheme}://{parts.netloc}"
