// The live view page: takes binary frames (see crates/engine/src/view_frame.rs) pushed over
// a WebSocket (a replay: fetched per snapshot) and draws them on a canvas with the
// conventions of `orchestrator render`. It tells the server what it shows (the part of the
// arena, a raster size, how many robots it draws one by one, the robot it inspects), so a
// frame is sized to the page, not to the swarm.
"use strict";
const params = new URLSearchParams(location.search);
const TOKEN = params.get("token") || "";
// robots drawn one by one up to this many in view; a density raster above
const LOD = Math.max(1, Number(params.get("lod")) || 6000);
const $ = (id) => document.getElementById(id);
const api = (path, extra) => `/api/${path}?token=${encodeURIComponent(TOKEN)}${extra || ""}`;
const MAGIC = 0x32565753, HEADER = 96, LAYERS = 5;
const FLAG = { paused: 1, finished: 2, pacePage: 4, paceMax: 8, steppable: 16, heat: 32 };
const COL = {
  F1: "rgb(40,170,40)", F2: "rgb(235,185,0)", F3: "rgb(0,160,170)", F4: "rgb(140,90,40)", V1: "rgb(0,0,0)", V2: "rgb(30,90,230)",
  nest: [220, 40, 40], food: [40, 170, 40], waypoints: [[235, 185, 0], [0, 160, 170]], obstacle: "rgb(150,150,150)",
  paused: "rgb(160,80,220)", dead: "rgb(210,30,30)",
};
// raster layers: beacons, F1, F2, F3/F4, not alive
const LAYER_RGB = [[0, 0, 0], [40, 170, 40], [235, 185, 0], [0, 160, 170], [210, 30, 30]];
const STATE_NAMES = ["B", "F1", "F2", "unreleased", "F3", "F4"];
const LIVE_NAMES = ["alive", "paused", "dead"];

let world = null, frame = null, framesDrawn = 0, rafs = 0, draws = 0;
const view = { cx: 0, cy: 0, zoom: 1, base: 1, W: 0, H: 0, dpr: 1 };
let dirty = true, ackDue = false, ws = null;
let selected = -1, pick = null, following = false, hover = null;
let status = "waiting"; // waiting, running, paused, finished, lost, replay
let firstTime = null;   // the first frame's time (a page that waited sees the start)
let rtfWindow = [];      // [wall, time] of recent frames
let freshConnection = true;
let drawTimes = [];      // performance.now() of recent drawn frames
let heatMode = "off", arrowsOn = true;

function decode(buf) {
  const dv = new DataView(buf);
  if (buf.byteLength < HEADER || dv.getUint32(0, true) !== MAGIC) throw new Error("not a view frame");
  const u32 = (o) => dv.getUint32(o, true), f32 = (o) => dv.getFloat32(o, true), f64 = (o) => dv.getFloat64(o, true);
  const m = u32(64), rw = dv.getUint16(68, true), rh = dv.getUint16(70, true), k = u32(88), jl = u32(92);
  const pad4 = (x) => Math.ceil(x / 4) * 4;
  const fa = (a) => new Float32Array(buf, HEADER + 4 * m + 4 * a * m, m);
  const heat = (u32(52) & FLAG.heat) !== 0;
  const cells = rw * rh, C = HEADER + pad4(46 * m), Hh = C + pad4(LAYERS * cells), T = Hh + (heat ? 8 * cells : 0);
  const F = {
    n: u32(4), time: f64(8), wall: f64(16),
    trips: u32(24), beacons: u32(28), foragers: u32(32), dead: u32(36), respawned: u32(40),
    rejected: u32(44), overflow: u32(48), flags: u32(52), speed: f64(56),
    m, rw, rh, rect: [f32(72), f32(76), f32(80), f32(84)],
    id: new Uint32Array(buf, HEADER, m), x: fa(0), y: fa(1), heading: fa(2), w1: fa(3), w2: fa(4), ws: fa(5),
    v1x: fa(6), v1y: fa(7), v2x: fa(8), v2y: fa(9),
    state: new Uint8Array(buf, HEADER + 44 * m, m), live: new Uint8Array(buf, HEADER + 45 * m, m),
    counts: new Uint8Array(buf, C, LAYERS * cells), heat: heat ? new Float32Array(buf, Hh, 2 * cells) : null,
    inspect: null,
  };
  if (jl > 0) {
    try { F.inspect = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, T + 4 * k, jl))); } catch (e) { F.inspect = null; }
  }
  return F;
}

// ---- geometry: world metres <-> canvas CSS pixels ----
const scale = () => view.base * view.zoom;
const sx = (x) => (x - view.cx) * scale() + view.W / 2;
const sy = (y) => (view.cy - y) * scale() + view.H / 2;
const wx = (X) => (X - view.W / 2) / scale() + view.cx;
const wy = (Y) => view.cy - (Y - view.H / 2) / scale();

function layout() {
  const c = $("arena"), st = $("stage");
  view.dpr = window.devicePixelRatio || 1;
  view.W = Math.max(50, st.clientWidth);
  view.H = Math.max(50, st.clientHeight);
  c.width = Math.round(view.W * view.dpr);
  c.height = Math.round(view.H * view.dpr);
  const [w, h] = world.size;
  view.base = Math.min(view.W / w, view.H / h) * 0.97;
  const p = $("plot");
  p.width = Math.max(120, p.clientWidth); p.height = 130;
  drawPlot();
  markDirty();
  sendRequest();
}

function resetView() { view.cx = 0; view.cy = 0; view.zoom = 1; following = false; updateFollow(); changed(); }
function zoomAt(X, Y, f) {
  const x = wx(X), y = wy(Y);
  view.zoom = Math.min(4000, Math.max(0.5, view.zoom * f));
  if (following) { changed(); return; }
  view.cx = x - (X - view.W / 2) / scale();
  view.cy = y + (Y - view.H / 2) / scale();
  changed();
}
function changed() { markDirty(); sendRequest(); }

