// The tune page: the calibration signals from /tune.json, two thresholds on log-scale sliders,
// and what the gate would do with them. The shares are computed as pato-core computes them
// (assist::labelled_values and ThresholdChoice): a value is above a threshold unless it is
// <= it, compared in f32. Save posts both values; the answer is Rust's own computation.
"use strict";

const f32 = Math.fround;
const above = (v, t) => !(f32(v) <= f32(t));
let data = null;
const state = { omega: 0, gamma: 0 };
const range = {};

function labelled(trajectories, perSegment) {
  const task = { pos: [], neg: [] }, policy = { pos: [], neg: [] };
  for (const t of trajectories) {
    if (perSegment && t.kind === "perturbed") {
      let stretch = null;
      for (const s of t.steps) {
        if (s.unseen) stretch = stretch === null ? s.policy_uncertainty : Math.max(stretch, s.policy_uncertainty);
        else if (stretch !== null) { policy.pos.push(stretch); stretch = null; }
      }
      if (stretch !== null) policy.pos.push(stretch);
      continue;
    }
    for (const s of t.steps) {
      if (t.kind === "held_out") {
        (s.decision_point ? task.pos : task.neg).push(s.task_uncertainty);
        policy.neg.push(s.policy_uncertainty);
      } else if (t.kind === "perturbed") {
        if (s.unseen) policy.pos.push(s.policy_uncertainty);
      } else if (t.kind === "rollout") {
        (s.decision_point ? task.pos : task.neg).push(s.task_uncertainty);
        if (t.success && !s.unseen) policy.neg.push(s.policy_uncertainty);
      }
    }
  }
  return { omega: task, gamma: policy };
}

function shares(values, t) {
  const count = (v) => v.filter((x) => above(x, t)).length;
  return { caught: count(values.pos), should_ask: values.pos.length, false_asks: count(values.neg), should_not_ask: values.neg.length };
}

const pct = (a, b) => (100 * a / Math.max(b, 1));
function describe(s, what) {
  return `catches ${s.caught}/${s.should_ask} ${what} (${pct(s.caught, s.should_ask).toFixed(0)} %), false asks ${s.false_asks}/${s.should_not_ask} steps (${pct(s.false_asks, s.should_not_ask).toFixed(1)} %)`;
}

// Slider position 0..1000 <-> threshold on a log scale over the signal's observed range.
const toValue = (key, pos) => Math.pow(10, range[key].lo + (range[key].hi - range[key].lo) * pos / 1000);
const toPos = (key, v) => Math.round(1000 * (Math.log10(v) - range[key].lo) / (range[key].hi - range[key].lo));

function setRange(key, values) {
  const all = values.pos.concat(values.neg).filter((v) => v > 0);
  all.push(state[key]);
  range[key] = { lo: Math.log10(Math.min(...all)) - 0.5, hi: Math.log10(Math.max(...all)) + 0.5 };
}

function gateOnHeldOut() {
  let decisions = 0, askedAtDecisions = 0, elsewhere = 0, askedElsewhere = 0;
  for (const t of data.trajectories.filter((t) => t.kind === "held_out")) {
    for (const s of t.steps) {
      const ask = above(s.policy_uncertainty, state.gamma) || above(s.task_uncertainty, state.omega);
      if (s.decision_point) { decisions++; askedAtDecisions += ask; }
      else if (!s.unseen) { elsewhere++; askedElsewhere += ask; }
    }
  }
  return { decisions, askedAtDecisions, elsewhere, askedElsewhere };
}

