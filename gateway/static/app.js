// hil-gateway dashboard: plain JS, no build step. Talks to the REST API and /ws/telemetry.
// The token lives in sessionStorage only (gone when the tab closes) and is sent as a bearer
// header, or as the first WebSocket message: never in a URL.
"use strict";

const $ = (id) => document.getElementById(id);
const STORE_TOKEN = "hilgw.token";
const STORE_NAME = "hilgw.operator";
const MAX_POINTS = 4000;

const state = {
  token: sessionStorage.getItem(STORE_TOKEN) || "",
  name: sessionStorage.getItem(STORE_NAME) || "",
  scenarios: [],
  samples: [],
  ws: null,
  wsRetry: null,
  lastEvent: -1,
};

function el(tag, text, cls) {
  const e = document.createElement(tag);
  if (text !== undefined && text !== null) e.textContent = String(text);
  if (cls) e.className = cls;
  return e;
}

function logError(text) {
  const li = el("li", `${new Date().toLocaleTimeString()}  ${text}`, "error");
  const list = $("errors");
  list.prepend(li);
  while (list.children.length > 50) list.lastChild.remove();
}

function headers(json) {
  const h = {};
  if (json) h["Content-Type"] = "application/json";
  if (state.token) h["Authorization"] = `Bearer ${state.token}`;
  if (state.name) h["X-Operator"] = state.name;
  return h;
}

async function api(method, path, body) {
  const opts = { method, headers: headers(body !== undefined) };
  if (body !== undefined) opts.body = JSON.stringify(body);
  let resp;
  try {
    resp = await fetch(path, opts);
  } catch (err) {
    logError(`${method} ${path}: gateway unreachable (${err})`);
    throw err;
  }
  let data = null;
  try { data = await resp.json(); } catch (_e) { data = null; }
  if (!resp.ok) {
    const detail = (data && data.detail) || resp.statusText;
    const reasons = (data && data.reasons) || [];
    logError(`${method} ${path}: ${resp.status} ${detail}`);
    for (const r of reasons) logError(`  unmet: ${r}`);
    const e = new Error(detail);
    e.status = resp.status;
    e.reasons = reasons;
    throw e;
  }
  return data;
}

// --- status -------------------------------------------------------------------------------

function fillRows(tbody, rows) {
  tbody.replaceChildren();
  for (const cells of rows) {
    const tr = el("tr");
    for (const [text, cls] of cells) tr.append(el("td", text, cls));
    tbody.append(tr);
  }
}

function renderStatus(st) {
  $("cell").textContent = `cell ${st.cell}`;
  $("phase").textContent = st.phase;
  const armed = $("armed");
  armed.textContent = st.armed ? "ARMED" : "disarmed";
  armed.classList.toggle("on", st.armed);
  const ready = $("ready");
  ready.textContent = st.ready ? "ready to arm" : "not ready";
  ready.classList.toggle("good", st.ready);
  const unmet = $("unmet");
  unmet.replaceChildren(...st.unmet.map((r) => el("li", r)));
  fillRows($("devices"), st.devices.map((d) => [
    [d.device + (d.required ? "" : " (optional)")],
    [d.state, `st-${d.state}`],
    [d.detail],
    [d.age_s === null ? "—" : `${d.age_s.toFixed(1)} s`],
  ]));
  fillRows($("processes"), st.processes.map((p) => [
    [p.name + (p.required ? "" : " (optional)")],
    [p.alive === null ? "never" : (p.alive ? "yes" : "LOST"), p.alive ? "st-OK" : "st-FAULT"],
    [p.running === null ? "—" : (p.running ? "yes" : `exited ${p.exit_code ?? ""}`)],
    [p.pid ?? "—"],
  ]));
  const lp = st.loop;
  $("loop").textContent = lp
    ? `scenario ${lp.scenario || "—"}  t ${lp.t_s.toFixed(2)} s  ${lp.fresh ? "" : "(STALE) "}\n` +
      `rate ${lp.rate_hz.toFixed(0)} Hz  cycles ${lp.cycles}  missed ${lp.missed_deadlines}\n` +
      `lateness p99 ${lp.lateness_us_p99.toFixed(0)} µs  compute p99 ${lp.compute_us_p99.toFixed(0)} µs\n` +
      `robot ${lp.robot_verdict}  stewart ${lp.stewart_verdict}` +
      (lp.scenario_check ? `\ncheck: ${lp.scenario_check}` : "") +
      (lp.last_refusal ? `\nrefused: ${lp.last_refusal}` : "") +
      (lp.detail ? `\n${lp.detail}` : "")
    : "no status from the loop";
  const sel = st.selection;
  $("selection").textContent = sel
    ? `selected ${sel.name} by ${sel.by} — ${sel.acknowledged ? "acknowledged by the loop" : "waiting for the loop"}`
    : "";
  const ab = $("abort-state");
  ab.classList.toggle("hidden", !st.abort.latched);
  ab.textContent = st.abort.latched
    ? `ABORT latched by ${st.abort.by}: ${st.abort.reason} (${st.abort.count}×) — reset to clear`
    : "";
  const notices = $("notices");
  notices.replaceChildren(...st.notices.slice().reverse().map((n) =>
    el("li", `${new Date(n.at_unix * 1000).toLocaleTimeString()}  ${n.text}`, n.level)));
}

