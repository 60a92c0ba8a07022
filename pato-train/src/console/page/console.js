// The PATO console page: draws the fleet from the runtime's state messages and sends the
// person's commands and control input over one WebSocket. Plain JavaScript, no libraries.
"use strict";

const REASONS = {
  uncertain_task: "task uncertainty",
  unseen_state: "policy uncertainty",
  risk: "risk (Q-function)",
  teleoperation: "needs teleoperation",
};
const COLORS = ["#2f63d6", "#e0a81a", "#2c9a45", "#b8443f", "#7a55a8", "#3a9aa5"];
// Each uncertainty trace shows the last TRACE_SECONDS of simulated time: TRACE samples at the
// environment's control rate (set from `hello`).
const TRACE_SECONDS = 12;
let TRACE = 120;
const DEADZONE = 0.15;
const SLOW = 0.25; // the share of full speed in slow mode, for fine placing
// The connection lamp: a ping each second; its round trip above these is amber, then red.
const PING_EVERY_MS = 500, AMBER_MS = 150, RED_MS = 400;

let socket = null;
let hello = null;
let state = null;
let ended = false;
let bounds = null;
const traces = []; // per robot: {task: [], policy: []}
const keys = new Set();
let gripper = []; // per robot: commanded closed, as the page toggles it
let lastInput = "";
let cursor = 0;
let padButtons = [];
let myPage = null; // this page's id, from the server's welcome
// This page's selection, kept here so that a command right after a selection goes to the robot
// just selected (the server's copy arrives with the next state).
let mySelection = null;

// This page's own selection and view (each open page has its own).
function mine() {
  const p = state && state.pages && state.pages.find((q) => q.id === myPage);
  return p || { selected: state ? state.selected : 0, view: state ? state.view : "robots" };
}
let slow = false;
const pings = new Map(); // id -> sent at (performance.now())
let pingId = 0, lastRtt = null, lastPongAt = null;

const $ = (id) => document.getElementById(id);

function send(message) {
  if (socket && socket.readyState === WebSocket.OPEN) socket.send(JSON.stringify(message));
}

function notice(text, cls) {
  const li = document.createElement("li");
  li.textContent = `${state ? state.time.toFixed(1) : "0.0"} s: ${text}`;
  if (cls) li.className = cls;
  const list = $("notices");
  list.prepend(li);
  while (list.children.length > 60) list.lastChild.remove();
}

function connect() {
  socket = new WebSocket(`ws://${location.host}/ws`);
  socket.onopen = () => {
    $("connection").textContent = "connected"; $("connection").className = "good";
    // A new socket is a new page to the server: it learns this one's selection again.
    if (mySelection !== null) send({ type: "select", robot: mySelection });
  };
  socket.onclose = () => {
    $("connection").textContent = ended ? "session over" : "offline: reconnecting…";
    $("connection").className = "bad";
    if (!ended) setTimeout(connect, 1000);
  };
  socket.onmessage = (event) => {
    let m;
    try { m = JSON.parse(event.data); } catch (e) { console.error("not JSON", event.data); return; }
    if (m.type === "welcome") { myPage = m.page; window.myPage = m.page; }
    else if (m.type === "hello") onHello(m);
    else if (m.type === "state") onState(m);
    else if (m.type === "error") notice(`refused: ${m.message}`, "bad");
    else if (m.type === "notice") notice((m.robot === null || m.robot === undefined ? "" : `robot ${m.robot + 1}: `) + m.text);
    else if (m.type === "pong") onPong(m);
    else if (m.type === "frame") onFrame(m);
    else if (m.type === "ended") onEnded(m);
  };
}

// Per robot and camera: the last frame shown, with its simulated time and when it arrived
// (read by the tests and `bench console`).
window.cameraFrames = {};

