// Several relays on the operator page: each relay's planned path, next guidance point and engagement,
// labelled by system id (network/links "relays", companion/web/relays.py). One relay keeps app.js's drawing.
"use strict";

const RELAY_COLOURS = ["#6b21a8", "#c05621", "#0f766e"]; // k <= 3 relays, in the planner's order

function relayRows(snap) {
  return (snap && snap.links && snap.links.relays) || [];
}

function relayColour(i) { return RELAY_COLOURS[i % RELAY_COLOURS.length]; }

// The plans and guidance points on the map; the canvas's data-relays says what was drawn where (canvas
// pixels: the guidance point's centre, a point on the plan's first dash).
function drawRelays(ctx, X, Y, rows) {
  const drawn = [];
  ctx.font = "12px system-ui";
  rows.forEach((r, i) => {
    const colour = relayColour(i), path = r.plan_m || [];
    const item = { sysid: r.sysid, colour, state: r.state, guidance_px: null, plan_px: null };
    if (path.length) {
      ctx.strokeStyle = colour; ctx.lineWidth = 2; ctx.setLineDash([6, 4]); ctx.beginPath();
      path.forEach((p, j) => (j ? ctx.lineTo(X(p[0]), Y(p[1])) : ctx.moveTo(X(p[0]), Y(p[1]))));
      ctx.stroke(); ctx.setLineDash([]);
      const end = path[path.length - 1];
      if (path.length > 1) { // a pixel on the plan's first dash: 3 px from its start
        const [x0, y0, x1, y1] = [X(path[0][0]), Y(path[0][1]), X(path[1][0]), Y(path[1][1])];
        const len = Math.hypot(x1 - x0, y1 - y0) || 1;
        item.plan_px = [x0 + 3 * (x1 - x0) / len, y0 + 3 * (y1 - y0) / len];
      }
      ctx.fillStyle = colour; ctx.fillText(`plan ${r.sysid}`, X(end[0]) + 6, Y(end[1]) + 14);
    }
    if (r.guidance_m) {
      const gx = X(r.guidance_m[0]), gy = Y(r.guidance_m[1]);
      ctx.fillStyle = colour; ctx.strokeStyle = colour; ctx.lineWidth = 2;
      ctx.beginPath(); ctx.arc(gx, gy, 7, 0, 2 * Math.PI); ctx.stroke();
      ctx.beginPath(); ctx.arc(gx, gy, 3, 0, 2 * Math.PI); ctx.fill();
      ctx.fillText(`relay ${r.sysid} next guidance`, gx + 9, gy + 4);
      item.guidance_px = [gx, gy];
    }
    drawn.push(item);
  });
  ctx.canvas.dataset.relays = JSON.stringify(drawn);
  return drawn;
}

function relayPoints(rows) {
  const pts = [];
  for (const r of rows) {
    for (const p of r.plan_m || []) pts.push(p);
    if (r.guidance_m) pts.push(r.guidance_m);
  }
  return pts;
}

// The relays table: one row per relay (data-sysid), hidden with one relay.
function renderRelays(rows) {
  const section = document.getElementById("relays-panel");
  section.hidden = rows.length === 0;
  const body = document.getElementById("relays").tBodies[0];
  body.replaceChildren();
  rows.forEach((r, i) => {
    const tr = document.createElement("tr");
    tr.dataset.sysid = r.sysid;
    tr.dataset.state = r.state || "";
    const td = (text) => { const c = document.createElement("td"); c.textContent = text; tr.appendChild(c); };
    const g = r.guidance_m;
    td(`\u25C6 ${r.sysid}`); tr.cells[0].style.color = relayColour(i);
    td(r.state || "-"); td(r.mode || "-"); td(r.guidance || "-");
    td(r.setpoints_sent === null || r.setpoints_sent === undefined ? "-" : String(r.setpoints_sent));
    td(g ? `${(g[0] / 1000).toFixed(2)}, ${(g[1] / 1000).toFixed(2)} km` : "none");
    body.appendChild(tr);
  });
}
