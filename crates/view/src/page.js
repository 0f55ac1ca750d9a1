// The live view page: takes binary frames (see world-server/src/view_frame.rs) pushed over a
// WebSocket and draws them on a canvas with the conventions of `orchestrator render`.
"use strict";
const params = new URLSearchParams(location.search);
const TOKEN = params.get("token") || "";
const $ = (id) => document.getElementById(id);
const api = (path, extra) => `/api/${path}?token=${encodeURIComponent(TOKEN)}${extra || ""}`;
const HEADER = 64;
const COL = {
  F1: "rgb(40,170,40)", F2: "rgb(235,185,0)", F3: "rgb(0,160,170)", F4: "rgb(140,90,40)", V1: "rgb(0,0,0)", V2: "rgb(30,90,230)",
  nest: [220, 40, 40], food: [40, 170, 40], waypoints: [[235, 185, 0], [0, 160, 170]], obstacle: "rgb(150,150,150)",
  paused: "rgb(160,80,220)", dead: "rgb(210,30,30)",
};
let world = null, scale = 1, frame = null, framesDrawn = 0, lastSeq = 0;
let history = []; // [time, trips]
let prev = null;  // previous frame's (time, wall) for the real-time factor
let paused = false;

function decode(buf) {
  const dv = new DataView(buf);
  const n = dv.getUint32(4, true);
  const f = (k) => new Float32Array(buf, HEADER + 4 * k * n, n);
  const u = (k) => dv.getUint32(24 + 4 * k, true);
  return {
    n, time: dv.getFloat64(8, true), wall: dv.getFloat64(16, true),
    trips: u(0), beacons: u(1), foragers: u(2), dead: u(3), respawned: u(4),
    rejected: u(5), overflow: u(6), flags: u(7), speed: dv.getFloat64(56, true),
    x: f(0), y: f(1), heading: f(2), w: f(3), v1x: f(4), v1y: f(5), v2x: f(6), v2y: f(7),
    state: new Uint8Array(buf, HEADER + 32 * n, n), live: new Uint8Array(buf, HEADER + 33 * n, n),
  };
}

function layout() {
  const [w, h] = world.size;
  const side = 270;
  scale = Math.max(10, Math.min((innerWidth - side) / w, (innerHeight - 4) / h));
  const c = $("arena");
  c.width = Math.round(w * scale);
  c.height = Math.round(h * scale);
  c.dataset.scale = scale;
  $("side").style.left = c.width + 8 + "px";
}
const px = (x) => (x + world.size[0] / 2) * scale;
const py = (y) => (world.size[1] / 2 - y) * scale;