function onHello(m) {
  hello = m;
  TRACE = Math.max(2, Math.round(TRACE_SECONDS * m.control_hz));
  const views = $("camera-views");
  $("cameras").hidden = !(m.cameras && m.cameras.length);
  if (views.children.length !== (m.cameras || []).length) {
    views.innerHTML = "";
    for (const camera of m.cameras || []) {
      const figure = document.createElement("figure");
      figure.innerHTML = `<img class="camera" data-camera="${camera}" width="224" height="224" alt="${camera} camera"><figcaption>${camera}</figcaption>`;
      views.appendChild(figure);
    }
  }
  $("session").textContent = `${m.experiment}: ${m.method}, ${m.robots} robot(s)`;
  const tiles = $("tiles");
  if (tiles.children.length === m.robots) return; // a reconnect: keep the traces
  tiles.innerHTML = "";
  for (let i = 0; i < m.robots; i++) {
    traces.push({ task: [], policy: [] });
    gripper.push(false);
    const t = document.createElement("div");
    t.className = "tile";
    t.id = `robot-${i}`;
    t.innerHTML = `
      <div class="top"><span class="lamp" data-state="idle"></span><span class="name">Robot ${i + 1}</span>
        <span class="reason"></span><span class="status"></span></div>
      <div class="views"><img class="thumb" alt="camera" hidden><canvas class="scene" width="640" height="420"></canvas></div>
      <div class="row"><span class="subtask"></span><span class="task"></span></div>
      <div class="row models" hidden></div>
      <div class="warning wrong-task" hidden></div>
      <div class="progress"><div></div></div>
      <div class="row"><span>task uncertainty</span><span class="tu"></span></div>
      <canvas class="trace task-trace" width="600" height="84"></canvas>
      <div class="row"><span>policy uncertainty</span><span class="pu"></span></div>
      <canvas class="trace policy-trace" width="600" height="84"></canvas>
      <div class="handback" data-accepted=""></div>
      <div class="buttons">
        <button class="take">Take over (T)</button><button class="back">Hand back (H)</button><button class="reset">Reset (X)</button>
      </div>`;
    t.addEventListener("click", () => select(i));
    t.querySelector(".take").addEventListener("click", (e) => { e.stopPropagation(); select(i); send({ type: "take_over", robot: i }); });
    t.querySelector(".back").addEventListener("click", (e) => { e.stopPropagation(); send({ type: "hand_back", robot: i }); });
    t.querySelector(".reset").addEventListener("click", (e) => { e.stopPropagation(); send({ type: "reset", robot: i }); });
    tiles.appendChild(t);
  }
}

function sendPing() {
  if (socket && socket.readyState === WebSocket.OPEN) {
    pingId += 1;
    pings.set(pingId, performance.now());
    send({ type: "ping", id: pingId });
  }
  showConnection();
}

function onPong(m) {
  window.lastPong = m;
  const at = pings.get(m.id);
  if (at === undefined) return;
  pings.delete(m.id);
  lastRtt = performance.now() - at;
  lastPongAt = performance.now();
  showConnection();
}

// The round trip of the last ping (a command to the robots' next step and back), and a lamp:
// green, amber above AMBER_MS, red above RED_MS or with no answer for three pings.
function showConnection() {
  const lamp = $("link-lamp"), text = $("latency");
  const silent = lastPongAt === null || performance.now() - lastPongAt > 3 * PING_EVERY_MS;
  const open = socket && socket.readyState === WebSocket.OPEN;
  const quality = !open || silent ? "bad" : lastRtt > RED_MS ? "bad" : lastRtt > AMBER_MS ? "slow" : "good";
  lamp.dataset.quality = quality;
  text.textContent = !open ? "–" : lastRtt === null ? "measuring…" : `${Math.round(lastRtt)} ms` + (silent ? " (no answer)" : "");
}

