// The operator page: one WebSocket of snapshots (companion/web/app.py), drawn on two canvases and a few
// tables. Plain JS, nothing loaded from anywhere but this server.
"use strict";

const token = new URLSearchParams(location.search).get("token");
const q = token ? "?token=" + encodeURIComponent(token) : "";
const $ = (id) => document.getElementById(id);
let snap = null;
let lastMsgWall = 0;
let view = null; // map bounds in metres {x0, y0, x1, y1}

function fmt(v, digits, unit) {
  if (v === null || v === undefined || Number.isNaN(v)) return "-";
  return Number(v).toFixed(digits) + (unit || "");
}
function linkColour(p) { return `hsl(${Math.round(120 * Math.max(0, Math.min(1, p)))}, 75%, ${p > 0.5 ? 35 : 45}%)`; }
function label(v) { return `${v.role} ${v.sysid}`; }

// --- connection -----------------------------------------------------------------------------------------
function connect(delay) {
  const ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws" + q);
  ws.onmessage = (ev) => {
    snap = JSON.parse(ev.data);
    lastMsgWall = performance.now();
    render();
  };
  ws.onopen = () => { delay = 1000; };
  ws.onclose = () => {
    setBanner("lost", "NO LINK TO THE COMPANION", "the page lost its connection; retrying");
    setTimeout(() => connect(Math.min(delay * 2, 5000)), delay);
  };
}

// no truth (a real flight, a log): the network on the fixes received, as the report's on_fixes counts it
function onFixes(st, why) {
  const scored = st && st.on_fixes_scored_s;
  if (!scored) return `- ${why} (the report scores the reported positions)`;
  return `- ${why}; on the reported fixes: connected ${fmt(st.on_fixes_connected_s, 0, " s")} of ` +
    `${fmt(scored, 0, " s")} (${fmt(100 * st.on_fixes_connected_s / scored, 1, " %")}, up to a minute behind)`;
}

// --- banner, header -------------------------------------------------------------------------------------
function setBanner(cls, state, detail) {
  const b = $("banner");
  b.className = "banner " + cls;
  b.dataset.state = cls;
  $("banner-state").textContent = state;
  $("banner-detail").textContent = detail;
}

function renderBanner() {
  const net = snap.network, info = snap.info || {};
  const mode = (net && net.mode) || info.mode;
  const hop = mode === "multi" ? "multi-hop" : "single-hop";
  const range = net && net.range_m ? net.range_m : info.range_m;
  const detail = `${hop}, range ${fmt(range / 1000, 1, " km")}, connection probability ${fmt(net && net.probability, 3)}`;
  if (!net || net.connected === null || net.connected === undefined) {
    setBanner("waiting", "WAITING", `no network estimate yet (${hop}, range ${fmt(range / 1000, 1, " km")})`);
  } else if (net.connected) {
    setBanner("connected", "CONNECTED", detail);
  } else {
    setBanner("partitioned", "PARTITIONED", detail);
  }
  const st = snap.status || {};
  const log = info.tlog ? info.tlog.split("/").pop() : "";
  $("profile").textContent = (info.profile || st.profile || "") + (log ? ` - log ${log}` : "");
  const kind = info.kind === "replay" ? `${log ? "tlog " : ""}replay at x${fmt(info.speed, 0)}` : `x${fmt(st.speedup, 0)}`;
  $("clock").textContent = `${st.state || "?"} - service time ${fmt(st.t_s, 1, " s")} (${kind}), ` +
    `${st.plans ?? 0} plans, ${st.messages_in ?? 0} messages in`;
}

// --- map ------------------------------------------------------------------------------------------------
function points() {
  const pts = [];
  for (const v of snap.vehicles) {
    const e = v.estimate;
    if (e && e.x_m !== undefined && e.x_m !== null) pts.push([e.x_m, e.y_m]);
    for (const p of v.trail) pts.push(p);
  }
  for (const p of planPath()) pts.push(p);
  for (const p of relayPoints(relayRows(snap))) pts.push(p);
  if (snap.ilp && snap.ilp.waypoints_m) for (const p of Object.values(snap.ilp.waypoints_m)) pts.push(p);
  return pts;
}