// ---- what the page asks of the server ----
let lastReq = "", reqTimer = null;
function visibleRect() {
  const [w, h] = world.size;
  const x0 = Math.max(-w / 2, wx(0)), x1 = Math.min(w / 2, wx(view.W));
  const y0 = Math.max(-h / 2, wy(view.H)), y1 = Math.min(h / 2, wy(0));
  if (!(x1 > x0 && y1 > y0)) return [-w / 2, -h / 2, w / 2, h / 2];
  return [x0, y0, x1, y1];
}
function request() {
  const r = visibleRect(), s = scale();
  const cell = 3; // CSS pixels per raster cell
  const req = {
    rect: r.map((v) => +v.toPrecision(7)),
    raster: [Math.max(1, Math.min(1024, Math.round((r[2] - r[0]) * s / cell))),
             Math.max(1, Math.min(1024, Math.round((r[3] - r[1]) * s / cell)))],
    lod: LOD,
  };
  if (selected >= 0) req.inspect = selected;
  if (pick) req.pick = pick;
  // a raster carries its beacons' weights only for the pheromone layer
  if (heatMode !== "off") req.heat = true;
  return JSON.stringify(req);
}
function sendRequest(now) {
  if (!world) return;
  if (now && ws && ws.readyState === 1) { lastReq = request(); ws.send(lastReq); return; }
  if (reqTimer) return;
  reqTimer = setTimeout(() => {
    reqTimer = null;
    const r = request();
    if (r === lastReq) return;
    lastReq = r;
    if (world.mode === "replay") loadSnapshot(rIndex);
    else if (ws && ws.readyState === 1) ws.send(r);
  }, 30);
}

// ---- drawing ----
function drawWorld(g) {
  g.fillStyle = "#fff";
  const [w, h] = world.size;
  g.fillRect(sx(-w / 2), sy(h / 2), w * scale(), h * scale());
  g.strokeStyle = "#000"; g.lineWidth = 1;
  g.strokeRect(sx(-w / 2) + 0.5, sy(h / 2) + 0.5, w * scale() - 1, h * scale() - 1);
  g.fillStyle = COL.obstacle;
  for (const o of world.obstacles) {
    g.beginPath();
    o.forEach((p, i) => (i ? g.lineTo(sx(p[0]), sy(p[1])) : g.moveTo(sx(p[0]), sy(p[1]))));
    g.closePath(); g.fill();
  }
}

function drawRegions(g) {
  const r = Math.max(6, world.region_radius * scale());
  const regions = [[world.nest, COL.nest, "S"], [world.food, COL.food, "T"]];
  (world.waypoints || []).forEach((w, i) => regions.push([w, COL.waypoints[Math.min(i, 1)], "R" + (i + 2)]));
  for (const [ctr, col, name] of regions) {
    g.beginPath(); g.arc(sx(ctr[0]), sy(ctr[1]), r, 0, 2 * Math.PI);
    g.fillStyle = `rgba(${col},0.22)`; g.fill();
    // a white halo keeps a small region visible over a crowd
    g.strokeStyle = "rgba(255,255,255,.9)"; g.lineWidth = 5; g.stroke();
    g.strokeStyle = `rgb(${col})`; g.lineWidth = 2; g.stroke();
    g.font = "bold 12px sans-serif";
    const tx = sx(ctr[0]) + r * 0.72 + 2, ty = sy(ctr[1]) - r * 0.72 - 2;
    g.lineWidth = 3; g.strokeStyle = "rgba(255,255,255,.9)"; g.strokeText(name, tx, ty);
    g.fillStyle = `rgb(${col})`; g.fillText(name, tx, ty);
  }
}

// the pheromone field: the strongest ω of a beacon within radio range, per cell of a grid
// over the frame's part of the arena
function drawHeat(g, F) {
  if (heatMode === "off") return;
  if (!F.heatImage || F.heatImage.mode !== heatMode) F.heatImage = heatImage(F);
  const { canvas, x0, y1, w, h } = F.heatImage;
  g.imageSmoothingEnabled = true;
  g.drawImage(canvas, sx(x0), sy(y1), w * scale(), h * scale());
}
function heatImage(F) {
  const [x0, y0, x1, y1] = F.rect;
  const range = world.range;
  const cw = Math.max(range / 4, (x1 - x0) / 256, (y1 - y0) / 256);
  const gw = Math.max(1, Math.ceil((x1 - x0) / cw)), gh = Math.max(1, Math.ceil((y1 - y0) / cw));
  const a = [new Float32Array(gw * gh), new Float32Array(gw * gh)];
  const put = (x, y, w1, w2) => {
    const i = Math.floor((x - x0) / cw), j = Math.floor((y1 - y) / cw);
    if (i < 0 || j < 0 || i >= gw || j >= gh) return;
    const k = j * gw + i;
    if (w1 > a[0][k]) a[0][k] = w1;
    if (w2 > a[1][k]) a[1][k] = w2;
  };
  if (F.rw > 0 && F.heat) {
    const cells = F.rw * F.rh, cwx = (x1 - x0) / F.rw, cwy = (y1 - y0) / F.rh;
    for (let c = 0; c < cells; c++) {
      if (F.counts[c] === 0) continue;
      put(x0 + (c % F.rw + 0.5) * cwx, y1 - (Math.floor(c / F.rw) + 0.5) * cwy, F.heat[c], F.heat[cells + c]);
    }
  } else {
    for (let i = 0; i < F.m; i++) {
      if (F.state[i] !== 0 || F.live[i] !== 0) continue;
      put(F.x[i], F.y[i], F.w1[i], F.w2[i]);
    }
  }
  // within range: a running maximum over rows, then columns (a square of side 2·range)
  const r = Math.max(1, Math.round(range / cw));
  for (const arr of a) dilate(arr, gw, gh, r);
  const max = [0, 0];
  for (let c = 0; c < 2; c++) for (const v of a[c]) if (v > max[c]) max[c] = v;
  const img = new ImageData(gw, gh);
  const use1 = heatMode === "1" || heatMode === "both", use2 = heatMode === "2" || heatMode === "both";
  for (let k = 0; k < gw * gh; k++) {
    const v1 = use1 && max[0] > 0 ? Math.sqrt(a[0][k] / max[0]) : 0;
    const v2 = use2 && max[1] > 0 ? Math.sqrt(a[1][k] / max[1]) : 0;
    const t = v1 + v2;
    if (t <= 0) continue;
    img.data[4 * k] = (40 * v1 + 235 * v2) / t;
    img.data[4 * k + 1] = (170 * v1 + 90 * v2) / t;
    img.data[4 * k + 2] = (40 * v1 + 0 * v2) / t;
    img.data[4 * k + 3] = Math.min(255, 200 * Math.max(v1, v2));
  }
  const off = offscreen("heat", gw, gh);
  off.getContext("2d").putImageData(img, 0, 0);
  return { canvas: off, mode: heatMode, x0, y1, w: gw * cw, h: gh * cw };
}