function drawCurve(key, values) {
  const c = document.getElementById(`${key}-curve`);
  const w = (c.width = c.clientWidth * devicePixelRatio), h = (c.height = c.clientHeight * devicePixelRatio);
  const g = c.getContext("2d");
  const x = (v) => w * (Math.log10(v) - range[key].lo) / (range[key].hi - range[key].lo);
  const y = (share) => h - 6 - (h - 12) * share;
  const curve = (list, color) => {
    g.strokeStyle = color; g.lineWidth = 2; g.beginPath();
    for (let i = 0; i <= 200; i++) {
      const t = toValue(key, i * 5);
      const share = list.filter((v) => above(v, t)).length / Math.max(list.length, 1);
      i ? g.lineTo(x(t), y(share)) : g.moveTo(x(t), y(share));
    }
    g.stroke();
  };
  curve(values.pos, "#7ad67a");
  curve(values.neg, "#ff7a7a");
  const s = shares(values, state[key]);
  g.fillStyle = "#fff"; g.strokeStyle = "#fff";
  g.beginPath(); g.moveTo(x(state[key]), 0); g.lineTo(x(state[key]), h); g.stroke();
  for (const [share, color] of [[s.caught / Math.max(s.should_ask, 1), "#7ad67a"], [s.false_asks / Math.max(s.should_not_ask, 1), "#ff7a7a"]]) {
    g.fillStyle = color; g.beginPath(); g.arc(x(state[key]), y(share), 5 * devicePixelRatio, 0, 7); g.fill();
  }
  g.fillStyle = "#aab"; g.font = `${11 * devicePixelRatio}px sans-serif`;
  g.fillText("green: share of should-ask values caught; red: share of should-not-ask steps asked at", 6, 14 * devicePixelRatio);
}

function drawTrajectory(t, canvas) {
  const w = (canvas.width = canvas.clientWidth * devicePixelRatio), h = (canvas.height = canvas.clientHeight * devicePixelRatio);
  const g = canvas.getContext("2d");
  const n = Math.max(t.steps.length, 1), half = h / 2;
  const px = (i) => w * i / n;
  for (const [i, s] of t.steps.entries()) {
    if (s.decision_point) { g.fillStyle = "rgba(255,179,71,0.35)"; g.fillRect(px(i), 0, Math.max(w / n, 1), half); }
    if (s.unseen) { g.fillStyle = "rgba(111,168,255,0.35)"; g.fillRect(px(i), half, Math.max(w / n, 1), half); }
  }
  const panel = (key, field, top) => {
    const y = (v) => top + half - 4 - (half - 8) * (Math.log10(Math.max(v, 1e-30)) - range[key].lo) / (range[key].hi - range[key].lo);
    g.strokeStyle = "#ddd"; g.lineWidth = 1.5; g.beginPath();
    t.steps.forEach((s, i) => (i ? g.lineTo(px(i), y(s[field])) : g.moveTo(px(i), y(s[field]))));
    g.stroke();
    g.setLineDash([4, 3]); g.strokeStyle = "#fff"; g.beginPath(); g.moveTo(0, y(state[key])); g.lineTo(w, y(state[key])); g.stroke(); g.setLineDash([]);
    g.strokeStyle = "#ff5050";
    t.steps.forEach((s, i) => { if (above(s[field], state[key])) { g.beginPath(); g.moveTo(px(i), top); g.lineTo(px(i), top + 5); g.stroke(); } });
  };
  panel("omega", "task_uncertainty", 0);
  panel("gamma", "policy_uncertainty", half);
}

function render() {
  const values = labelled(data.trajectories, data.per_segment);
  for (const key of ["omega", "gamma"]) {
    const s = shares(values[key], state[key]);
    const el = document.getElementById(`${key}-shares`);
    el.textContent = describe(s, key === "omega" ? "should-ask steps" : (data.per_segment ? "unseen stretches" : "unseen steps"));
    Object.assign(el.dataset, { caught: s.caught, shouldAsk: s.should_ask, falseAsks: s.false_asks, shouldNotAsk: s.should_not_ask, value: f32(state[key]) });
    document.getElementById(`${key}-slider`).value = toPos(key, state[key]);
    const text = document.getElementById(`${key}-value`);
    if (document.activeElement !== text) text.value = state[key].toExponential(3);
    drawCurve(key, values[key]);
  }
  const r = gateOnHeldOut();
  document.getElementById("gate").textContent = `The whole gate on the held-out episodes asks at ${r.askedAtDecisions}/${r.decisions} decision-point steps (${pct(r.askedAtDecisions, r.decisions).toFixed(0)} %) and at ${r.askedElsewhere}/${r.elsewhere} other steps (${pct(r.askedElsewhere, r.elsewhere).toFixed(1)} %).`;
  document.querySelectorAll(".trajectory canvas").forEach((c, i) => drawTrajectory(data.trajectories[i], c));
}