function planPath() {
  if (snap.plan && snap.plan.path_m) return snap.plan.path_m;
  return (snap.links && snap.links.plan_m) || [];
}

function updateView(w, h) {
  const pts = points();
  if (!pts.length) pts.push([0, 0]);
  let x0 = Math.min(...pts.map((p) => p[0])), x1 = Math.max(...pts.map((p) => p[0]));
  let y0 = Math.min(...pts.map((p) => p[1])), y1 = Math.max(...pts.map((p) => p[1]));
  const span = Math.max(x1 - x0, (y1 - y0) * w / h, 2000) * 1.3;
  const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
  const want = { x0: cx - span / 2, x1: cx + span / 2, y0: cy - span * h / w / 2, y1: cy + span * h / w / 2 };
  const inside = view && want.x0 >= view.x0 && want.x1 <= view.x1 && want.y0 >= view.y0 && want.y1 <= view.y1;
  if (!view || !inside || (view.x1 - view.x0) > 2.5 * span) view = want; // move only when needed: no jitter
}

function niceStep(spanM) {
  const raw = spanM / 8;
  if (!(raw > 0) || !Number.isFinite(raw)) return 1;
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  for (const m of [1, 2, 5, 10]) if (m * mag >= raw) return m * mag;
  return 10 * mag;
}

