// The operator page's optional map tiles (the profile's web.tile_url; none = no request off the machine).
// Web-mercator (XYZ) tiles placed by their corners' WGS84 east/north about the origin (the service's local
// frame, companion/core/frames.py), at the zoom whose tiles are ~256 px wide at the origin. Decoration only:
// a tile that fails is left out and not asked for again.
"use strict";

const WGS84_A_M = 6378137.0, WGS84_E2 = 6.69437999014e-3, MAX_TILES = 64, TILE_CACHE = 256;
const tiles = new Map(); // url -> {img, ok, failed}
const redraw = { queued: false, fn: null };

function ecef(latDeg, lonDeg) {
  const la = latDeg * Math.PI / 180, lo = lonDeg * Math.PI / 180, s = Math.sin(la);
  const n = WGS84_A_M / Math.sqrt(1 - WGS84_E2 * s * s);
  return [n * Math.cos(la) * Math.cos(lo), n * Math.cos(la) * Math.sin(lo), n * (1 - WGS84_E2) * s];
}

function enuOf(origin) { // (lat, lon) -> [east_m, north_m] about origin (at height 0)
  const la = origin.lat_deg * Math.PI / 180, lo = origin.lon_deg * Math.PI / 180;
  const [sp, cp, sl, cl] = [Math.sin(la), Math.cos(la), Math.sin(lo), Math.cos(lo)];
  const o = ecef(origin.lat_deg, origin.lon_deg);
  return (latDeg, lonDeg) => {
    const p = ecef(latDeg, lonDeg), dx = p[0] - o[0], dy = p[1] - o[1], dz = p[2] - o[2];
    return [-sl * dx + cl * dy, -sp * cl * dx - sp * sl * dy + cp * dz];
  };
}

function tileImage(url) {
  let t = tiles.get(url);
  if (t) return t;
  if (tiles.size >= TILE_CACHE) tiles.delete(tiles.keys().next().value);
  const img = new Image();
  t = { img, ok: false, failed: false };
  img.onload = () => { t.ok = true; queueRedraw(); };
  img.onerror = () => { t.failed = true; };
  img.src = url;
  tiles.set(url, t);
  return t;
}

function queueRedraw() {
  if (redraw.queued || !redraw.fn) return;
  redraw.queued = true;
  requestAnimationFrame(() => { redraw.queued = false; redraw.fn(); });
}

// ctx: the map's 2D context; X, Y: east / north metres -> pixels; sx: pixels per metre; info: the snapshot's
// info (tile_url, origin); view: the map's bounds in metres; redrawMap: called when a tile has arrived
function drawTiles(ctx, X, Y, sx, info, view, redrawMap) {
  redraw.fn = redrawMap;
  const tpl = info.tile_url, o = info.origin;
  if (!tpl || !o || !Number.isFinite(o.lat_deg) || !Number.isFinite(o.lon_deg) || Math.abs(o.lat_deg) > 85) return;
  const lat0 = o.lat_deg * Math.PI / 180;
  const worldM = 2 * Math.PI * WGS84_A_M * Math.cos(lat0); // a whole mercator world, in metres at the origin
  const z = Math.max(0, Math.min(19, Math.round(Math.log2(worldM * sx / 256))));
  const n = 2 ** z;
  // which tiles cover the view (a linear inverse is enough to choose them; one tile of margin)
  const mLat = 111320, mLon = 111320 * Math.cos(lat0);
  const tileX = (lon) => Math.floor((lon + 180) / 360 * n);
  const tileY = (lat) => {
    const r = Math.max(-85.05, Math.min(85.05, lat)) * Math.PI / 180;
    return Math.floor((1 - Math.asinh(Math.tan(r)) / Math.PI) / 2 * n);
  };
  const x0 = tileX(o.lon_deg + view.x0 / mLon) - 1, x1 = tileX(o.lon_deg + view.x1 / mLon) + 1;
  const y0 = Math.max(0, tileY(o.lat_deg + view.y1 / mLat) - 1), y1 = Math.min(n - 1, tileY(o.lat_deg + view.y0 / mLat) + 1);
  if ((x1 - x0 + 1) * (y1 - y0 + 1) > MAX_TILES) return;
  const enu = enuOf(o);
  const lonOf = (tx) => tx / n * 360 - 180;
  const latOf = (ty) => Math.atan(Math.sinh(Math.PI * (1 - 2 * ty / n))) * 180 / Math.PI;
  for (let ty = y0; ty <= y1; ty++) {
    for (let tx = x0; tx <= x1; tx++) {
      const wx = ((tx % n) + n) % n;
      const t = tileImage(tpl.replaceAll("{z}", z).replaceAll("{x}", wx).replaceAll("{y}", ty));
      if (!t.ok) continue;
      const nw = enu(latOf(ty), lonOf(tx)), se = enu(latOf(ty + 1), lonOf(tx + 1));
      ctx.drawImage(t.img, X(nw[0]), Y(nw[1]), X(se[0]) - X(nw[0]), Y(se[1]) - Y(nw[1]));
    }
  }
}