function dilate(arr, w, h, r) {
  const tmp = new Float32Array(Math.max(w, h));
  for (let j = 0; j < h; j++) {
    for (let i = 0; i < w; i++) {
      let m = 0;
      for (let d = Math.max(0, i - r); d <= Math.min(w - 1, i + r); d++) m = Math.max(m, arr[j * w + d]);
      tmp[i] = m;
    }
    for (let i = 0; i < w; i++) arr[j * w + i] = tmp[i];
  }
  for (let i = 0; i < w; i++) {
    for (let j = 0; j < h; j++) {
      let m = 0;
      for (let d = Math.max(0, j - r); d <= Math.min(h - 1, j + r); d++) m = Math.max(m, arr[d * w + i]);
      tmp[j] = m;
    }
    for (let j = 0; j < h; j++) arr[j * w + i] = tmp[j];
  }
}

const canvases = {};
function offscreen(name, w, h) {
  let c = canvases[name];
  if (!c) c = canvases[name] = document.createElement("canvas");
  if (c.width !== w || c.height !== h) { c.width = w; c.height = h; }
  return c;
}

// a crowded view: robots per cell, coloured by role, darker where denser (built once per
// frame: a pan or zoom of the same frame only draws the picture again)
function drawRaster(g, F) {
  if (!F.rasterImage) F.rasterImage = rasterImage(F);
  const [x0, y0, x1, y1] = F.rect;
  g.imageSmoothingEnabled = false;
  g.drawImage(F.rasterImage, sx(x0), sy(y1), (x1 - x0) * scale(), (y1 - y0) * scale());
}
function rasterImage(F) {
  const cells = F.rw * F.rh;
  let max = 1;
  for (let c = 0; c < cells; c++) {
    let t = 0;
    for (let l = 0; l < LAYERS; l++) t += F.counts[l * cells + c];
    if (t > max) max = t;
  }
  const img = new ImageData(F.rw, F.rh);
  for (let c = 0; c < cells; c++) {
    let t = 0, r = 0, gg = 0, b = 0;
    for (let l = 0; l < LAYERS; l++) {
      const n = F.counts[l * cells + c];
      t += n; r += n * LAYER_RGB[l][0]; gg += n * LAYER_RGB[l][1]; b += n * LAYER_RGB[l][2];
    }
    if (t === 0) continue;
    img.data[4 * c] = r / t; img.data[4 * c + 1] = gg / t; img.data[4 * c + 2] = b / t;
    img.data[4 * c + 3] = 90 + 165 * Math.sqrt(t / max);
  }
  const off = offscreen("raster", F.rw, F.rh);
  off.getContext("2d").putImageData(img, 0, 0);
  return off;
}

function robotRadius() { return Math.min(7, Math.max(2.5, 0.02 * scale())); }

function drawRobots(g, F) {
  const n = F.m, rr = robotRadius();
  let wmax = 0, vmax = 0;
  for (let i = 0; i < n; i++) {
    if (F.state[i] !== 0) continue;
    wmax = Math.max(wmax, F.ws[i]);
    vmax = Math.max(vmax, Math.hypot(F.v1x[i], F.v1y[i]), Math.hypot(F.v2x[i], F.v2y[i]));
  }
  // guiding velocities of the beacons (not the dead), the longest 0.15·min(w,h)/2.5 m (as
  // render) and at most 48 px, so that zooming in keeps them readable
  const arrow = Math.min(48, 0.15 * Math.min(world.size[0], world.size[1]) / 2.5 * scale());
  if (arrowsOn && vmax > 0) {
    for (const [col, vx, vy] of [[COL.V1, F.v1x, F.v1y], [COL.V2, F.v2x, F.v2y]]) {
      g.beginPath(); g.strokeStyle = col; g.lineWidth = 1;
      for (let i = 0; i < n; i++) {
        if (F.state[i] !== 0 || F.live[i] === 2) continue;
        const m = Math.hypot(vx[i], vy[i]);
        if (m <= vmax * 1e-3) continue;
        // in screen pixels (y down)
        const l = arrow * m / vmax, ux = vx[i] / m, uy = -vy[i] / m;
        const X0 = sx(F.x[i]), Y0 = sy(F.y[i]), TX = X0 + ux * l, TY = Y0 + uy * l;
        g.moveTo(X0, Y0); g.lineTo(TX, TY);
        const hl = Math.min(l * 0.3, arrow * 0.25), a0 = Math.atan2(uy, ux) + Math.PI;
        for (const s of [-1, 1]) {
          const a = a0 - s * 0.45;
          g.moveTo(TX, TY); g.lineTo(TX + hl * Math.cos(a), TY + hl * Math.sin(a));
        }
      }
      g.stroke();
    }
  }
  // alive beacons: black dots sized by ω^F1 + ω^F2
  g.beginPath(); g.fillStyle = "#000";
  for (let i = 0; i < n; i++) {
    if (F.state[i] !== 0 || F.live[i] !== 0) continue;
    const rel = wmax > 0 ? Math.sqrt(F.ws[i] / wmax) : 0;
    const r = Math.min(3 * rr, rr * (0.8 + 2 * rel)), X = sx(F.x[i]), Y = sy(F.y[i]);
    g.moveTo(X + r, Y); g.arc(X, Y, r, 0, 2 * Math.PI);
  }
  g.fill();
  // foragers, then paused robots, by colour: one path each
  for (const [st, col] of [[1, COL.F1], [2, COL.F2], [4, COL.F3], [5, COL.F4], [-1, COL.paused]]) {
    g.beginPath(); g.fillStyle = col;
    for (let i = 0; i < n; i++) {
      const s = F.state[i];
      if (s === 3) continue;
      if (st === -1 ? F.live[i] !== 1 : (s !== st || F.live[i] !== 0)) continue;
      const X = sx(F.x[i]), Y = sy(F.y[i]);
      g.moveTo(X + rr, Y); g.arc(X, Y, rr, 0, 2 * Math.PI);
    }
    g.fill();
  }
  // dead robots: red crosses
  const d = rr + 1;
  g.beginPath(); g.strokeStyle = COL.dead; g.lineWidth = 2;
  for (let i = 0; i < n; i++) {
    if (F.state[i] === 3 || F.live[i] !== 2) continue;
    const X = sx(F.x[i]), Y = sy(F.y[i]);
    g.moveTo(X - d, Y - d); g.lineTo(X + d, Y + d); g.moveTo(X + d, Y - d); g.lineTo(X - d, Y + d);
  }
  g.stroke();
}

