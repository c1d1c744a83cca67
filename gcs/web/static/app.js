// gcs web view: the formation live (or replayed) from the station's WebSocket.
// Plain SVG, no framework, no build step: the page must work with no internet, and
// what it draws (a few dozen shapes at 16-20 Hz) needs no more.
"use strict";

const COLORS = ["#2b6cb0", "#d35400", "#16a085", "#8e44ad", "#c0392b", "#2c3e50", "#b7950b", "#1abc9c",
  "#e84393", "#6d4c41"];
const SVGNS = "http://www.w3.org/2000/svg";
const TRAIL_MAX = 600;
const $ = (id) => document.getElementById(id);
const color = (i) => COLORS[i % COLORS.length];

function el(tag, attrs, parent) {
  const e = document.createElementNS(SVGNS, tag);
  for (const k in attrs) e.setAttribute(k, attrs[k]);
  if (parent) parent.appendChild(e);
  return e;
}
const text = (e, t) => { if (e.textContent !== t) e.textContent = t; }; // no DOM change when unchanged
const fmt = (v, d = 1, unit = "") => (v === null || v === undefined ? "-" : v.toFixed(d) + unit);
const mm = (v) => (v === null || v === undefined ? "-" : (v * 1e3).toFixed(1) + " mm");
const edgeColor = (e) => (e === null ? "#b9bfcc" : e < 0.05 ? "var(--ok)" : e < 0.15 ? "var(--mid)" : "var(--bad)");

// -- one plan view (top: east/north, side: east/up) ------------------------------------------
class PlanView {
  constructor(svg, ax, ay, ground) {
    this.svg = svg; this.ax = ax; this.ay = ay; this.ground = ground;
    this.b = null;
    this.gGrid = el("g", {}, svg);
    this.gPath = el("g", {}, svg);
    this.gEdges = el("g", {}, svg);
    this.gVeh = el("g", {}, svg);
  }
  extend(p) {
    if (!p) return false;
    const x = p[this.ax], y = p[this.ay];
    let b = this.b, grew = false;
    if (!b) { this.b = b = { x0: x, x1: x, y0: y, y1: y }; grew = true; }
    if (x < b.x0) { b.x0 = x; grew = true; } if (x > b.x1) { b.x1 = x; grew = true; }
    if (y < b.y0) { b.y0 = y; grew = true; } if (y > b.y1) { b.y1 = y; grew = true; }
    return grew;
  }
  layoutScale() {
    const W = this.svg.clientWidth || 600, H = this.svg.clientHeight || 360, m = 0.7;
    const b = this.b || { x0: 0, x1: 1, y0: 0, y1: 1 };
    const x0 = b.x0 - m, x1 = b.x1 + m, y0 = (this.ground ? Math.min(0, b.y0) : b.y0) - m, y1 = b.y1 + m;
    const s = Math.min((W - 30) / (x1 - x0), (H - 24) / (y1 - y0));
    this.s = s;
    this.ox = 30 + ((W - 30) - s * (x1 - x0)) / 2 - s * x0;
    this.oy = ((H - 24) + s * (y1 - y0)) / 2 + s * y0;
    this.view = { x0, x1, y0, y1, W, H };
    this.svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
    this.drawGrid();
  }
  X(p) { return this.ox + this.s * p[this.ax]; }
  Y(p) { return this.oy - this.s * p[this.ay]; }
  drawGrid() {
    const g = this.gGrid; g.textContent = "";
    const v = this.view, span = Math.max(v.x1 - v.x0, v.y1 - v.y0), step = span > 24 ? 5 : span > 10 ? 2 : 1;
    for (let x = Math.ceil(v.x0 / step) * step; x <= v.x1; x += step) {
      const X = this.ox + this.s * x;
      el("line", { x1: X, x2: X, y1: 0, y2: v.H - 20, class: "grid" }, g);
      el("text", { x: X, y: v.H - 6, "text-anchor": "middle", class: "axis" }, g).textContent = x;
    }
    for (let y = Math.ceil(v.y0 / step) * step; y <= v.y1; y += step) {
      const Y = this.oy - this.s * y;
      el("line", { x1: 28, x2: v.W, y1: Y, y2: Y, class: "grid" }, g);
      el("text", { x: 22, y: Y + 4, "text-anchor": "end", class: "axis" }, g).textContent = y;
    }
    if (this.ground) {
      const Y = this.oy;
      el("line", { x1: 28, x2: v.W, y1: Y, y2: Y, class: "ground" }, g);
    }
  }
}