function onFrame(m) {
  const src = `data:image/jpeg;base64,${m.jpeg}`;
  const shown = (window.cameraFrames[m.robot] ||= {});
  shown[m.camera] = { time: m.time, arrived: performance.now(), thumbnail: m.thumbnail, count: ((shown[m.camera] || {}).count || 0) + 1 };
  if (!m.thumbnail && state && m.robot === selected()) {
    const img = document.querySelector(`#camera-views img[data-camera="${m.camera}"]`);
    if (img) img.src = src;
    $("cameras-title").textContent = `Robot ${m.robot + 1}: cameras`;
    $("cameras-age").textContent = `view of ${m.time.toFixed(1)} s`;
  }
  // The tile shows its robot's first camera, large or thumbnail, whichever came last.
  if (hello && m.camera === hello.cameras[0]) {
    const thumb = document.querySelector(`#robot-${m.robot} .thumb`);
    if (thumb) { thumb.src = src; thumb.hidden = false; }
  }
}

function select(i) {
  if (!hello) return;
  const robot = ((i % hello.robots) + hello.robots) % hello.robots;
  mySelection = robot;
  send({ type: "select", robot });
}

function onState(s) {
  const first = state === null;
  state = s;
  $("clock").textContent = `${s.time.toFixed(1)} s of ${hello ? hello.session_seconds.toFixed(0) : "?"} s` + (s.lag_seconds > 0.5 ? ` (${s.lag_seconds.toFixed(1)} s behind)` : "");
  $("demos").textContent = s.demonstrations;
  $("side-count").textContent = s.side_tasks_answered;
  $("side-answered").textContent = s.side_tasks_answered;
  $("side-misses").textContent = s.side_task_misses;
  const onSide = mine().view === "side_task";
  $("robots-view").hidden = onSide;
  $("side-view").hidden = !onSide;
  $("view-toggle").textContent = onSide ? "Robots (V)" : "Side task (V)";
  if (first || !bounds) bounds = fit(s.robots);
  s.robots.forEach((r, i) => {
    const tr = traces[i];
    if (!tr) return;
    tr.task.push(r.task_uncertainty); tr.policy.push(r.policy_uncertainty);
    if (tr.task.length > TRACE) { tr.task.shift(); tr.policy.shift(); }
    if (!(r.driven && r.driver === myPage)) gripper[i] = r.gripper_closed;
  });
  if (onSide) drawItem(s.side_task); else s.robots.forEach((r, i) => drawTile(i, r, s));
}

function onEnded(m) {
  ended = true;
  $("ended-text").textContent = m.summary;
  $("ended").hidden = false;
}

// The schematic's extent: the environment's workspace and fixtures where it states them (so the
// gripper never leaves the drawing), else every object and gripper seen at the start, with a
// margin; the same for all tiles so that robots compare at a glance.
function fit(robots) {
  if (hello && hello.workspace) {
    const [lo, hi] = hello.workspace;
    const corners = [lo, hi, ...(hello.fixtures || []).flatMap((f) => [f.centre.map((c, k) => c - f.half[k]), f.centre.map((c, k) => c + f.half[k])])];
    const pad = 0.03;
    const x0 = Math.min(...corners.map((p) => p[0])) - pad, x1 = Math.max(...corners.map((p) => p[0])) + pad;
    const y0 = Math.min(...corners.map((p) => p[1])) - pad, y1 = Math.max(...corners.map((p) => p[1])) + pad;
    const span = Math.max(x1 - x0, y1 - y0), cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
    return { x0: cx - span / 2, x1: cx + span / 2, y0: cy - span / 2, y1: cy + span / 2, z0: Math.min(0, lo[2]) - 0.02, z1: hi[2] + 0.05 };
  }
  const pts = robots.flatMap((r) => [r.eef, ...r.objects]).filter((p) => p.some((v) => v !== 0));
  if (pts.length === 0) return null;
  const lo = [0, 1, 2].map((k) => Math.min(...pts.map((p) => p[k])));
  const hi = [0, 1, 2].map((k) => Math.max(...pts.map((p) => p[k])));
  const pad = 0.12;
  const b = { x0: lo[0] - pad, x1: hi[0] + pad, y0: lo[1] - pad, y1: hi[1] + pad, z0: Math.min(0, lo[2]) - 0.02, z1: hi[2] + 0.1 };
  const span = Math.max(b.x1 - b.x0, b.y1 - b.y0);
  const cx = (b.x0 + b.x1) / 2, cy = (b.y0 + b.y1) / 2;
  return { x0: cx - span / 2, x1: cx + span / 2, y0: cy - span / 2, y1: cy + span / 2, z0: b.z0, z1: Math.max(b.z1, b.z0 + 0.3) };
}