function drawMarks(g, F) {
  const ring = (x, y, col, w) => {
    g.beginPath(); g.arc(sx(x), sy(y), robotRadius() + 5, 0, 2 * Math.PI);
    g.strokeStyle = col; g.lineWidth = w; g.stroke();
  };
  if (F.inspect && F.inspect.id === selected) ring(F.inspect.x, F.inspect.y, "rgb(220,0,120)", 2.5);
  if (hover && hover.i >= 0 && hover.i < F.m) ring(F.x[hover.i], F.y[hover.i], "rgba(0,0,0,.5)", 1);
}

// the figures, burnt into the canvas (and so into a saved picture or video)
function drawFigures(g, F) {
  const st = status === "replay" ? "" : ` · ${status}`;
  const lines = [`${world.name} (${world.mode})${st}`,
    `t = ${F.time.toFixed(1)} s   trips ${F.trips}   N = ${F.n}`,
    `beacons ${F.beacons}   foragers ${F.foragers}   dead ${F.dead}`];
  g.font = "12px sans-serif";
  const w = Math.max(...lines.map((l) => g.measureText(l).width)) + 12;
  const h = 16 * lines.length + 6, x = 8, y = view.H - h - 8;
  g.fillStyle = "rgba(255,255,255,.85)"; g.fillRect(x, y, w, h);
  g.strokeStyle = "#888"; g.lineWidth = 1; g.strokeRect(x + 0.5, y + 0.5, w - 1, h - 1);
  g.fillStyle = "#222";
  lines.forEach((l, k) => g.fillText(l, x + 6, y + 16 + 16 * k));
}

let drawMs = 0; // the last draws' mean time
function draw() {
  const t0 = performance.now();
  try { drawAll(); } finally { drawMs = 0.8 * drawMs + 0.2 * (performance.now() - t0); }
}
function drawAll() {
  draws++;
  const c = $("arena"), g = c.getContext("2d");
  g.setTransform(view.dpr, 0, 0, view.dpr, 0, 0);
  g.fillStyle = "#eee";
  g.fillRect(0, 0, view.W, view.H);
  drawWorld(g);
  const F = frame;
  if (F) {
    drawHeat(g, F);
    if (F.rw > 0) drawRaster(g, F);
  }
  drawRegions(g);
  if (F) {
    if (F.rw === 0) drawRobots(g, F);
    drawMarks(g, F);
    drawFigures(g, F);
  }
  c.dataset.scale = scale();
  c.dataset.zoom = view.zoom;
  c.dataset.cx = view.cx; c.dataset.cy = view.cy;
  document.body.dataset.lod = F ? (F.rw > 0 ? "raster" : "list") : "";
}

// ---- the trips plot: the run's whole history from the server ----
// (at most one fetch on its way; a forced one asked meanwhile follows it)
let plotData = null, plotAsked = 0, plotBusy = null, plotUntil = -1, plotNext = null;
function fetchPlot(until, force) {
  if (plotBusy) { if (force) plotNext = until; return plotBusy; }
  if (!force && performance.now() - plotAsked < 1000 && until >= plotUntil) return null;
  plotAsked = performance.now();
  plotBusy = (async () => {
    await null; // always after this assignment, even if fetch throws at once
    try {
      const bins = Math.max(20, Math.min(600, $("plot").width - 40));
      const r = await fetch(api("trips", `&bins=${bins}&until=${until}`));
      if (r.ok) { plotData = await r.json(); plotUntil = until; drawPlot(); }
    } catch (e) { /* the server is gone: keep the last plot */ } finally {
      plotBusy = null;
      if (plotNext !== null) { const u = plotNext; plotNext = null; fetchPlot(u, true); }
    }
  })();
  return plotBusy;
}
// the run's end: the whole history up to its last frame, after a fetch still on its way,
// asked again every 100 ms for up to 2 s while no answer has come (the server goes away
// once the last frame is acked, so that ack waits for this)
async function finalPlot(until) {
  for (let tries = 0; tries < 20; tries++) {
    while (plotBusy) await plotBusy;
    await fetchPlot(until, true);
    if (plotUntil >= until) return;
    await new Promise((done) => setTimeout(done, 100));
  }
}

function niceStep(max, n) {
  const raw = max / n, p = Math.pow(10, Math.floor(Math.log10(raw || 1)));
  for (const m of [1, 2, 5, 10]) if (raw <= m * p) return m * p;
  return 10 * p;
}

function drawPlot() {
  const c = $("plot"), g = c.getContext("2d");
  const W = c.width, H = c.height, L = 38, R = 8, T = 14, B = 26;
  g.fillStyle = "#fff"; g.fillRect(0, 0, W, H);
  g.fillStyle = "#444"; g.font = "11px sans-serif";
  g.fillText("trips", 2, 10);
  g.fillText("simulated time (s)", W - R - g.measureText("simulated time (s)").width, H - 2);
  if (!plotData) return;
  const ts = plotData.t, ys = plotData.trips;
  const tmax = Math.max(ts[ts.length - 1], 1e-9), ymax = Math.max(ys[ys.length - 1], 1);
  const X = (t) => L + (W - L - R) * t / tmax, Y = (y) => H - B - (H - B - T) * y / ymax;
  g.strokeStyle = "#222"; g.lineWidth = 1;
  g.beginPath(); g.moveTo(L, T); g.lineTo(L, H - B); g.lineTo(W - R, H - B); g.stroke();
  g.fillStyle = "#444"; g.strokeStyle = "#ddd";
  const yt = niceStep(ymax, 4);
  for (let y = 0; y <= ymax + 1e-9; y += yt) {
    g.fillText(String(+y.toPrecision(6)), 2, Y(y) + 4);
    g.beginPath(); g.moveTo(L + 1, Y(y)); g.lineTo(W - R, Y(y)); g.stroke();
  }
  const xt = niceStep(tmax, 4);
  for (let t = 0; t <= tmax + 1e-9; t += xt) {
    const s = String(+t.toPrecision(6));
    g.fillText(s, Math.min(W - R - g.measureText(s).width, X(t) - g.measureText(s).width / 2), H - B + 12);
  }
  g.beginPath(); g.strokeStyle = COL.F1; g.lineWidth = 1.5;
  ts.forEach((t, i) => (i ? g.lineTo(X(t), Y(ys[i])) : g.moveTo(X(t), Y(ys[i]))));
  g.stroke();
  c.dataset.points = ts.length;
  c.dataset.total = plotData.total;
  c.dataset.until = tmax;
  c.dataset.last = ys[ys.length - 1];
}