// -- the page ------------------------------------------------------------------------------------------
const S = {
  layout: null, token: null, mode: "live", ended: false, views: [], shapes: [], edges: [],
  trails: [], series: [], events: new Map(), frames: null, rt: 0, playing: false, lastTs: 0,
  last: null,
};

function readToken() {
  const h = new URLSearchParams(location.hash.slice(1));
  const q = new URLSearchParams(location.search);
  return h.get("token") || q.get("token");
}

function setup(hello) {
  S.layout = hello; S.mode = hello.mode;
  $("mission").textContent = hello.mission;
  document.title = `gcs — ${hello.mission}`;
  S.views = [new PlanView($("top"), 0, 1, false), new PlanView($("side"), 0, 2, true)];
  for (const p of hello.path) S.views.forEach((v) => v.extend(p));
  S.shapes = []; S.edges = [];
  for (const v of S.views) {
    v.layoutScale();
    v.pathEl = el("polyline", { class: "path" }, v.gPath);
    v.edgeEls = hello.edges.map(() => el("line", { class: "edge" }, v.gEdges));
    v.veh = hello.names.map((_, i) => ({
      trail: el("polyline", { class: "trail", stroke: color(i) }, v.gVeh),
      tie: el("line", { class: "tie" }, v.gVeh),
      slot: el("circle", { class: "slot", r: 7, stroke: color(i) }, v.gVeh),
      dot: el("circle", { class: "drone", r: 7, fill: color(i) }, v.gVeh),
      label: el("text", { class: "label" }, v.gVeh),
    }));
    v.veh.forEach((s, i) => { s.label.textContent = i + 1; });
  }
  S.trails = hello.names.map(() => []);
  S.series = [];
  const tb = document.querySelector("#vehicles tbody"); tb.textContent = "";
  hello.names.forEach((name, i) => {
    const tr = document.createElement("tr"); tr.dataset.drone = i + 1;
    tr.innerHTML = `<td><span class="dot" style="background:${color(i)}"></span>${name}</td>` +
      "<td class=mode></td><td class=armed></td><td class=rate></td><td class=loss></td><td class=err></td>" +
      "<td class=batt></td><td class=txt></td>";
    tb.appendChild(tr);
  });
  S.token = readToken();
  const can = hello.commands && S.mode === "live" && !!S.token;
  $("hold").disabled = $("land").disabled = !can;
  $("cmdnote").textContent = S.mode === "replay" ? "replay" :
    (!hello.commands ? "" : S.token ? "" : "watch only: open the address with the token to command");
  $("replay").hidden = S.mode !== "replay";
  if (hello.history) {
    S.series = hello.history.series || [];
    (hello.history.trails || []).forEach((t, i) => { S.trails[i] = t.slice(-TRAIL_MAX); });
  }
  drawPaths();
  if (hello.frame) render(hello.frame, true);
  if (hello.frames) startReplay(hello.frames);
}

function drawPaths() {
  for (const v of S.views) {
    v.pathEl.setAttribute("points", S.layout.path.filter((p) => p).map((p) => `${v.X(p)},${v.Y(p)}`).join(" "));
  }
}

// what the browser spends per frame matters when it shares the station's machine: the
// trails and the chart (hundreds of points) are redrawn a few times a second, the rest
// at the frame rate
const SLOW_MS = 400;