function draw() {
  const c = $("arena"), g = c.getContext("2d");
  g.fillStyle = "#fff";
  g.fillRect(0, 0, c.width, c.height);
  g.strokeStyle = "#000"; g.lineWidth = 1;
  g.strokeRect(0.5, 0.5, c.width - 1, c.height - 1);
  const r = world.region_radius * scale;
  const regions = [[world.nest, COL.nest, "S"], [world.food, COL.food, "T"]];
  // a tour's further regions R2, R3 (labelled in visiting order)
  (world.waypoints || []).forEach((w, i) => regions.push([w, COL.waypoints[Math.min(i, 1)], "R" + (i + 2)]));
  for (const [ctr, col, name] of regions) {
    g.beginPath(); g.arc(px(ctr[0]), py(ctr[1]), r, 0, 2 * Math.PI);
    g.fillStyle = `rgba(${col},0.25)`; g.fill();
    g.strokeStyle = `rgb(${col})`; g.lineWidth = 2; g.stroke();
    if (regions.length > 2) {
      g.fillStyle = `rgb(${col})`; g.font = "12px sans-serif";
      g.fillText(name, px(ctr[0]) - r, py(ctr[1]) - r - 4);
    }
  }
  g.fillStyle = COL.obstacle;
  for (const o of world.obstacles) {
    g.beginPath();
    o.forEach((p, i) => (i ? g.lineTo(px(p[0]), py(p[1])) : g.moveTo(px(p[0]), py(p[1]))));
    g.closePath(); g.fill();
  }
  if (!frame) return;
  const F = frame, n = F.n;
  // guiding velocities, the longest 0.15·min(w,h)/2.5 m (as render)
  let vmax = 0, wmax = 0;
  for (let i = 0; i < n; i++) {
    if (F.state[i] !== 0) continue;
    vmax = Math.max(vmax, Math.hypot(F.v1x[i], F.v1y[i]), Math.hypot(F.v2x[i], F.v2y[i]));
    wmax = Math.max(wmax, F.w[i]);
  }
  const arrow = 0.15 * Math.min(world.size[0], world.size[1]) / 2.5;
  if (vmax > 0) {
    for (const [col, vx, vy] of [[COL.V1, F.v1x, F.v1y], [COL.V2, F.v2x, F.v2y]]) {
      g.beginPath(); g.strokeStyle = col; g.lineWidth = 1;
      for (let i = 0; i < n; i++) {
        if (F.state[i] !== 0) continue;
        const m = Math.hypot(vx[i], vy[i]);
        if (m <= vmax * 1e-3) continue;
        const l = arrow * m / vmax, ux = vx[i] / m, uy = vy[i] / m;
        const x0 = F.x[i], y0 = F.y[i], tx = x0 + ux * l, ty = y0 + uy * l;
        g.moveTo(px(x0), py(y0)); g.lineTo(px(tx), py(ty));
        const hl = Math.min(l * 0.3, arrow * 0.25), a0 = Math.atan2(uy, ux) + Math.PI;
        for (const s of [-1, 1]) {
          const a = a0 - s * 0.45;
          g.moveTo(px(tx), py(ty)); g.lineTo(px(tx + hl * Math.cos(a)), py(ty + hl * Math.sin(a)));
        }
      }
      g.stroke();
    }
  }
  // beacons: black dots sized by ω^F1 + ω^F2
  g.beginPath(); g.fillStyle = "#000";
  for (let i = 0; i < n; i++) {
    if (F.state[i] !== 0 || F.live[i] !== 0) continue;
    const rel = wmax > 0 ? Math.sqrt(F.w[i] / wmax) : 0;
    const rr = 2 + Math.round(rel * 7), X = px(F.x[i]), Y = py(F.y[i]);
    g.moveTo(X + rr, Y); g.arc(X, Y, rr, 0, 2 * Math.PI);
  }
  g.fill();
  // foragers, then paused robots, by colour: one path each
  for (const [st, col] of [[1, COL.F1], [2, COL.F2], [4, COL.F3], [5, COL.F4], [-1, COL.paused]]) {
    g.beginPath(); g.fillStyle = col;
    for (let i = 0; i < n; i++) {
      const s = F.state[i];
      if (s === 3) continue;
      if (st === -1 ? F.live[i] !== 1 : (s !== st || F.live[i] !== 0)) continue;
      const X = px(F.x[i]), Y = py(F.y[i]);
      g.moveTo(X + 3, Y); g.arc(X, Y, 3, 0, 2 * Math.PI);
    }
    g.fill();
  }
  // dead robots: red crosses
  g.beginPath(); g.strokeStyle = COL.dead; g.lineWidth = 2;
  for (let i = 0; i < n; i++) {
    if (F.state[i] === 3 || F.live[i] !== 2) continue;
    const X = px(F.x[i]), Y = py(F.y[i]);
    g.moveTo(X - 4, Y - 4); g.lineTo(X + 4, Y + 4); g.moveTo(X + 4, Y - 4); g.lineTo(X - 4, Y + 4);
  }
  g.stroke();
}