// ---- figures and status ----
function setStatus(s) {
  status = s;
  document.body.dataset.state = s;
  const b = $("banner");
  const text = {
    waiting: "waiting for the run's first frame…",
    paused: "paused",
    finished: frame ? `run finished at ${frame.time.toFixed(1)} s` : "run finished",
    lost: "connection lost: the run has ended or its server is gone",
  }[s];
  b.textContent = text || "";
  b.style.display = text ? "block" : "none";
  $("status").textContent = text ? `· ${s}` : "";
  const live = world && world.mode !== "replay";
  const over = s === "finished" || s === "lost";
  for (const id of ["pause", "speed"]) $(id).disabled = !live || over;
  $("step").disabled = !live || over || s !== "paused" || !world.steppable;
  for (const bt of document.querySelectorAll("#robot-controls button")) bt.disabled = over;
  if (live) $("pause").textContent = s === "paused" ? "resume" : "pause";
}

function rtfText(F) {
  if (world.mode === "replay") return "-";
  if (F.flags & FLAG.finished) return "-";
  if (F.flags & FLAG.paused) { rtfWindow = []; return "paused"; }
  // the first frame of a connection is the one published before it (a reload's gap may
  // lie between it and the next): the window starts with the second
  if (freshConnection) { freshConnection = false; rtfWindow = []; return "-"; }
  rtfWindow.push([F.wall, F.time]);
  while (rtfWindow.length > 2 && F.wall - rtfWindow[1][0] >= 3) rtfWindow.shift();
  const [w0, t0] = rtfWindow[0];
  if (F.wall - w0 < 0.5 || F.time < t0) return "-";
  return ((F.time - t0) / (F.wall - w0)).toFixed(1) + "×";
}

function speedText(F) {
  if (F.flags & FLAG.pacePage) return "as fast as drawn";
  if (F.flags & FLAG.paceMax) return "full speed";
  if (F.speed > 0) return `${+F.speed.toPrecision(3)}×`;
  return "-";
}

function show(F) {
  frame = F;
  if (firstTime === null) firstTime = F.time;
  followGeometry(F.time);
  $("time").textContent = F.time.toFixed(1);
  $("rtf").textContent = rtfText(F);
  $("speed-now").textContent = speedText(F);
  $("robots").textContent = F.n;
  $("trips").textContent = F.trips;
  $("beacons").textContent = F.beacons;
  $("foragers").textContent = F.foragers;
  $("dead").textContent = `${F.dead} / ${F.respawned}`;
  $("rejected").textContent = F.rejected;
  $("overflow").textContent = F.overflow;
  document.body.dataset.time = F.time;
  if (world.mode !== "replay") {
    // the run's own word, except that the answer to a pause or resume the page just sent
    // stands until a frame confirms it (frames built before it may still arrive)
    const s = F.flags & FLAG.finished ? "finished" : F.flags & FLAG.paused ? "paused" : "running";
    if (!statusHeld || s === statusHeld.s || s === "finished" || performance.now() > statusHeld.until) {
      statusHeld = null;
      setStatus(s);
    }
    const sel = $("speed");
    const v = F.flags & FLAG.pacePage ? "page" : F.flags & FLAG.paceMax ? "max" : F.speed > 0 ? String(+F.speed.toPrecision(6)) : null;
    if (v && document.activeElement !== sel) {
      if (![...sel.options].some((o) => o.value === v)) sel.add(new Option(`${v}×`, v));
      sel.value = v;
    }
  }
  if (F.inspect && pick) { selected = F.inspect.id; pick = null; sendRequest(); }
  if (following && F.inspect && F.inspect.id === selected) { view.cx = F.inspect.x; view.cy = F.inspect.y; sendRequest(); }
  showInspect(F);
  if (world.mode === "replay") { ackDue = true; markDirty(); return; }
  if (F.flags & FLAG.finished) {
    markDirty();
    finalPlot(F.time).then(() => { ackDue = true; markDirty(); });
    return;
  }
  // a paused run's plot reaches its frame (a running one's is at most a second behind)
  fetchPlot(F.time, (F.flags & FLAG.paused) !== 0 && F.time !== plotUntil);
  ackDue = true; markDirty();
}

function fmt(v) { return typeof v === "number" ? +v.toPrecision(4) : v; }
function showInspect(F) {
  const box = $("inspect");
  if (selected < 0) { box.style.display = "none"; return; }
  box.style.display = "block";
  const I = F.inspect && F.inspect.id === selected ? F.inspect : null;
  $("inspect-title").textContent = `robot ${selected}`;
  box.dataset.id = selected;
  if (!I) { $("inspect-body").textContent = "(not in this frame)"; return; }
  const role = I.state === "B" ? "beacon" : I.state === "unreleased" ? "not released yet" : "forager";
  box.dataset.role = role;
  const legs = I.w.map((w, k) => `ω^F${k + 1} ${fmt(w)}   v^F${k + 1} (${fmt(I.v[k][0])}, ${fmt(I.v[k][1])}) m/s`);
  let heard;
  if (I.heard === null) heard = I.heard_note || "not recorded";
  else if (I.heard.from) heard = `${I.heard.beacons} beacon(s)` + (I.heard.from.length ? ": " + I.heard.from.map((b) => `#${b.id} ω ${b.w.map(fmt).join("/")}`).join(", ") : "");
  else heard = `${I.heard.foragers} forager message(s) (${I.heard.by_state.map((c, k) => `F${k + 1}: ${c}`).join(", ")}), ${I.heard.beacons} beacon(s)`;
  $("inspect-body").textContent = [`role ${role}, state ${I.state}, ${I.live}`,
    `at (${fmt(I.x)}, ${fmt(I.y)}) m, heading ${fmt(I.heading)} rad`, ...legs, `heard last step: ${heard}`,
    ...(I.live === "paused" && world.mode === "run" ? ["paused: the run goes on without it until it is resumed"] : [])].join("\n");
  $("robot-controls").style.display = world.mode === "run" ? "" : "none";
}

function updateFollow() {
  $("follow").textContent = following ? "stop following" : "follow";
  document.body.dataset.following = following ? "1" : "";
}