async function pollStatus() {
  try {
    renderStatus(await api("GET", "/api/status"));
  } catch (_e) { /* logged */ }
  try {
    const events = await api("GET", `/api/events?since=${state.lastEvent}`);
    const list = $("events");
    for (const e of events) {
      state.lastEvent = Math.max(state.lastEvent, e.seq);
      list.prepend(el("li", `t=${e.t_s.toFixed(2)} s  ${e.from_phase} → ${e.to_phase}  ${e.reason}`));
    }
    while (list.children.length > 200) list.lastChild.remove();
  } catch (_e) { /* logged */ }
}

async function loadScenarios() {
  try {
    state.scenarios = await api("GET", "/api/scenarios");
  } catch (_e) { return; }
  const select = $("scenario-select");
  select.replaceChildren(...state.scenarios.map((s) => {
    const o = el("option", s.name);
    o.value = s.name;
    return o;
  }));
  showDescription();
}

function showDescription() {
  const s = state.scenarios.find((x) => x.name === $("scenario-select").value);
  $("scenario-desc").textContent = s ? s.description : "";
}

// --- commands -----------------------------------------------------------------------------

function needToken() {
  if (!state.token) {
    logError("enter the operator token first");
    return true;
  }
  return false;
}

async function selectScenario() {
  if (needToken()) return;
  let overrides;
  try {
    overrides = JSON.parse($("overrides").value || "{}");
  } catch (err) {
    logError(`overrides are not valid JSON: ${err.message}`);
    return;
  }
  try {
    await api("POST", "/api/scenario", { name: $("scenario-select").value, overrides });
  } catch (_e) { /* logged */ }
  pollStatus();
}

async function command(path) {
  if (needToken()) return;
  try { await api("POST", path); } catch (_e) { /* logged, with each unmet precondition */ }
  pollStatus();
}

async function abort() {
  // Always enabled; with no token the gateway answers 401 and the error says so.
  try {
    await api("POST", "/api/abort", { reason: "dashboard abort" });
  } catch (_e) { /* logged */ }
  pollStatus();
}

// --- telemetry ----------------------------------------------------------------------------

function connectTelemetry() {
  if (state.ws) { state.ws.onclose = null; state.ws.close(); state.ws = null; }
  clearTimeout(state.wsRetry);
  if (!state.token) { $("telemetry-state").textContent = "telemetry: needs a token"; return; }
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const ws = new WebSocket(`${proto}//${location.host}/ws/telemetry`);
  state.ws = ws;
  ws.onopen = () => ws.send(JSON.stringify({ token: state.token }));
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    if (msg.type === "hello") {
      $("telemetry-state").textContent = `telemetry: live (${msg.role} token)`;
      $("auth-state").textContent = `token accepted (${msg.role})`;
    } else if (msg.type === "telemetry") {
      for (const s of msg.samples) state.samples.push(s);
      if (state.samples.length > MAX_POINTS) state.samples.splice(0, state.samples.length - MAX_POINTS);
      draw();
    } else if (msg.type === "error") {
      logError(`telemetry: ${msg.detail}`);
    }
  };
  ws.onclose = (ev) => {
    state.ws = null;
    if (ev.code === 4401) {
      $("telemetry-state").textContent = "telemetry: token refused";
      $("auth-state").textContent = "token refused";
      return;
    }
    $("telemetry-state").textContent = "telemetry: reconnecting";
    state.wsRetry = setTimeout(connectTelemetry, 2000);
  };
}

function bounds(values, pad) {
  let lo = Infinity, hi = -Infinity;
  for (const v of values) { if (v !== null && isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); } }
  if (!isFinite(lo)) { lo = 0; hi = 1; }
  if (hi - lo < 1e-6) { lo -= 0.5; hi += 0.5; }
  const m = (hi - lo) * pad;
  return [lo - m, hi + m];
}

function axes(ctx, w, h, xr, yr, xl, yl) {
  ctx.strokeStyle = "#333b46";
  ctx.fillStyle = "#8a94a3";
  ctx.font = "11px sans-serif";
  ctx.strokeRect(40, 10, w - 50, h - 40);
  ctx.fillText(`${xl} ${xr[0].toFixed(1)} … ${xr[1].toFixed(1)}`, 44, h - 12);
  ctx.save();
  ctx.translate(12, h - 34);
  ctx.rotate(-Math.PI / 2);
  ctx.fillText(`${yl} ${yr[0].toFixed(1)} … ${yr[1].toFixed(1)}`, 0, 0);
  ctx.restore();
}