function drawPlot() {
  const c = $("plot"), g = c.getContext("2d");
  g.fillStyle = "#fff"; g.fillRect(0, 0, c.width, c.height);
  g.strokeStyle = "#888"; g.strokeRect(0.5, 0.5, c.width - 1, c.height - 1);
  g.fillStyle = "#444"; g.fillText("trips over time", 4, 11);
  if (history.length < 2) return;
  const tmax = Math.max(history[history.length - 1][0], 1e-9);
  const ymax = Math.max(history[history.length - 1][1], 1);
  g.beginPath(); g.strokeStyle = COL.F1; g.lineWidth = 1.5;
  history.forEach(([t, y], i) => {
    const X = 2 + (c.width - 4) * t / tmax, Y = c.height - 2 - (c.height - 16) * y / ymax;
    i ? g.lineTo(X, Y) : g.moveTo(X, Y);
  });
  g.stroke();
  g.fillText(`${ymax}`, c.width - 30, 24);
}

// dynamic worlds ([[events]]): the regions and obstacles at the frame's time, asked at most
// every 200 ms of wall time (one request at a time)
let geoAsked = 0, geoBusy = false, geoTime = -1;
async function follow(t) {
  if (!world.dynamic || geoBusy || t === geoTime || performance.now() - geoAsked < 200) return;
  geoBusy = true; geoAsked = performance.now();
  try {
    const r = await fetch(api("geometry", `&t=${t}`));
    if (r.ok) {
      const g = await r.json();
      world.nest = g.nest; world.food = g.food; world.obstacles = g.obstacles;
      geoTime = t;
      document.body.dataset.geometryTime = t;
      draw();
    }
  } finally { geoBusy = false; }
}

function show(F) {
  frame = F;
  follow(F.time);
  let released = 0;
  for (let i = 0; i < F.n; i++) if (F.state[i] !== 3) released++;
  $("time").textContent = F.time.toFixed(1);
  if (prev && F.wall > prev.wall && F.time >= prev.time) {
    $("rtf").textContent = ((F.time - prev.time) / (F.wall - prev.wall)).toFixed(1) + "×";
  } else if (F.wall > 0 && world.mode !== "replay") {
    $("rtf").textContent = (F.time / F.wall).toFixed(1) + "×";
  }
  prev = { time: F.time, wall: F.wall };
  $("robots").textContent = F.n;
  $("robots").dataset.released = released;
  $("trips").textContent = F.trips;
  $("beacons").textContent = F.beacons;
  $("foragers").textContent = F.foragers;
  $("dead").textContent = `${F.dead} / ${F.respawned}`;
  $("rejected").textContent = F.rejected;
  $("overflow").textContent = F.overflow;
  if (F.speed > 0) $("speed-now").textContent = `${+F.speed.toPrecision(3)}×`;
  if (world.mode !== "replay") {
    paused = (F.flags & 1) !== 0;
    $("pause").textContent = paused ? "resume" : "pause";
  }
  if (!history.length || F.time < history[history.length - 1][0]) history = [];
  if (!history.length || F.time > history[history.length - 1][0]) history.push([F.time, F.trips]);
  if (history.length > 4000) history = history.filter((_, i) => i % 2 === 0);
  draw(); drawPlot();
  framesDrawn++;
  $("frames").textContent = framesDrawn;
  document.body.dataset.frames = framesDrawn;
}

async function control(cmd, extra) {
  const r = await fetch(api("control", `&cmd=${cmd}${extra || ""}`), { method: "POST" });
  const t = await r.text();
  $("msg").textContent = r.ok ? "" : `${cmd}: ${t}`;
  return r.ok;
}

// live frames: pushed by the server, newest only; each drawn frame is acked (`ack`), which
// is what `sim --view-speed page` steps by
function live() {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const ws = new WebSocket(`${proto}//${location.host}${api("live")}`);
  ws.binaryType = "arraybuffer";
  ws.onmessage = (ev) => {
    show(decode(ev.data));
    ws.send("ack");
  };
  ws.onclose = () => { $("msg").textContent = "the run has ended (or the server is gone)"; };
}