// dynamic worlds ([[events]]): the regions and obstacles at the frame's time, asked at most
// every 200 ms of wall time (one request at a time)
let geoAsked = 0, geoBusy = false, geoTime = -1;
async function followGeometry(t) {
  if (!world.dynamic || geoBusy || t === geoTime || performance.now() - geoAsked < 200) return;
  geoBusy = true; geoAsked = performance.now();
  try {
    const r = await fetch(api("geometry", `&t=${t}`));
    if (r.ok) {
      const g = await r.json();
      world.nest = g.nest; world.food = g.food; world.obstacles = g.obstacles;
      geoTime = t;
      document.body.dataset.geometryTime = t;
      markDirty();
    }
  } catch (e) { /* the server is gone */ } finally { geoBusy = false; }
}

async function control(cmd, extra) {
  if (status === "finished" || status === "lost") { $("msg").textContent = `${cmd}: the run has ended`; return false; }
  try {
    const r = await fetch(api("control", `&cmd=${cmd}${extra || ""}`), { method: "POST" });
    const t = await r.text();
    $("msg").textContent = r.ok ? "" : `${cmd}: ${t}`;
    return r.ok;
  } catch (e) {
    $("msg").textContent = `${cmd}: the run's server does not answer (the run has ended)`;
    return false;
  }
}

// ---- the animation loop: draw when something changed; ack a drawn frame. It runs only
// while there is something to draw, a hand on the arena or a recording (an idle page wakes
// nothing: the run's cores are left to the run) ----
let rafPending = false, held = 0;
function markDirty() {
  dirty = true;
  if (!rafPending) { rafPending = true; requestAnimationFrame(loop); }
}
function loop() {
  rafPending = false;
  if (held > 0 || recorder) { rafPending = true; requestAnimationFrame(loop); }
  rafs++;
  if (!dirty || !world) return;
  dirty = false;
  draw();
  if (ackDue) {
    ackDue = false;
    framesDrawn++;
    const now = performance.now();
    drawTimes.push(now);
    while (drawTimes.length && now - drawTimes[0] > 1000) drawTimes.shift();
    $("frames").textContent = framesDrawn;
    $("fps").textContent = drawTimes.length;
    document.body.dataset.frames = framesDrawn;
    if (ws && ws.readyState === 1) ws.send("ack");
  }
}

// live frames: pushed by the server, newest only; each drawn frame is acked (`ack`), which
// is what `sim --view-speed page` steps by
function live() {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  ws = new WebSocket(`${proto}//${location.host}${api("live")}`);
  ws.binaryType = "arraybuffer";
  ws.onopen = () => { freshConnection = true; sendRequest(true); };
  ws.onmessage = (ev) => {
    if (typeof ev.data === "string") { $("msg").textContent = ev.data; return; }
    try { show(decode(ev.data)); } catch (e) { $("msg").textContent = `a bad frame: ${e.message}`; }
  };
  ws.onclose = () => { if (status !== "finished") setStatus("lost"); };
}

// replay: snapshot times come with the world; the page walks them on its own clock
let rIndex = 0, rPlaying = true, rTimes = [], rClock = 0, rBusy = false, rWanted = -1;
async function loadSnapshot(i) {
  rWanted = i;
  if (rBusy) return;
  rBusy = true;
  try {
    while (rWanted >= 0) {
      const k = rWanted; rWanted = -1;
      const r = await fetch(api("frame", `&index=${k}&req=${encodeURIComponent(request())}`));
      if (r.ok) { show(decode(await r.arrayBuffer())); fetchPlot(rTimes[k], true); }
    }
  } catch (e) { $("msg").textContent = "the replay's server does not answer"; } finally { rBusy = false; }
}
function seek(i, keepPlaying) {
  rIndex = Math.max(0, Math.min(rTimes.length - 1, i));
  rClock = rTimes[rIndex];
  if (!keepPlaying) setPlaying(false);
  $("slider").value = rIndex;
  loadSnapshot(rIndex);
}
function setPlaying(p) {
  rPlaying = p; $("play").textContent = p ? "pause" : "play";
  document.body.dataset.playing = p ? "1" : "";
}
function togglePlay() {
  if (!rPlaying && rIndex + 1 >= rTimes.length) seek(0, true); // play at the end: from the start
  setPlaying(!rPlaying);
}
async function playReplay() {
  let last = performance.now();
  for (;;) {
    await new Promise((ok) => setTimeout(ok, 40));
    const now = performance.now();
    const dt = (now - last) / 1000; last = now;
    if (!rPlaying) continue;
    rClock += dt * Number($("rspeed").value);
    let j = rIndex;
    while (j + 1 < rTimes.length && rTimes[j + 1] <= rClock) j++;
    if (j !== rIndex) { rIndex = j; $("slider").value = j; loadSnapshot(j); }
    if (rIndex + 1 >= rTimes.length) setPlaying(false);
  }
}