function render(f, all = false) {
  S.last = f;
  const now = performance.now();
  const slow = all || !S.slowAt || now - S.slowAt >= SLOW_MS;
  if (slow) S.slowAt = now;
  // the views grow to hold every slot and position
  let grew = false;
  for (const veh of f.vehicles) for (const v of S.views) grew = v.extend(veh.slot) | v.extend(veh.pos) | grew;
  if (grew) { S.views.forEach((v) => v.layoutScale()); drawPaths(); }
  for (const v of S.views) {
    f.vehicles.forEach((veh, i) => {
      const s = v.veh[i];
      const show = (e, ok) => e.setAttribute("visibility", ok ? "visible" : "hidden");
      show(s.slot, !!veh.slot); show(s.dot, !!veh.pos); show(s.label, !!veh.pos); show(s.tie, !!(veh.pos && veh.slot));
      if (veh.slot) { s.slot.setAttribute("cx", v.X(veh.slot)); s.slot.setAttribute("cy", v.Y(veh.slot)); }
      if (veh.pos) {
        s.dot.setAttribute("cx", v.X(veh.pos)); s.dot.setAttribute("cy", v.Y(veh.pos));
        s.dot.setAttribute("fill", veh.lost ? "#999" : color(i));
        s.label.setAttribute("x", v.X(veh.pos) + 9); s.label.setAttribute("y", v.Y(veh.pos) - 8);
      }
      if (veh.pos && veh.slot) {
        s.tie.setAttribute("x1", v.X(veh.slot)); s.tie.setAttribute("y1", v.Y(veh.slot));
        s.tie.setAttribute("x2", v.X(veh.pos)); s.tie.setAttribute("y2", v.Y(veh.pos));
      }
      if (slow || grew) s.trail.setAttribute("points", S.trails[i].map((p) => `${v.X(p).toFixed(1)},${v.Y(p).toFixed(1)}`).join(" "));
    });
    f.edges.forEach((e, k) => {
      const a = f.vehicles[e.a].pos, b = f.vehicles[e.b].pos, line = v.edgeEls[k];
      line.setAttribute("visibility", a && b ? "visible" : "hidden");
      if (!a || !b) return;
      line.setAttribute("x1", v.X(a)); line.setAttribute("y1", v.Y(a));
      line.setAttribute("x2", v.X(b)); line.setAttribute("y2", v.Y(b));
      line.setAttribute("stroke", edgeColor(e.error_m));
      if (slow) line.innerHTML = `<title>drones ${e.a + 1}-${e.b + 1}: ${mm(e.error_m)}</title>`;
    });
  }
  // header
  const ph = $("phase"); text(ph, f.outcome ? `${f.phase} · ${f.outcome}` : f.phase);
  ph.className = "phase " + f.phase;
  text($("flight"), "T+" + fmt(f.flight_s, 1, " s"));
  const dur = S.layout.duration_s;
  text($("mtime"), f.mission_s === null ? "-" : fmt(f.mission_s, 1) + (dur ? ` / ${dur.toFixed(1)}` : "") + " s");
  text($("tatd"), mm(f.tatd_m));
  text($("fdev"), mm(f.formation_dev_m));
  text($("warnings"), (f.warnings || []).join(" · "));
  // table: a changed mode, armed state or loss of link at once, the numbers with the slow parts
  const rows = document.querySelectorAll("#vehicles tbody tr");
  f.vehicles.forEach((veh, i) => {
    const r = rows[i]; if (!r) return;
    const c = (k) => r.querySelector("." + k);
    text(c("mode"), veh.mode);
    text(c("armed"), veh.armed ? "ARMED" : "disarmed");
    if (!slow && !veh.lost && c("rate").textContent !== "LOST") return;
    text(c("rate"), veh.lost ? "LOST" : fmt(veh.rate_hz, 0, " msg/s"));
    c("rate").className = "rate" + (veh.lost ? " lost" : "");
    text(c("loss"), veh.loss === null ? "-" : (veh.loss * 100).toFixed(1) + " %");
    text(c("err"), veh.error_m === null ? "-" : (veh.error_m * 100).toFixed(1) + " cm");
    text(c("batt"), veh.battery_pct === null ? "-" :
      veh.battery_pct.toFixed(0) + " %" + (veh.voltage_v !== null ? ` ${veh.voltage_v.toFixed(2)} V` : ""));
    text(c("txt"), veh.statustext || "");
  });
  // events (each frame repeats the latest; keyed by their number)
  let added = false;
  for (const e of f.events || []) if (!S.events.has(e.seq)) { S.events.set(e.seq, e); added = true; }
  if (added) drawEvents();
  if (slow || grew) drawChart(f.mission_s);
}