function path(ctx, pts, colour, map) {
  ctx.strokeStyle = colour;
  ctx.lineWidth = 2;
  ctx.beginPath();
  let first = true;
  for (const p of pts) {
    const [x, y] = map(p);
    if (first) { ctx.moveTo(x, y); first = false; } else { ctx.lineTo(x, y); }
  }
  ctx.stroke();
}

function draw() {
  const s = state.samples;
  const last = s[s.length - 1];
  if (last) {
    const [x, y, z] = last.p_WB_m, [dx, dy, dz] = last.p_WD_m;
    const dist = Math.hypot(x - dx, y - dy, z - dz);
    $("telemetry-readout").textContent =
      `t ${last.t_s.toFixed(2)} s  ${last.phase}  vehicle (${x.toFixed(2)}, ${y.toFixed(2)}, ${z.toFixed(2)}) m  ` +
      `deck (${dx.toFixed(2)}, ${dy.toFixed(2)}, ${dz.toFixed(2)}) m  distance ${dist.toFixed(2)} m  ` +
      `lateness ${last.lateness_us.toFixed(0)} µs`;
  }
  // Top view: equal scales on x and y.
  const top = $("top-view"), ctx = top.getContext("2d");
  const W = top.width, H = top.height;
  ctx.clearRect(0, 0, W, H);
  let xr = bounds(s.flatMap((p) => [p.p_WB_m[0], p.p_WD_m[0]]), 0.08);
  let yr = bounds(s.flatMap((p) => [p.p_WB_m[1], p.p_WD_m[1]]), 0.08);
  const pw = W - 50, ph = H - 40;
  const scale = Math.min(pw / (xr[1] - xr[0]), ph / (yr[1] - yr[0]));
  const cx = (xr[0] + xr[1]) / 2, cy = (yr[0] + yr[1]) / 2;
  xr = [cx - pw / scale / 2, cx + pw / scale / 2];
  yr = [cy - ph / scale / 2, cy + ph / scale / 2];
  axes(ctx, W, H, xr, yr, "x [m]", "y [m]");
  const mapTop = (v) => [40 + (v[0] - xr[0]) * scale, 10 + ph - (v[1] - yr[0]) * scale];
  if (s.length) {
    path(ctx, s.map((p) => p.p_WD_m), "#2ecc71", mapTop);
    path(ctx, s.map((p) => p.p_WB_m), "#3498db", mapTop);
    const [vx, vy] = mapTop(last.p_WB_m);
    ctx.fillStyle = "#3498db"; ctx.beginPath(); ctx.arc(vx, vy, 5, 0, 2 * Math.PI); ctx.fill();
    const [qx, qy] = mapTop(last.p_WD_m);
    ctx.fillStyle = "#2ecc71"; ctx.fillRect(qx - 6, qy - 6, 12, 12);
  }
  // Height vs time.
  const hv = $("height-view"), hc = hv.getContext("2d");
  hc.clearRect(0, 0, hv.width, hv.height);
  const tr = bounds(s.map((p) => p.t_s), 0.02);
  const zr = bounds(s.flatMap((p) => [p.p_WB_m[2], p.p_WD_m[2]]), 0.1);
  axes(hc, hv.width, hv.height, tr, zr, "t [s]", "z [m]");
  const hw = hv.width - 50, hh = hv.height - 40;
  const mapH = (v) => [40 + (v[0] - tr[0]) / (tr[1] - tr[0]) * hw, 10 + hh - (v[1] - zr[0]) / (zr[1] - zr[0]) * hh];
  if (s.length) {
    path(hc, s.map((p) => [p.t_s, p.p_WD_m[2]]), "#2ecc71", mapH);
    path(hc, s.map((p) => [p.t_s, p.p_WB_m[2]]), "#3498db", mapH);
  }
}

// --- start --------------------------------------------------------------------------------

function useToken() {
  state.token = $("token").value.trim();
  state.name = $("operator").value.trim();
  sessionStorage.setItem(STORE_TOKEN, state.token);
  sessionStorage.setItem(STORE_NAME, state.name);
  $("token").value = "";
  $("auth-state").textContent = state.token ? "token set" : "no token";
  connectTelemetry();
}

document.addEventListener("DOMContentLoaded", () => {
  $("operator").value = state.name;
  $("auth-state").textContent = state.token ? "token set" : "no token";
  $("save-token").addEventListener("click", useToken);
  $("token").addEventListener("keydown", (e) => { if (e.key === "Enter") useToken(); });
  $("select-btn").addEventListener("click", selectScenario);
  $("arm-btn").addEventListener("click", () => command("/api/arm"));
  $("reset-btn").addEventListener("click", () => command("/api/reset"));
  $("abort-btn").addEventListener("click", abort);
  $("scenario-select").addEventListener("change", showDescription);
  loadScenarios();
  pollStatus();
  setInterval(pollStatus, 1000);
  connectTelemetry();
  draw();
});