function drawTile(i, r, s) {
  const t = $(`robot-${i}`);
  if (!t) return;
  t.classList.toggle("selected", i === selected());
  const yours = r.driver === myPage, theirs = r.driver !== null && r.driver !== undefined && r.driver !== myPage;
  const lamp = t.querySelector(".lamp");
  const lampState = r.asking ? "asking" : r.driven && yours ? "driven" : r.status === "teleoperated" ? "controlled" : "idle";
  lamp.dataset.state = lampState;
  lamp.dataset.reason = r.asking || "";
  t.dataset.status = r.status;
  t.querySelector(".reason").textContent = r.asking ? `asks: ${REASONS[r.asking] || r.asking}` : "";
  t.querySelector(".status").textContent = r.driven && yours ? "you drive it" : yours ? "yours (select it to drive)" : theirs ? "driven from another page" : r.status;
  t.querySelector(".subtask").textContent = `${r.subtask || "–"} (step ${r.step}, episode ${r.episode + 1})`;
  t.querySelector(".task").textContent = `want: ${r.intended}` + (r.consistent.length === 1 ? `, heading: ${r.consistent[0]}` : "");
  // Which models this episode runs, where they change during the session (--continual).
  const models = t.querySelector(".models");
  models.hidden = !r.models;
  models.textContent = r.models ? `models: ${r.models}` : "";
  t.dataset.models = r.models || "";
  // Committed to another task than the one wanted (by the robot or by the person's driving).
  const wrong = r.consistent.length > 0 && !r.consistent.includes(r.intended);
  const warning = t.querySelector(".wrong-task");
  warning.hidden = !wrong;
  warning.textContent = wrong ? `⚠ heading for ${r.consistent.join(" or ")}, but the task is ${r.intended}: steer back or reset` : "";
  // While you hold it: would the gate take it back now?
  const hb = t.querySelector(".handback");
  const held = r.status === "waiting" || r.status === "teleoperated";
  hb.dataset.accepted = held && r.handback_accepted !== null && r.handback_accepted !== undefined ? String(r.handback_accepted) : "";
  hb.textContent = !held || r.handback_accepted === null || r.handback_accepted === undefined ? ""
    : r.handback_accepted ? "hand-back: the robot would take it now" : "hand-back: it would ask again here (an uncertainty is above its line)";
  const k = hello.subtasks.indexOf(r.subtask);
  t.querySelector(".progress div").style.width = `${k < 0 ? 0 : (100 * (k + 1)) / hello.subtasks.length}%`;
  t.querySelector(".take").disabled = theirs || !(r.status === "waiting" || r.status === "autonomous" || (r.status === "teleoperated" && !yours));
  t.querySelector(".back").disabled = !(r.status === "teleoperated" && hello.accepts_handback);
  t.querySelector(".reset").disabled = !(r.status === "waiting" || r.status === "autonomous" || r.status === "teleoperated");
  // A robot on models a background retraining made runs their recalibrated thresholds.
  const th = r.thresholds || hello.thresholds;
  t.querySelector(".tu").textContent = fmt(r.task_uncertainty) + (th ? ` / ω ${fmt(th.omega)}` : "");
  t.querySelector(".pu").textContent = fmt(r.policy_uncertainty) + (th ? ` / γ ${fmt(th.gamma)}` : "");
  drawTrace(t.querySelector(".task-trace"), traces[i].task, th && th.omega);
  drawTrace(t.querySelector(".policy-trace"), traces[i].policy, th && th.gamma);
  drawScene(t.querySelector(".scene"), r);
}

function fmt(v) {
  return v === null || v === undefined ? "–" : v.toExponential(2);
}