// ---- pointing: hover, click (inspect), drag (pan), wheel and pinch (zoom) ----
function nearest(X, Y, within) {
  const F = frame;
  if (!F || F.rw > 0) return -1;
  let best = -1, bd = within * within;
  for (let i = 0; i < F.m; i++) {
    if (F.state[i] === 3) continue;
    const d = (sx(F.x[i]) - X) ** 2 + (sy(F.y[i]) - Y) ** 2;
    if (d < bd) { bd = d; best = i; }
  }
  return best;
}
function tipText(X, Y) {
  const F = frame;
  if (!F) return "";
  if (F.rw > 0) {
    const [x0, y0, x1, y1] = F.rect, x = wx(X), y = wy(Y);
    const i = Math.floor((x - x0) / (x1 - x0) * F.rw), j = Math.floor((y1 - y) / (y1 - y0) * F.rh);
    if (i < 0 || j < 0 || i >= F.rw || j >= F.rh) return "";
    const cells = F.rw * F.rh, c = j * F.rw + i, n = (l) => F.counts[l * cells + c];
    const t = n(0) + n(1) + n(2) + n(3) + n(4);
    return t ? `${t} robot(s) here: ${n(0)} beacons, ${n(1)} F1, ${n(2)} F2` + (n(3) ? `, ${n(3)} F3/F4` : "") + (n(4) ? `, ${n(4)} not alive` : "") + "\n(zoom in to see them one by one)" : "";
  }
  const i = nearest(X, Y, 12);
  hover = i >= 0 ? { i } : null;
  if (i < 0) return "";
  const role = F.state[i] === 0 ? "beacon" : "forager";
  return `robot ${F.id[i]}: ${role} ${STATE_NAMES[F.state[i]]}, ${LIVE_NAMES[F.live[i]] || "?"}\n` +
    `ω^F1 ${fmt(F.w1[i])}  ω^F2 ${fmt(F.w2[i])}\n` +
    `|v^F1| ${fmt(Math.hypot(F.v1x[i], F.v1y[i]))}  |v^F2| ${fmt(Math.hypot(F.v2x[i], F.v2y[i]))} m/s`;
}
function setupPointer() {
  const c = $("arena"), tip = $("tip");
  const pts = new Map();
  let drag = null, pinch = null;
  c.addEventListener("pointerdown", (ev) => {
    c.setPointerCapture(ev.pointerId);
    held++; markDirty();
    pts.set(ev.pointerId, [ev.offsetX, ev.offsetY]);
    if (pts.size === 1) drag = { x: ev.offsetX, y: ev.offsetY, moved: false };
    if (pts.size === 2) {
      const [a, b] = [...pts.values()];
      pinch = { d: Math.hypot(a[0] - b[0], a[1] - b[1]), zoom: view.zoom };
      drag = null;
    }
  });
  c.addEventListener("pointermove", (ev) => {
    if (pts.has(ev.pointerId)) pts.set(ev.pointerId, [ev.offsetX, ev.offsetY]);
    if (pinch && pts.size === 2) {
      const [a, b] = [...pts.values()];
      const d = Math.hypot(a[0] - b[0], a[1] - b[1]);
      zoomAt((a[0] + b[0]) / 2, (a[1] + b[1]) / 2, (pinch.zoom * d / Math.max(1, pinch.d)) / view.zoom);
      return;
    }
    if (drag && (ev.buttons & 1 || ev.pointerType === "touch")) {
      const dx = ev.offsetX - drag.x, dy = ev.offsetY - drag.y;
      if (drag.moved || Math.hypot(dx, dy) > 4) {
        drag.moved = true; following = false; updateFollow();
        c.classList.add("dragging");
        view.cx -= dx / scale(); view.cy += dy / scale();
        drag.x = ev.offsetX; drag.y = ev.offsetY;
        changed();
      }
      return;
    }
    const t = tipText(ev.offsetX, ev.offsetY);
    tip.textContent = t;
    tip.style.display = t ? "block" : "none";
    tip.style.left = Math.min(view.W - 220, ev.offsetX + 14) + "px";
    tip.style.top = Math.min(view.H - 60, ev.offsetY + 14) + "px";
    markDirty();
  });
  const up = (ev) => {
    if (pts.has(ev.pointerId)) held = Math.max(0, held - 1);
    pts.delete(ev.pointerId);
    if (pts.size < 2) pinch = null;
    c.classList.remove("dragging");
    if (drag && !drag.moved && ev.type === "pointerup") clickAt(ev.offsetX, ev.offsetY);
    drag = null;
  };
  c.addEventListener("pointerup", up);
  c.addEventListener("pointercancel", up);
  c.addEventListener("pointerleave", () => { tip.style.display = "none"; hover = null; markDirty(); });
  c.addEventListener("wheel", (ev) => {
    ev.preventDefault();
    zoomAt(ev.offsetX, ev.offsetY, Math.exp(-ev.deltaY * 0.0015));
  }, { passive: false });
}
function clickAt(X, Y) {
  const i = nearest(X, Y, 14);
  if (i >= 0) { select(frame.id[i]); return; }
  if (frame && frame.rw > 0) {
    // a crowded view: the server finds the robot nearest to the click
    pick = [+wx(X).toPrecision(7), +wy(Y).toPrecision(7), 14 / scale()];
    sendRequest();
    return;
  }
  select(-1);
}
function select(id) {
  selected = id; pick = null;
  if (id < 0) { following = false; updateFollow(); }
  showInspect(frame || {});
  changed();
}

// ---- keys ----
function setupKeys() {
  addEventListener("keydown", (ev) => {
    const tag = (ev.target && ev.target.tagName) || "";
    if (tag === "INPUT" || tag === "SELECT" || tag === "TEXTAREA") return;
    const k = ev.key;
    if (k === " ") { ev.preventDefault(); world.mode === "replay" ? togglePlay() : togglePause(); }
    else if (k === "ArrowRight") { ev.preventDefault(); world.mode === "replay" ? seek(rIndex + 1) : stepKey(); }
    else if (k === "ArrowLeft") {
      ev.preventDefault();
      if (world.mode === "replay") seek(rIndex - 1);
      else $("msg").textContent = "a live run cannot go back (a replay of its trace can: orchestrator view)";
    }
    else if (k === "+" || k === "=") zoomAt(view.W / 2, view.H / 2, 1.5);
    else if (k === "-" || k === "_") zoomAt(view.W / 2, view.H / 2, 1 / 1.5);
    else if (k === "0") resetView();
    else if (k === "f" && selected >= 0) toggleFollow();
    else if (k === "Escape") select(-1);
  });
}
let statusHeld = null; // { s, until }: what the page was told, until a frame says so too
function holdStatus(s) { statusHeld = { s, until: performance.now() + 2000 }; setStatus(s); }
async function togglePause() {
  const p = status === "paused";
  if (await control(p ? "resume" : "pause")) holdStatus(p ? "running" : "paused");
}
async function stepKey() {
  if (!world.steppable) { $("msg").textContent = "a realtime fleet cannot go one step at a time"; return; }
  if (status !== "paused") { if (await control("pause")) holdStatus("paused"); return; }
  await control("step");
}
function toggleFollow() {
  following = !following && selected >= 0;
  updateFollow();
  if (following && frame && frame.inspect && frame.inspect.id === selected) { view.cx = frame.inspect.x; view.cy = frame.inspect.y; }
  changed();
}