// replay: snapshot times come with the world; the page walks them on its own clock
let rIndex = 0, rPlaying = true, rTimes = [];
async function loadSnapshot(i) {
  const r = await fetch(api("frame", `&index=${i}`));
  if (r.ok) show(decode(await r.arrayBuffer()));
}
async function playReplay() {
  let last = performance.now();
  let t = rTimes[rIndex] || 0;
  for (;;) {
    await new Promise((ok) => setTimeout(ok, 40));
    const now = performance.now();
    if (!rPlaying) { last = now; t = rTimes[rIndex]; continue; }
    t += (now - last) / 1000 * Number($("rspeed").value);
    last = now;
    let j = rIndex;
    while (j + 1 < rTimes.length && rTimes[j + 1] <= t) j++;
    if (j !== rIndex) { rIndex = j; $("slider").value = j; await loadSnapshot(j); }
    if (rIndex + 1 >= rTimes.length) { rPlaying = false; $("play").textContent = "play"; }
  }
}

function robotAt(mx, my) {
  if (!frame) return -1;
  let best = -1, bd = 64;
  for (let i = 0; i < frame.n; i++) {
    if (frame.state[i] === 3) continue;
    const d = (px(frame.x[i]) - mx) ** 2 + (py(frame.y[i]) - my) ** 2;
    if (d < bd) { bd = d; best = i; }
  }
  return best;
}

async function main() {
  const r = await fetch(api("world"));
  if (!r.ok) { $("msg").textContent = `HTTP ${r.status}: ${await r.text()}`; return; }
  world = await r.json();
  $("title").textContent = world.name;
  $("mode").textContent = `(${world.mode})`;
  layout(); draw();
  addEventListener("resize", () => { layout(); draw(); });
  if (world.mode === "replay") {
    $("live-controls").style.display = "none";
    $("replay-controls").style.display = "";
    rTimes = world.snapshots;
    $("slider").max = rTimes.length - 1;
    const start = params.get("index");
    rIndex = start === "last" ? rTimes.length - 1 : Math.min(Number(start) || 0, rTimes.length - 1);
    $("slider").value = rIndex;
    if (params.get("paused") === "1") rPlaying = false;
    $("play").textContent = rPlaying ? "pause" : "play";
    $("play").onclick = () => {
      if (!rPlaying && rIndex + 1 >= rTimes.length) { rIndex = 0; loadSnapshot(0); }
      rPlaying = !rPlaying; $("play").textContent = rPlaying ? "pause" : "play";
    };
    $("slider").oninput = () => { rIndex = Number($("slider").value); loadSnapshot(rIndex); };
    await loadSnapshot(rIndex);
    playReplay();
    return;
  }
  if (world.mode === "run") {
    if (world.realtime_speed) {
      // a realtime fleet: slow down and back up to its --speed (the robots' timers keep it)
      const top = world.realtime_speed;
      $("speed").innerHTML = [1, 0.5, 0.25, 0.1, 0.01].filter((f) => top * f >= world.min_speed)
        .map((f) => `<option value="${top * f}">${+(top * f).toPrecision(3)}×</option>`).join("");
    } else {
      $("speed-box").style.display = "none";
    }
  }
  $("hint").textContent = world.mode === "run" ? "click a robot to kill, pause or respawn it" : "";
  $("pause").onclick = async () => {
    if (await control(paused ? "resume" : "pause")) {
      paused = !paused; $("pause").textContent = paused ? "resume" : "pause";
    }
  };
  $("speed").onchange = () => control("speed", `&value=${$("speed").value}`);
  let target = -1;
  $("arena").onclick = (ev) => {
    if (world.mode !== "run") return;
    target = robotAt(ev.offsetX, ev.offsetY);
    if (target < 0) return;
    const m = $("menu");
    $("menu-title").textContent = `robot ${target}`;
    m.style.left = ev.pageX + 6 + "px"; m.style.top = ev.pageY + 6 + "px"; m.style.display = "block";
  };
  for (const b of document.querySelectorAll("#menu button")) {
    b.onclick = () => {
      $("menu").style.display = "none";
      if (b.dataset.cmd !== "close" && target >= 0) control(b.dataset.cmd, `&id=${target}`);
    };
  }
  live();
}
main();