function drawEvents() {
  const ol = $("events"); ol.textContent = "";
  const all = [...S.events.values()].sort((a, b) => b.seq - a.seq);
  for (const e of all) {
    const li = document.createElement("li");
    const t = e.flight_s !== null && e.flight_s !== undefined ? `T+${e.flight_s.toFixed(1)}` :
      (e.t_s !== null ? `${e.t_s.toFixed(1)} s` : "");
    li.innerHTML = `<span class="t"></span><span class="kind ${e.kind}"></span><span class="d"></span>`;
    li.querySelector(".t").textContent = t;
    li.querySelector(".kind").textContent = e.kind + (e.vehicle ? ` (${e.vehicle})` : "");
    li.querySelector(".d").textContent = e.detail;
    ol.appendChild(li);
  }
}

function drawChart(now) {
  const svg = $("chart"), W = svg.clientWidth || 600, H = svg.clientHeight || 190;
  svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
  svg.textContent = "";
  const pts = S.mode === "replay" ? S.series.filter((p) => p[0] <= now + 1e-9) : S.series;
  const dur = Math.max(S.layout.duration_s || 1, pts.length ? pts[pts.length - 1][0] : 1);
  // the scale: the figures' range after tatd_start_s (the hand-over's transient would flatten them)
  let ymax = 0.005;
  const t0 = S.layout.tatd_start_s || 0;
  for (const p of pts) for (const k of [1, 2, 3]) if (p[k] !== null && p[0] >= t0 && p[k] > ymax) ymax = p[k];
  ymax *= 1.15;
  const L = 60, B = 18, X = (t) => L + (W - L - 8) * t / dur, Y = (v) => 6 + (H - B - 6) * (1 - v / ymax);
  for (let i = 0; i <= 4; i++) {
    const v = ymax * i / 4, y = Y(v);
    el("line", { x1: L, x2: W - 8, y1: y, y2: y, class: "grid" }, svg);
    el("text", { x: L - 4, y: y + 4, "text-anchor": "end", class: "axis" }, svg).textContent =
      ymax >= 1 ? v.toFixed(2) + " m" : (v * 1e3).toFixed(ymax * 1e3 < 20 ? 1 : 0) + " mm";
  }
  const tstep = dur > 120 ? 30 : dur > 40 ? 10 : 5;
  for (let t = 0; t <= dur; t += tstep)
    el("text", { x: X(t), y: H - 4, "text-anchor": "middle", class: "axis" }, svg).textContent = t + " s";
  const line = (k, stroke) => {
    const d = pts.filter((p) => p[k] !== null)
      .map((p) => `${X(p[0]).toFixed(1)},${Y(Math.min(p[k], ymax)).toFixed(1)}`).join(" ");
    if (d) el("polyline", { points: d, class: "series", stroke }, svg);
  };
  line(3, "#b9bfcc"); line(2, "#8e44ad"); line(1, "#2b6cb0");
  if (S.layout.tatd_start_s) {
    const x = X(S.layout.tatd_start_s);
    el("line", { x1: x, x2: x, y1: 6, y2: H - B, class: "grid", "stroke-dasharray": "3 3" }, svg);
  }
}

// -- live ------------------------------------------------------------------------------------------
function onFrame(f) {
  const now = performance.now();
  S.received = (S.received || 0) + 1;
  S.arrivals = (S.arrivals || []).filter((t) => now - t < 2000); S.arrivals.push(now);
  $("rate").textContent = S.arrivals.length > 1 ? (S.arrivals.length / 2).toFixed(0) + " Hz" : "";
  f.vehicles.forEach((veh, i) => {
    if (!veh.pos) return;
    const t = S.trails[i]; t.push(veh.pos); if (t.length > TRAIL_MAX) t.shift();
  });
  if (f.mission_s !== null) S.series.push([f.mission_s, f.tatd_m, f.formation_dev_m, f.formation_now_m]);
  render(f);
}