// ---- recording: a picture of the canvas, a video of it (figures burnt in) ----
function download(blob, name) {
  const a = document.createElement("a");
  a.href = URL.createObjectURL(blob); a.download = name;
  document.body.appendChild(a); a.click(); a.remove();
  setTimeout(() => URL.revokeObjectURL(a.href), 60000);
}
const fileStem = () => `swarm-${world.name}-t${frame ? frame.time.toFixed(0) : 0}`;
let recorder = null, recBytes = 0, videosSaved = 0;
function setupRecord() {
  $("png").onclick = () => { draw(); $("arena").toBlob((b) => b && download(b, fileStem() + ".png"), "image/png"); };
  $("rec").onclick = () => {
    if (recorder) { recorder.stop(); return; }
    if (!window.MediaRecorder || !$("arena").captureStream) { $("msg").textContent = "this browser cannot record video"; return; }
    // VP8 first: it encodes in real time on a small machine, VP9 may not
    const type = ["video/webm;codecs=vp8", "video/webm;codecs=vp9", "video/webm"].find((t) => MediaRecorder.isTypeSupported(t));
    const rec = new MediaRecorder($("arena").captureStream(30), type ? { mimeType: type } : undefined);
    const chunks = [], stem = fileStem();
    recBytes = 0;
    rec.ondataavailable = (e) => { if (e.data.size) { chunks.push(e.data); recBytes += e.data.size; } };
    rec.onstop = () => {
      if (recBytes > 0) { download(new Blob(chunks, { type: "video/webm" }), stem + ".webm"); videosSaved++; }
      else $("msg").textContent = "the recording holds no video yet: nothing saved";
      recorder = null; $("rec").textContent = "record video"; $("rec-status").textContent = "";
    };
    rec.start(250);
    recorder = rec;
    $("rec").textContent = "stop and save"; $("rec-status").textContent = "● recording";
    // a video needs frames: keep redrawing while recording
    const tick = () => { if (recorder) { markDirty(); setTimeout(tick, 100); } };
    tick();
  };
}

function fail(title, text) {
  document.body.classList.add("failed");
  $("error-title").textContent = title;
  $("error-text").textContent = text;
}

async function main() {
  let r;
  try { r = await fetch(api("world")); } catch (e) { fail("The view's server does not answer", "The run may have ended."); return; }
  if (!r.ok) { fail(`HTTP ${r.status}`, await r.text()); return; }
  world = await r.json();
  $("title").textContent = world.name;
  $("mode").textContent = `(${world.mode})`;
  addEventListener("resize", layout);
  layout();
  setupPointer(); setupKeys(); setupRecord();
  $("zoom-in").onclick = () => zoomAt(view.W / 2, view.H / 2, 1.5);
  $("zoom-out").onclick = () => zoomAt(view.W / 2, view.H / 2, 1 / 1.5);
  $("zoom-reset").onclick = resetView;
  $("heat").onchange = () => { heatMode = $("heat").value; changed(); };
  $("arrows").onchange = () => { arrowsOn = $("arrows").checked; markDirty(); };
  $("follow").onclick = toggleFollow;
  $("inspect-close").onclick = () => select(-1);
  for (const b of document.querySelectorAll("#robot-controls button")) {
    b.onclick = () => { if (selected >= 0) control(b.dataset.cmd, `&id=${selected}`); };
  }
  markDirty();
  if (world.mode === "replay") {
    status = "replay"; document.body.dataset.state = "replay";
    $("live-controls").style.display = "none";
    $("replay-controls").style.display = "";
    rTimes = world.snapshots;
    $("slider").max = rTimes.length - 1;
    const start = params.get("index");
    rIndex = start === "last" ? rTimes.length - 1 : Math.max(0, Math.min(Number(start) || 0, rTimes.length - 1));
    rClock = rTimes[rIndex];
    $("slider").value = rIndex;
    setPlaying(params.get("paused") !== "1");
    $("play").onclick = togglePlay;
    $("back").onclick = () => seek(rIndex - 1);
    $("fwd").onclick = () => seek(rIndex + 1);
    $("slider").oninput = () => seek(Number($("slider").value), rPlaying);
    lastReq = request();
    await loadSnapshot(rIndex);
    playReplay();
    return;
  }
  if (world.mode === "run") {
    if (world.realtime_speed) {
      // a realtime fleet: slow down and back up to its --speed (the robots' timers keep it)
      const top = world.realtime_speed;
      $("speed").innerHTML = [1, 0.5, 0.25, 0.1, 0.01].filter((f) => top * f >= world.min_speed)
        .map((f) => `<option value="${+(top * f).toPrecision(6)}">${+(top * f).toPrecision(3)}×</option>`).join("");
    } else {
      $("speed-box").style.display = "none";
    }
  }
  if (!world.steppable) $("step").style.display = "none";
  setStatus("waiting");
  $("pause").onclick = togglePause;
  $("step").onclick = () => control("step");
  $("speed").onchange = () => control("speed", `&value=${$("speed").value}`);
  live();
}

// the page's longest tasks (ms), for scripts and tests
let longest = 0;
try {
  new PerformanceObserver((l) => { for (const e of l.getEntries()) longest = Math.max(longest, e.duration); })
    .observe({ type: "longtask", buffered: true });
} catch (e) { /* no long-task timing in this browser */ }

// for scripts and tests: where a world point is on the screen, and the page's state
window.swarmView = {
  toScreen(x, y) { const b = $("arena").getBoundingClientRect(); return [b.left + sx(x), b.top + sy(y)]; },
  state() {
    return { status, frames: framesDrawn, rafs, draws, drawMs, longest, time: frame && frame.time, firstTime, zoom: view.zoom, scale: scale(),
      cx: view.cx, cy: view.cy, selected, following, lod: frame ? (frame.rw > 0 ? "raster" : "list") : null,
      listed: frame ? frame.m : 0, raster: frame ? [frame.rw, frame.rh] : null, flags: frame && frame.flags,
      recording: recorder !== null, recorded: recBytes, videosSaved, drawn: !dirty };
  },
  robot(id) {
    const F = frame;
    if (!F) return null;
    for (let i = 0; i < F.m; i++) {
      if (F.id[i] === id) {
        return { id, x: F.x[i], y: F.y[i], state: F.state[i], live: F.live[i], w1: F.w1[i], w2: F.w2[i], ws: F.ws[i],
          v1: [F.v1x[i], F.v1y[i]], v2: [F.v2x[i], F.v2y[i]] };
      }
    }
    return null;
  },
  robots() {
    const F = frame, out = [];
    if (!F) return out;
    for (let i = 0; i < F.m; i++) out.push([F.id[i], F.x[i], F.y[i], F.state[i], F.live[i], F.ws[i], Math.hypot(F.v1x[i], F.v1y[i]) + Math.hypot(F.v2x[i], F.v2y[i])]);
    return out;
  },
};
main();