function showHistory(history) {
  document.getElementById("history-folder").textContent = history.files.length
    ? `Every file a save, a restore or a calibration replaced, oldest first, in ${history.folder}:`
    : `No file replaced yet; each one will be kept in ${history.folder}.`;
  const list = document.getElementById("history-list");
  list.innerHTML = "";
  for (const f of history.files) {
    const item = document.createElement("li");
    const value = (v, source) => (v === null ? "unreadable" : `${v.toExponential(3)} (${source})`);
    item.textContent = `${f.name}: omega ${value(f.omega, f.omega_source)}, gamma ${value(f.gamma, f.gamma_source)}`;
    list.appendChild(item);
  }
}

async function post(path, body) {
  for (const id of ["save", "restore"]) document.getElementById(id).disabled = true;
  const answer = await fetch(path, { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) }).then((r) => r.json());
  const saved = document.getElementById("saved");
  saved.hidden = false;
  if (answer.error) {
    saved.className = "bad"; saved.textContent = `Not saved: ${answer.error}`;
  } else {
    saved.className = "good";
    const over = answer.overridden_by_config.length ? ` The config sets ${answer.overridden_by_config.join(" and ")}, which win over the file.` : "";
    const before = answer.backup ? `the file before: ${answer.backup}` : "the file already held these";
    const stays = answer.source === "by hand" ? " They stay in effect through later calibrations, which print their own values beside them; Restore calibrated goes back." : "";
    saved.textContent = `${answer.source === "by hand" ? "Saved" : "Calibrated values restored"} to ${answer.written} (${before}). omega ${answer.omega.value.toExponential(3)}: ${describe(answer.omega, "should-ask steps")}; gamma ${answer.gamma.value.toExponential(3)}: ${describe(answer.gamma, "should-ask values")}.${over}${stays}`;
    saved.dataset.answer = JSON.stringify(answer);
    if (answer.source === "calibrated") { state.omega = answer.omega.value; state.gamma = answer.gamma.value; render(); }
    showHistory(answer.history);
  }
  for (const id of ["save", "restore"]) document.getElementById(id).disabled = false;
}

const save = () => post("thresholds", { omega: f32(state.omega), gamma: f32(state.gamma) });
const restore = () => post("restore", {});

async function start() {
  data = await fetch("tune.json").then((r) => r.json());
  state.omega = data.omega; state.gamma = data.gamma;
  document.getElementById("what").textContent = `${data.experiment}, ${data.method}: ${data.trajectories.length} calibration trajectories; now omega ${data.omega_source}, gamma ${data.gamma_source}; calibrated omega ${data.calibrated_omega.toExponential(3)}, gamma ${data.calibrated_gamma.toExponential(3)} (${data.rule} rule)`;
  document.getElementById("file").textContent = data.file;
  const values = labelled(data.trajectories, data.per_segment);
  setRange("omega", values.omega); setRange("gamma", values.gamma);
  const list = document.getElementById("trajectories");
  for (const t of data.trajectories) {
    const box = document.createElement("div");
    box.className = "trajectory";
    box.innerHTML = `<div>${t.name} <span style="color:#aab">(${t.kind.replace("_", "-")}${t.kind === "rollout" ? (t.success ? ", achieved" : ", failed") : ""})</span></div><canvas></canvas>`;
    list.appendChild(box);
  }
  for (const key of ["omega", "gamma"]) {
    document.getElementById(`${key}-slider`).addEventListener("input", (e) => { state[key] = toValue(key, +e.target.value); render(); });
    document.getElementById(`${key}-value`).addEventListener("change", (e) => {
      const v = Number(e.target.value);
      if (v > 0 && isFinite(v)) { state[key] = v; document.getElementById("notices").textContent = ""; render(); }
      else document.getElementById("notices").textContent = `${key} must be a positive number, not "${e.target.value}"`;
    });
  }
  document.getElementById("save").addEventListener("click", save);
  document.getElementById("restore").addEventListener("click", restore);
  for (const id of ["save", "restore"]) document.getElementById(id).disabled = false;
  showHistory(data.history);
  window.addEventListener("resize", render);
  render();
  document.body.dataset.ready = "true";
}

start().catch((e) => { document.getElementById("notices").textContent = `Could not load the calibration signals: ${e}`; });