async function command(what) {
  $("cmdnote").textContent = `${what} all: sending...`;
  try {
    const r = await fetch("/api/command", {
      method: "POST", headers: { "Content-Type": "application/json", "X-GCS-Token": S.token || "" },
      body: JSON.stringify({ command: what }),
    });
    const j = await r.json();
    $("cmdnote").textContent = r.ok ? `${what} all: ${j.detail}` : `${what} all refused (${r.status}): ${j.error}`;
  } catch (err) {
    $("cmdnote").textContent = `${what} all failed: ${err}`;
  }
}

function connect() {
  const ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws");
  ws.onopen = () => { $("conn").className = "conn on"; };
  ws.onmessage = (ev) => {
    const m = JSON.parse(ev.data);
    if (m.type === "hello") setup(m);
    else if (m.type === "frame") onFrame(m);
    else if (m.type === "end") {
      S.ended = true; $("hold").disabled = $("land").disabled = true;
      $("cmdnote").textContent = `flight ended: ${m.outcome}`;
    }
  };
  ws.onclose = () => {
    $("conn").className = "conn off";
    if (!S.ended && S.mode === "live") setTimeout(connect, 1000);
  };
}

// -- replay: the whole flight arrives at once; play it here ----------------------------------------------
function startReplay(frames) {
  S.frames = frames;
  S.series = frames.filter((f) => f.mission_s !== null)
    .map((f) => [f.mission_s, f.tatd_m, f.formation_dev_m, f.formation_now_m]);
  const sl = $("slider");
  sl.min = frames[0].mission_s; sl.max = frames[frames.length - 1].mission_s; sl.value = sl.min;
  S.rt = +sl.min;
  showAt(S.rt);
}

function frameIndex(t) {
  const fr = S.frames; let lo = 0, hi = fr.length - 1;
  while (lo < hi) { const mid = (lo + hi + 1) >> 1; if (fr[mid].mission_s <= t) lo = mid; else hi = mid - 1; }
  return lo;
}

function showAt(t, force = true) {
  const i = frameIndex(t);
  $("rtime").textContent = `${t.toFixed(1)} s of ${(+$("slider").max).toFixed(1)} s`;
  $("slider").value = t;
  if (!force && i === S.shown) return; // the next frame is not due yet
  S.shown = i;
  S.trails = S.layout.names.map((_, d) => {
    const out = [];
    for (let j = Math.max(0, i - 2 * TRAIL_MAX); j <= i; j += 2) if (S.frames[j].vehicles[d].pos) out.push(S.frames[j].vehicles[d].pos);
    return out;
  });
  const f = S.frames[i];
  S.events = new Map(); // the events up to this time
  render(Object.assign({}, f, { events: (f.events || []) }), true);
}

function tick(ts) {
  if (!S.playing) return;
  const dt = S.lastTs ? (ts - S.lastTs) / 1000 : 0; S.lastTs = ts;
  S.rt = Math.min(S.rt + dt * +$("speed").value, +$("slider").max);
  showAt(S.rt, false);
  if (S.rt >= +$("slider").max) { S.playing = false; $("play").textContent = "Play"; return; }
  requestAnimationFrame(tick);
}

window.addEventListener("DOMContentLoaded", () => {
  $("hold").onclick = () => command("hold");
  $("land").onclick = () => command("land");
  $("play").onclick = () => {
    S.playing = !S.playing; $("play").textContent = S.playing ? "Pause" : "Play";
    if (S.playing) { if (S.rt >= +$("slider").max) S.rt = +$("slider").min; S.lastTs = 0; requestAnimationFrame(tick); }
  };
  $("slider").oninput = () => { S.rt = +$("slider").value; showAt(S.rt); };
  window.addEventListener("resize", () => {
    if (!S.layout) return;
    S.views.forEach((v) => v.layoutScale()); drawPaths(); if (S.last) render(S.last, true);
  });
  connect();
});