// Top view (x right, y up) on the left, front view (x right, z up) on the right.
function drawScene(c, r) {
  const g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  if (!bounds) return;
  const W = c.height - 20, left = 10, top = 10, frontLeft = W + 30, frontW = c.width - frontLeft - 10;
  const tx = (x) => left + ((x - bounds.x0) / (bounds.x1 - bounds.x0)) * W;
  const ty = (y) => top + W - ((y - bounds.y0) / (bounds.y1 - bounds.y0)) * W;
  const fx = (x) => frontLeft + ((x - bounds.x0) / (bounds.x1 - bounds.x0)) * frontW;
  const m = W / (bounds.x1 - bounds.x0); // pixels per metre (top view)
  const mf = frontW / (bounds.x1 - bounds.x0); // the front view keeps its aspect: x and z alike
  const fz = (z) => top + W - (z - bounds.z0) * mf;
  g.strokeStyle = "#c9c5b8"; g.lineWidth = 1;
  g.strokeRect(left, top, W, W); g.strokeRect(frontLeft, top, frontW, W);
  g.fillStyle = "#8a877c"; g.font = "20px sans-serif";
  g.fillText("top", left + 6, top + 22); g.fillText("front", frontLeft + 6, top + 22);
  g.fillStyle = "#b5b1a3"; g.fillRect(frontLeft, fz(0), frontW, 3); // the table
  // The workspace's edge and the fixtures (destinations), under everything that moves.
  if (hello.workspace) {
    const [lo, hi] = hello.workspace;
    g.setLineDash([6, 5]); g.strokeStyle = "#a9a596";
    g.strokeRect(tx(lo[0]), ty(hi[1]), tx(hi[0]) - tx(lo[0]), ty(lo[1]) - ty(hi[1]));
    g.strokeRect(fx(lo[0]), fz(hi[2]), fx(hi[0]) - fx(lo[0]), fz(lo[2]) - fz(hi[2]));
    g.setLineDash([]);
  }
  for (const f of hello.fixtures || []) {
    const [cx, cy, cz] = f.centre, [hx, hy, hz] = f.half;
    g.fillStyle = "rgba(90, 90, 100, 0.25)"; g.strokeStyle = "#5a5a64"; g.lineWidth = 2;
    g.fillRect(tx(cx - hx), ty(cy + hy), 2 * hx * m, 2 * hy * m); g.strokeRect(tx(cx - hx), ty(cy + hy), 2 * hx * m, 2 * hy * m);
    g.fillRect(fx(cx - hx), fz(cz + hz), 2 * hx * mf, 2 * hz * mf);
    g.fillStyle = "#4a4a54"; g.font = "16px sans-serif";
    g.fillText(f.name, tx(cx - hx) + 4, ty(cy + hy) + 18);
  }
  const half = 0.025;
  r.objects.forEach((p, k) => {
    g.fillStyle = COLORS[k % COLORS.length];
    g.fillRect(tx(p[0]) - half * m, ty(p[1]) - half * m, 2 * half * m, 2 * half * m);
    g.fillRect(fx(p[0]) - half * mf, fz(p[2] + half), 2 * half * mf, 2 * half * mf);
  });
  // The gripper: its jaws as far apart as the fingers are open.
  const jaw = 0.012 + 0.03 * Math.max(0, Math.min(1, r.opening));
  g.strokeStyle = r.gripper_closed ? "#c02020" : "#202020"; g.lineWidth = 4;
  g.beginPath();
  g.moveTo(tx(r.eef[0] - jaw), ty(r.eef[1]) - 12); g.lineTo(tx(r.eef[0] - jaw), ty(r.eef[1]) + 12);
  g.moveTo(tx(r.eef[0] + jaw), ty(r.eef[1]) - 12); g.lineTo(tx(r.eef[0] + jaw), ty(r.eef[1]) + 12);
  g.moveTo(fx(r.eef[0] - jaw), fz(r.eef[2])); g.lineTo(fx(r.eef[0] - jaw), fz(r.eef[2]) + 16);
  g.moveTo(fx(r.eef[0] + jaw), fz(r.eef[2])); g.lineTo(fx(r.eef[0] + jaw), fz(r.eef[2]) + 16);
  g.moveTo(fx(r.eef[0] - jaw), fz(r.eef[2])); g.lineTo(fx(r.eef[0] + jaw), fz(r.eef[2]));
  g.stroke();
  g.fillStyle = "#202020";
  g.beginPath(); g.arc(tx(r.eef[0]), ty(r.eef[1]), 4, 0, 2 * Math.PI); g.fill();
  if (hello.objects.length) {
    g.font = "16px sans-serif";
    hello.objects.forEach((name, k) => { g.fillStyle = COLORS[k % COLORS.length]; g.fillText(name, frontLeft + 6, top + 46 + 20 * k); });
  }
}