function drawMap() {
  const c = $("map"), ctx = c.getContext("2d");
  const w = c.width, h = c.height;
  updateView(w, h);
  const sx = w / (view.x1 - view.x0);
  const X = (x) => (x - view.x0) * sx, Y = (y) => h - (y - view.y0) * sx;
  ctx.clearRect(0, 0, w, h);
  drawTiles(ctx, X, Y, sx, (snap && snap.info) || {}, view, () => { if (snap) drawMap(); });
  // grid in km, labelled; the origin of the local frame
  const step = niceStep(view.x1 - view.x0);
  ctx.strokeStyle = "#e4e7eb"; ctx.fillStyle = "#7b8794"; ctx.lineWidth = 1; ctx.font = "11px system-ui";
  for (let gx = Math.ceil(view.x0 / step) * step; gx <= view.x1; gx += step) {
    ctx.beginPath(); ctx.moveTo(X(gx), 0); ctx.lineTo(X(gx), h); ctx.stroke();
    ctx.fillText(`${+(gx / 1000).toFixed(2)} km`, X(gx) + 3, h - 4);
  }
  for (let gy = Math.ceil(view.y0 / step) * step; gy <= view.y1; gy += step) {
    ctx.beginPath(); ctx.moveTo(0, Y(gy)); ctx.lineTo(w, Y(gy)); ctx.stroke();
    ctx.fillText(`${+(gy / 1000).toFixed(2)} km`, 3, Y(gy) - 3);
  }
  ctx.strokeStyle = "#52606d"; ctx.lineWidth = 1.5;
  ctx.beginPath(); ctx.moveTo(X(0) - 8, Y(0)); ctx.lineTo(X(0) + 8, Y(0));
  ctx.moveTo(X(0), Y(0) - 8); ctx.lineTo(X(0), Y(0) + 8); ctx.stroke();
  ctx.fillStyle = "#52606d"; ctx.fillText("origin", X(0) + 5, Y(0) + 14);
  // scale bar
  const bar = step * sx;
  ctx.fillStyle = "rgba(255,255,255,0.85)"; ctx.fillRect(w - bar - 30, 8, bar + 22, 30);
  ctx.strokeStyle = "#1d232b"; ctx.lineWidth = 3;
  ctx.beginPath(); ctx.moveTo(w - bar - 20, 30); ctx.lineTo(w - 20, 30); ctx.stroke();
  ctx.fillStyle = "#1d232b"; ctx.fillText(`${+(step / 1000).toFixed(2)} km`, w - bar - 20, 22);
  ctx.fillText("N \u2191", w - 50, 52);

  const byId = {};
  for (const v of snap.vehicles) byId[v.sysid] = v;
  const pos = (id) => {
    const e = byId[id] && byId[id].estimate;
    return e && e.x_m !== undefined && e.x_m !== null ? [e.x_m, e.y_m] : null;
  };
  const links = snap.links || {};
  // uncertainty circles
  for (const [id, r] of Object.entries(links.radius_m || {})) {
    const p = pos(+id);
    if (!p || !(r > 0)) continue;
    ctx.fillStyle = "rgba(43,108,176,0.10)"; ctx.strokeStyle = "rgba(43,108,176,0.45)"; ctx.lineWidth = 1;
    ctx.beginPath(); ctx.arc(X(p[0]), Y(p[1]), Math.max(2, r * sx), 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
  }
  // links coloured by probability
  for (const [a, b, p] of links.links || []) {
    const pa = pos(a), pb = pos(b);
    if (!pa || !pb) continue;
    ctx.strokeStyle = linkColour(p); ctx.lineWidth = 1 + 2 * p; ctx.globalAlpha = 0.35 + 0.6 * p;
    ctx.beginPath(); ctx.moveTo(X(pa[0]), Y(pa[1])); ctx.lineTo(X(pb[0]), Y(pb[1])); ctx.stroke();
    ctx.globalAlpha = 1;
  }
  // trails
  for (const v of snap.vehicles) {
    if (v.trail.length < 2) continue;
    ctx.strokeStyle = v.role === "relay" ? "rgba(107,33,168,0.45)" : v.role === "target" ? "rgba(113,128,150,0.4)"
      : "rgba(43,108,176,0.4)";
    ctx.lineWidth = 1.2; ctx.beginPath();
    v.trail.forEach((p, i) => (i ? ctx.lineTo(X(p[0]), Y(p[1])) : ctx.moveTo(X(p[0]), Y(p[1]))));
    ctx.stroke();
  }
  // the relay's plan and next guidance point (several relays: each its own, relays.js)
  const rows = relayRows(snap);
  if (rows.length) drawRelays(ctx, X, Y, rows);
  const path = rows.length ? [] : planPath();
  if (path.length) {
    ctx.strokeStyle = "#6b21a8"; ctx.lineWidth = 2; ctx.setLineDash([6, 4]); ctx.beginPath();
    path.forEach((p, i) => (i ? ctx.lineTo(X(p[0]), Y(p[1])) : ctx.moveTo(X(p[0]), Y(p[1]))));
    ctx.stroke(); ctx.setLineDash([]);
  }
  if (links.guidance_m && !rows.length) {
    const [gx, gy] = links.guidance_m;
    ctx.strokeStyle = "#6b21a8"; ctx.lineWidth = 2;
    ctx.beginPath(); ctx.arc(X(gx), Y(gy), 7, 0, 2 * Math.PI); ctx.stroke();
    ctx.beginPath(); ctx.arc(X(gx), Y(gy), 2, 0, 2 * Math.PI); ctx.stroke();
    ctx.fillStyle = "#6b21a8"; ctx.fillText("next guidance", X(gx) + 9, Y(gy) + 4);
  }
  // ILP waypoints
  if (snap.ilp && snap.ilp.waypoints_m) {
    ctx.fillStyle = "#dd6b20"; ctx.font = "12px system-ui";
    for (const [id, p] of Object.entries(snap.ilp.waypoints_m)) {
      ctx.fillText("\u2726", X(p[0]) - 5, Y(p[1]) + 5);
      ctx.fillText(`wp ${id}`, X(p[0]) + 7, Y(p[1]) - 4);
    }
  }
  // vehicles
  ctx.font = "12px system-ui";
  for (const v of snap.vehicles) {
    const p = pos(v.sysid);
    if (!p) continue;
    const x = X(p[0]), y = Y(p[1]), stale = v.estimate.stale || (v.state && v.state.stale);
    const colour = stale ? "#a0aec0" : v.role === "relay" ? "#6b21a8" : v.role === "target" ? "#718096" : "#2b6cb0";
    ctx.fillStyle = colour; ctx.strokeStyle = "#fff"; ctx.lineWidth = 1.5; ctx.beginPath();
    if (v.role === "tracker") { ctx.moveTo(x, y - 8); ctx.lineTo(x + 7, y + 5); ctx.lineTo(x - 7, y + 5); ctx.closePath(); }
    else if (v.role === "relay") { ctx.moveTo(x, y - 10); ctx.lineTo(x + 8, y); ctx.lineTo(x, y + 10); ctx.lineTo(x - 8, y); ctx.closePath(); }
    else if (v.role === "target") { ctx.rect(x - 5, y - 5, 10, 10); }
    else { ctx.arc(x, y, 6, 0, 2 * Math.PI); }
    ctx.fill(); ctx.stroke();
    ctx.fillStyle = "#1d232b";
    ctx.fillText(label(v) + (stale ? " (stale)" : ""), x + 10, y - 6);
  }
}

// --- tables ---------------------------------------------------------------------------------------------
function cell(tr, text, cls) {
  const td = document.createElement("td");
  td.textContent = text;
  if (cls) td.className = cls;
  tr.appendChild(td);
}

function renderVehicles() {
  const body = $("vehicles").tBodies[0];
  body.replaceChildren();
  for (const v of snap.vehicles) {
    const s = v.state || {}, stale = s.stale || (v.estimate && v.estimate.stale);
    const tr = document.createElement("tr");
    tr.dataset.sysid = v.sysid;
    tr.dataset.role = v.role;
    if (stale) tr.className = "stale";
    cell(tr, String(v.sysid)); cell(tr, v.role); cell(tr, s.autopilot || "-"); cell(tr, s.mode || "-");
    cell(tr, s.armed === undefined ? "-" : s.armed ? "yes" : "no");
    cell(tr, fmt(v.age_s, 1, " s")); cell(tr, stale ? "stale" : "ok", stale ? "bad" : "");
    cell(tr, s.boots === undefined ? "-" : String(s.boots));
    body.appendChild(tr);
  }
}

function renderHealth() {
  const h = snap.health || {}, dl = $("health");
  const lat = h.plan_latency_ms || {};
  const rows = [
    ["plan latency", `last ${fmt(lat.last, 1)} / p50 ${fmt(lat.p50, 1)} / p99 ${fmt(lat.p99, 1)} ms`],
    ["plans / slots missed", `${h.plans ?? "-"} / ${h.plan_slots_missed ?? "-"}`],
    ["fix lag (median)", fmt(h.fix_lag_s, 2, " s")],
    ["event-loop lag", fmt(h.loop_lag_ms, 0, " ms")],
    ["relay driver", h.driver ? `${h.driver.state}, ${h.driver.guidance}, ${h.driver.setpoints_sent} setpoints` : "-"],
    ["bus", h.bus ? `${h.bus.published} published, ${h.bus.dropped} dropped` : "-"],
  ];
  const rej = Object.entries(h.rejected || {}).filter(([, n]) => n > 0).map(([k, n]) => `${k} ${n}`);
  rows.push(["rejected input", rej.length ? rej.join(", ") : "none"]);
  dl.replaceChildren();
  for (const [k, v] of rows) {
    const dt = document.createElement("dt"), dd = document.createElement("dd");
    dt.textContent = k; dd.textContent = v; dl.append(dt, dd);
  }
  const ul = $("warnings");
  ul.replaceChildren();
  for (const w of h.warnings || []) { const li = document.createElement("li"); li.textContent = w; ul.appendChild(li); }
}

function renderEvents() {
  const ol = $("events");
  ol.replaceChildren();
  for (const e of [...snap.events].reverse()) {
    const li = document.createElement("li");
    li.textContent = `${fmt(e.t_s, 0, " s")} [${e.severity}] ${e.text}`;
    if (/WARNING|NOTICE/.test(e.severity)) li.className = "warn";
    if (/ERROR|CRITICAL|ALERT|EMERGENCY/.test(e.severity)) li.className = "err";
    ol.appendChild(li);
  }
}

function renderControls() {
  const c = (snap.info && snap.info.controls) || {};
  for (const id of ["pause", "resume"]) {
    $(id).disabled = !c.available;
    $(id).title = c.available ? "" : "this run has no operator hook";
  }
  $("control-what").textContent = !c.available ? "no operator controls in this run"
    : snap.info.kind === "replay" ? "pause / resume the replay's playback"
    : "pause / resume the companion's guidance of the relay (the ground station's hook)";
}

// --- timeline -------------------------------------------------------------------------------------------
function drawTimeline() {
  const c = $("timeline"), ctx = c.getContext("2d"), w = c.width, h = c.height;
  const est = snap.timeline.estimated, tr = snap.timeline.truth;
  ctx.clearRect(0, 0, w, h);
  const L = 48, R = 10, T = 8, B = 40, pw = w - L - R, ph = h - T - B;
  const all = est.t_s.concat(tr.t_s).filter((t) => t !== null);
  const t0 = all.length ? Math.min(...all) : 0, t1 = all.length ? Math.max(...all, t0 + 1) : 1;
  const X = (t) => L + (t - t0) / (t1 - t0) * pw, Y = (v) => T + (1 - v) * ph;
  ctx.strokeStyle = "#cbd2d9"; ctx.fillStyle = "#52606d"; ctx.font = "11px system-ui"; ctx.lineWidth = 1;
  for (const v of [0, 0.25, 0.5, 0.75, 1]) {
    ctx.beginPath(); ctx.moveTo(L, Y(v)); ctx.lineTo(L + pw, Y(v)); ctx.stroke();
    ctx.fillText(v.toFixed(2), 8, Y(v) + 4);
  }
  const stepMin = niceStep((t1 - t0) / 60);
  ctx.fillStyle = "#52606d";
  for (let m = Math.ceil(t0 / 60 / stepMin) * stepMin; m * 60 <= t1; m += stepMin) {
    ctx.fillText(`${+m.toFixed(2)} min`, X(m * 60) - 14, h - 4);
  }
  // bands: ideal (truth) and estimated connected
  const band = (ts, vs, y0, y1, colour) => {
    ctx.fillStyle = colour;
    for (let i = 0; i + 1 < ts.length; i++) if (vs[i]) ctx.fillRect(X(ts[i]), y0, Math.max(1, X(ts[i + 1]) - X(ts[i])), y1 - y0);
  };
  // three strips under the plot: ideal (truth), connected (truth), connected (estimated)
  band(tr.t_s, tr.ideal, T + ph + 4, T + ph + 9, "#cbd5e0");
  band(tr.t_s, tr.connected, T + ph + 10, T + ph + 15, "#2f855a");
  band(est.t_s, est.connected, T + ph + 16, T + ph + 21, "#68d391");
  const line = (ts, vs, colour, width) => {
    ctx.strokeStyle = colour; ctx.lineWidth = width; ctx.beginPath();
    let on = false;
    for (let i = 0; i < ts.length; i++) {
      if (vs[i] === null || vs[i] === undefined) { on = false; continue; }
      on ? ctx.lineTo(X(ts[i]), Y(vs[i])) : ctx.moveTo(X(ts[i]), Y(vs[i]));
      on = true;
    }
    ctx.stroke();
  };
  line(est.t_s, est.probability, "#2b6cb0", 1.2);
  line(tr.t_s, tr.ratio, "#1a202c", 2);
  const s = snap.truth;
  $("ratio").textContent = s && s.ratio !== null && s.ratio !== undefined
    ? `- connected ${fmt(s.connected_s, 0, " s")} of ideal ${fmt(s.ideal_s, 0, " s")}: ratio ${fmt(100 * s.ratio, 2, " %")} (truth)`
    : onFixes(snap.status, snap.info && snap.info.tlog ? "no truth in a log" : "no truth in this run");
}

function render() {
  renderBanner();
  drawMap();
  renderVehicles();
  renderRelays(relayRows(snap));
  renderHealth();
  renderEvents();
  renderControls();
  drawTimeline();
}

async function operator(action) {
  const out = $("control-result");
  out.textContent = `${action}...`;
  try {
    const r = await fetch("/api/operator" + q, {
      method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify({ action }),
    });
    const body = await r.json();
    out.textContent = `${action}: ${body.ok ? "done" : "refused"} - ${body.text}`;
  } catch (err) {
    out.textContent = `${action}: failed (${err})`;
  }
}

$("pause").addEventListener("click", () => operator("pause"));
$("resume").addEventListener("click", () => operator("resume"));
setInterval(() => {
  if (snap && performance.now() - lastMsgWall > 5000) {
    $("clock").textContent = `no update for ${fmt((performance.now() - lastMsgWall) / 1000, 0)} s`;
  }
}, 1000);
connect(1000);