// A signal's recent values against its threshold, on a log scale around the threshold.
function drawTrace(c, values, threshold) {
  const g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  const seen = values.filter((v) => v !== null && v !== undefined && v > 0);
  if (seen.length === 0 && !threshold) {
    g.fillStyle = "#667"; g.font = "22px sans-serif"; g.fillText("no signal under this method", 8, 50);
    return;
  }
  const centre = Math.log10(threshold || seen[seen.length - 1]);
  const lo = centre - 2, hi = centre + 2;
  const y = (v) => c.height - ((Math.log10(v) - lo) / (hi - lo)) * c.height;
  if (threshold) {
    g.strokeStyle = "#ff6060"; g.setLineDash([8, 6]); g.lineWidth = 2;
    g.beginPath(); g.moveTo(0, y(threshold)); g.lineTo(c.width, y(threshold)); g.stroke(); g.setLineDash([]);
  }
  g.strokeStyle = "#8fb3ff"; g.lineWidth = 3; g.beginPath();
  let pen = false;
  values.forEach((v, k) => {
    if (v === null || v === undefined || v <= 0) { pen = false; return; }
    const px = (k / (TRACE - 1)) * c.width, py = Math.max(2, Math.min(c.height - 2, y(v)));
    if (pen) g.lineTo(px, py); else g.moveTo(px, py);
    pen = true;
  });
  g.stroke();
}

function drawItem(item) {
  const box = $("item");
  if (box.dataset.id !== String(item.id)) {
    box.dataset.id = item.id;
    box.innerHTML = "";
    [...item.text].forEach((ch, k) => {
      const sp = document.createElement("span");
      sp.textContent = ch;
      sp.dataset.pos = k;
      sp.addEventListener("click", () => answer(k));
      box.appendChild(sp);
    });
    cursor = Math.min(cursor, item.text.length - 1);
  }
  [...box.children].forEach((sp, k) => sp.classList.toggle("cursor", k === cursor));
}

function answer(position) {
  if (!state) return;
  send({ type: "answer", item: state.side_task.id, position });
}

function toggleView() {
  if (!state) return;
  send({ type: "view", view: mine().view === "robots" ? "side_task" : "robots" });
}

function selected() {
  return mySelection === null ? mine().selected : mySelection;
}

function command(kind) {
  if (!state) return;
  send({ type: kind, robot: selected() });
}

function toggleSlow() {
  slow = !slow;
  $("slow").hidden = !slow;
  pushInput(true);
}

function toggleGripper() {
  const i = selected();
  gripper[i] = !gripper[i];
  pushInput(true);
}

// Key held -> axis value; the page sends the input whenever it changes.
function keyAxes() {
  const on = (...names) => names.some((n) => keys.has(n));
  const side = state && mine().view === "side_task";
  const x = side ? 0 : (on("KeyD", "ArrowRight") ? 1 : 0) - (on("KeyA", "ArrowLeft") ? 1 : 0);
  const y = side ? 0 : (on("KeyW", "ArrowUp") ? 1 : 0) - (on("KeyS", "ArrowDown") ? 1 : 0);
  const z = (on("KeyR") ? 1 : 0) - (on("KeyF") ? 1 : 0);
  return [x, y, z];
}

function padAxes(pad) {
  if (!pad) return [0, 0, 0];
  const dz = (v) => (Math.abs(v) < DEADZONE ? 0 : v);
  const trig = (b) => (pad.buttons[b] ? pad.buttons[b].value : 0);
  const z = dz(-(pad.axes[3] || 0)) + trig(7) - trig(6);
  return [dz(pad.axes[0] || 0), dz(-(pad.axes[1] || 0)), z];
}

function pushInput(force) {
  const pad = navigator.getGamepads ? [...navigator.getGamepads()].find((p) => p) : null;
  const k = keyAxes(), p = padAxes(pad);
  const scale = slow ? SLOW : 1;
  const axes = [0, 1, 2].map((a) => Math.max(-1, Math.min(1, Math.round((k[a] + p[a]) * scale * 100) / 100)));
  const message = { type: "input", axes, gripper_closed: !!gripper[selected()] };
  const text = JSON.stringify(message);
  if (force || text !== lastInput) { lastInput = text; send(message); }
}

function pollPad() {
  const pad = navigator.getGamepads ? [...navigator.getGamepads()].find((p) => p) : null;
  $("pad-status").textContent = pad ? `gamepad: ${pad.id}` : "no gamepad (press a button on it to connect)";
  if (pad) {
    const pressed = pad.buttons.map((b) => b.pressed);
    const edge = (b) => pressed[b] && !padButtons[b];
    const side = state && mine().view === "side_task";
    if (side) {
      const x = pad.axes[0] || 0;
      if (Math.abs(x) > 0.6 && !pollPad.stick) { moveCursor(x > 0 ? 1 : -1); }
      pollPad.stick = Math.abs(x) > 0.6;
      if (edge(0)) answer(cursor);
    } else {
      if (edge(0)) toggleGripper();
      if (edge(2)) command("take_over");
      if (edge(1)) command("hand_back");
      if (edge(3)) command("reset");
      if (edge(4)) select(selected() - 1);
      if (edge(5)) select(selected() + 1);
      if (edge(10)) toggleSlow();
    }
    if (edge(8)) toggleView();
    padButtons = pressed;
  }
  pushInput(false);
  requestAnimationFrame(pollPad);
}

function moveCursor(d) {
  if (!state) return;
  const n = state.side_task.text.length;
  cursor = (cursor + d + n) % n;
  drawItem(state.side_task);
}

document.addEventListener("keydown", (e) => {
  if (e.repeat && keys.has(e.code)) { e.preventDefault(); return; }
  const side = state && mine().view === "side_task";
  keys.add(e.code);
  let used = true;
  if (e.code === "KeyV") toggleView();
  else if (side && (e.code === "ArrowLeft" || e.code === "ArrowRight")) moveCursor(e.code === "ArrowRight" ? 1 : -1);
  else if (side && (e.code === "Enter" || e.code === "NumpadEnter")) answer(cursor);
  else if (side) used = false;
  else if (e.code === "Space") toggleGripper();
  else if (e.code === "KeyQ") toggleSlow();
  else if (e.code === "KeyT") command("take_over");
  else if (e.code === "KeyH") command("hand_back");
  else if (e.code === "KeyX") command("reset");
  else if (e.code === "Tab") select(selected() + (e.shiftKey ? -1 : 1));
  else if (/^Digit[1-9]$/.test(e.code)) select(Number(e.code.slice(5)) - 1);
  else used = ["KeyW", "KeyA", "KeyS", "KeyD", "KeyR", "KeyF", "ArrowUp", "ArrowDown", "ArrowLeft", "ArrowRight"].includes(e.code);
  if (used) e.preventDefault();
  pushInput(false);
});
document.addEventListener("keyup", (e) => { keys.delete(e.code); pushInput(false); });
// Keys released while the window had no focus would otherwise stay held.
window.addEventListener("blur", () => { keys.clear(); pushInput(false); });

$("view-toggle").addEventListener("click", toggleView);
$("end-session").addEventListener("click", () => {
  if (confirm("End the session now? What was collected is written.")) send({ type: "end_session" });
});

connect();
requestAnimationFrame(pollPad);
setInterval(sendPing, PING_EVERY_MS);
