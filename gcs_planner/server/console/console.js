/* gcs-planner console: plain JS + SVG, served by the planner service (no build step, no network but the service).
 *
 * Routes (location.hash): #/plans/<id> shows a plan; #/runs/<id> shows a run (and its plan) with its live stream.
 * The map is the plan's local frame seen from above (x east, y north, metres): buildings, the operating area (the
 * fence), no-fly zones, pads, each drone's path; the time slider replays the plan (its modelled flight when it
 * has one), and during a run the vehicles' reported positions move over it.
 */
"use strict";

const SVG_NS = "http://www.w3.org/2000/svg";
const PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2",
  "#7f7f7f", "#bcbd22"];

const state = {
  plans: [],
  planId: null,
  info: null,
  traj: null,
  tracks: {},      // drone id -> {t: [...], p: [[x, y, z], ...]}
  duration: 0,
  unit: 1,         // metres per "screen unit" for labels and markers
  runId: null,
  source: null,    // EventSource of the selected run
  trails: {},      // vehicle id -> [[x, y, z], ...]
  playing: false,
  lastFrame: 0,
};

const $ = (id) => document.getElementById(id);

function colour(k) {
  return k < PALETTE.length ? PALETTE[k] : `hsl(${(k * 47) % 360}, 65%, 45%)`;
}

function el(tag, attrs = {}, children = []) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "text") node.textContent = v;
    else if (k === "className") node.className = v;
    else node.setAttribute(k, v);
  }
  for (const c of children) node.append(c);
  return node;
}

function svg(tag, attrs = {}) {
  const node = document.createElementNS(SVG_NS, tag);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, String(v));
  return node;
}

function clear(node) {
  while (node.firstChild) node.removeChild(node.firstChild);
}

function fmt(v, digits = 1) {
  return v === null || v === undefined || Number.isNaN(v) ? "-" : Number(v).toFixed(digits);
}

function say(text, isError = false) {
  const s = $("status");
  s.textContent = text;
  s.className = isError ? "error" : "";
}

async function api(path, options = {}) {
  const resp = await fetch(path, { credentials: "same-origin", ...options });
  const type = resp.headers.get("content-type") || "";
  const body = type.includes("json") ? await resp.json() : await resp.text();
  if (!resp.ok) {
    const message = body && body.message ? body.message : `${resp.status} ${resp.statusText}`;
    const err = new Error(message);
    err.status = resp.status;
    throw err;
  }
  return body;
}

/* ---- plan list and selection ---------------------------------------------------------------------------- */

async function loadPlans() {
  const data = await api("/api/plans");
  state.plans = data.plans;
  const list = $("plan-list");
  clear(list);
  for (const p of data.plans) {
    const li = el("li", { "data-id": p.id }, [
      el("span", { text: `${p.scenario} (${p.drones} drones)` }),
      el("span", { className: "sub", text: `${p.verified ? "verified" : "NOT verified"} · ${p.method} · ` +
        `${p.firmware} · ${p.created_utc || ""}` }),
    ]);
    if (p.id === state.planId) li.className = "selected";
    li.addEventListener("click", () => { location.hash = `#/plans/${p.id}`; });
    list.append(li);
  }
}

async function loadRuns() {
  const data = await api("/api/runs");
  const list = $("run-list");
  clear(list);
  for (const r of data.runs.slice(0, 30)) {
    const plan = state.plans.find((p) => p.id === r.plan_id);
    const li = el("li", { "data-id": r.id }, [
      el("span", { text: `${r.kind} ${plan ? plan.scenario : r.plan_id.slice(0, 8)}: ${r.status}` }),
      el("span", { className: "sub", text: new Date((r.created_s || 0) * 1000).toLocaleString() }),
    ]);
    if (r.id === state.runId) li.className = "selected";
    li.addEventListener("click", () => { location.hash = `#/runs/${r.id}`; });
    list.append(li);
  }
}

async function loadExamples() {
  const data = await api("/api/examples");
  const sel = $("example");
  clear(sel);
  for (const name of data.examples) sel.append(el("option", { value: name, text: name }));
  $("load-example").disabled = data.examples.length === 0;
}

async function showPlan(planId) {
  if (state.planId === planId && state.traj) return;
  say(`loading plan ${planId} ...`);
  let info = await api(`/api/plans/${planId}`);
  while (info.status !== "ready") {
    if (info.status === "failed") throw new Error(info.message || "planning failed");
    say(`planning ${info.scenario} ... ${fmt(info.elapsed_s)} s`);
    await new Promise((r) => setTimeout(r, 400));
    info = await api(`/api/plans/${planId}`);
  }
  if (!state.plans.some((p) => p.id === planId)) await loadPlans();  // planned since the list was read
  const traj = await api(`/api/plans/${planId}/files/trajectories.json`);
  state.planId = planId;
  state.info = info;
  state.traj = traj;
  renderPlan();
  renderVerdict();
  for (const li of $("plan-list").children) li.className = li.dataset.id === planId ? "selected" : "";
  say(`plan ${info.scenario} (${planId})`);
}

/* ---- the map ---------------------------------------------------------------------------------------------- */

function tracksOf(traj) {
  const out = {};
  if (traj.flight && traj.flight.drones) {
    for (const d of traj.flight.drones) out[d.id] = { t: d.track_times_s, p: d.track_m };
  } else {
    for (const d of traj.drones) out[d.id] = { t: d.times_s, p: d.waypoints_m };
  }
  return out;
}

function at(track, t) {
  const ts = track.t;
  const n = ts.length;
  if (t <= ts[0]) return track.p[0];
  if (t >= ts[n - 1]) return track.p[n - 1];
  let lo = 0;
  let hi = n - 1;
  while (hi - lo > 1) {
    const mid = (lo + hi) >> 1;
    if (ts[mid] <= t) lo = mid; else hi = mid;
  }
  const span = ts[hi] - ts[lo];
  const u = span > 0 ? (t - ts[lo]) / span : 0;
  const a = track.p[lo];
  const b = track.p[hi];
  return [a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1]), a[2] + u * (b[2] - a[2])];
}

function bounds(traj) {
  let [x0, y0] = traj.area[0];
  let [x1, y1] = traj.area[1];
  for (const d of traj.drones) {
    x0 = Math.min(x0, d.pad_m[0]); y0 = Math.min(y0, d.pad_m[1]);
    x1 = Math.max(x1, d.pad_m[0]); y1 = Math.max(y1, d.pad_m[1]);
  }
  return [x0, y0, x1, y1];
}

function pointsAttr(pts) {
  return pts.map((p) => `${p[0].toFixed(2)},${(-p[1]).toFixed(2)}`).join(" ");
}

function renderPlan() {
  const traj = state.traj;
  const [x0, y0, x1, y1] = bounds(traj);
  const size = Math.max(x1 - x0, y1 - y0);
  const pad = size * 0.04;
  state.unit = size / 120;
  $("map").setAttribute("viewBox", `${x0 - pad} ${-(y1 + pad)} ${x1 - x0 + 2 * pad} ${y1 - y0 + 2 * pad}`);
  drawBuildings(traj);
  drawFenceAndZones(traj);
  state.tracks = tracksOf(traj);
  drawPaths(traj);
  drawPads(traj);
  clear($("layer-trails"));
  clear($("layer-live"));
  state.duration = Math.max(0, ...Object.values(state.tracks).map((tr) => tr.t[tr.t.length - 1]));
  const slider = $("time");
  slider.max = state.duration.toFixed(1);
  slider.value = "0";
  setTime(0);
}

function drawBuildings(traj) {
  const layer = $("layer-buildings");
  clear(layer);
  const hmax = Math.max(1, traj.limits.altitude_max_m);
  const shade = (h) => {
    const v = Math.round(215 - 150 * Math.min(1, h / hmax));
    return `rgb(${v},${v},${v + 6})`;
  };
  if (traj.footprints && traj.footprints.length) {
    for (const f of traj.footprints) {
      let d = `M${pointsAttr(f.exterior_m).replace(/ /g, " L")} Z`;
      for (const hole of f.holes_m || []) d += ` M${pointsAttr(hole).replace(/ /g, " L")} Z`;
      layer.append(svg("path", { d, class: "building", fill: shade(f.height_m), "fill-rule": "evenodd" }));
    }
    return;
  }
  const c = traj.city.cell_m;
  const h = traj.city.heights_m;
  for (let i = 0; i < h.length; i++) {
    let j = 0;
    while (j < h[i].length) {
      const v = h[i][j];
      if (v <= 0) { j++; continue; }
      let k = j;
      while (k + 1 < h[i].length && h[i][k + 1] === v) k++;
      layer.append(svg("rect", { x: i * c, y: -(k + 1) * c, width: c, height: (k - j + 1) * c, class: "building",
        fill: shade(v), "data-height": v }));
      j = k + 1;
    }
  }
}

function drawFenceAndZones(traj) {
  const fence = $("layer-fence");
  const zones = $("layer-zones");
  clear(fence);
  clear(zones);
  const [[ax0, ay0], [ax1, ay1]] = traj.area;
  fence.append(svg("rect", { x: ax0, y: -ay1, width: ax1 - ax0, height: ay1 - ay0, class: "fence",
    "stroke-width": 2, "vector-effect": "non-scaling-stroke" }));
  for (const z of traj.no_fly_zones) {
    zones.append(svg("polygon", { points: pointsAttr(z), class: "zone", "stroke-width": 1.5,
      "vector-effect": "non-scaling-stroke" }));
  }
}

function drawPaths(traj) {
  const layer = $("layer-paths");
  const drones = $("layer-drones");
  const legend = $("legend");
  clear(layer);
  clear(drones);
  clear(legend);
  traj.drones.forEach((d, k) => {
    const col = colour(k);
    const tr = state.tracks[d.id];
    layer.append(svg("polyline", { points: pointsAttr(tr.p), class: "drone-path", id: `path-${d.id}`, stroke: col,
      "stroke-width": 2, "vector-effect": "non-scaling-stroke" }));
    const g = svg("g", { class: "drone", id: `drone-${d.id}`, "data-drone": d.id });
    g.append(svg("circle", { r: state.unit * 1.3, fill: col, "stroke-width": 1.5,
      "vector-effect": "non-scaling-stroke" }));
    const label = svg("text", { class: "drone-label", x: state.unit * 1.8, y: -state.unit * 1.2,
      "font-size": state.unit * 3, "stroke-width": state.unit * 0.6 });
    label.textContent = String(d.id);
    g.append(label);
    drones.append(g);
    const sw = el("span", { className: "swatch" });
    sw.style.background = col;
    legend.append(el("span", {}, [sw, `drone ${d.id}`]));
  });
  legend.append(el("span", { text: "· dashed orange: fence (operating area) · red: no-fly zones · " +
    "squares: pads · diamonds: live vehicles" }));
}

function drawPads(traj) {
  const layer = $("layer-pads");
  clear(layer);
  const s = state.unit * 2.2;
  for (const d of traj.drones) {
    const [x, y] = d.pad_m;
    layer.append(svg("rect", { x: x - s / 2, y: -y - s / 2, width: s, height: s, class: "pad", "stroke-width": 1,
      "vector-effect": "non-scaling-stroke" }));
    const t = svg("text", { class: "pad-label", x: x + s, y: -y + s, "font-size": state.unit * 2.4,
      "stroke-width": state.unit * 0.5 });
    t.textContent = `pad ${d.id}`;
    layer.append(t);
  }
}

function setTime(t) {
  const label = $("time-label");
  label.textContent = `t = ${fmt(t)} s of ${fmt(state.duration)} s`;
  for (const [id, tr] of Object.entries(state.tracks)) {
    const g = document.getElementById(`drone-${id}`);
    if (!g) continue;
    const p = at(tr, t);
    g.setAttribute("transform", `translate(${p[0].toFixed(2)},${(-p[1]).toFixed(2)})`);
    g.setAttribute("data-alt", p[2].toFixed(1));
  }
}

function onSlider() {
  setTime(Number($("time").value));
}

function frame(ts) {
  if (!state.playing) return;
  const dt = state.lastFrame ? (ts - state.lastFrame) / 1000 : 0;
  state.lastFrame = ts;
  const slider = $("time");
  let t = Number(slider.value) + dt * Math.max(10, state.duration / 20);
  if (t >= state.duration) { t = state.duration; togglePlay(false); }
  slider.value = String(t);
  setTime(t);
  if (state.playing) requestAnimationFrame(frame);
}

function togglePlay(on) {
  state.playing = on === undefined ? !state.playing : on;
  $("play").textContent = state.playing ? "\u23f8" : "\u25b6";
  if (state.playing) {
    if (Number($("time").value) >= state.duration) $("time").value = "0";
    state.lastFrame = 0;
    requestAnimationFrame(frame);
  }
}

/* ---- verdict, figures, files, actions ---------------------------------------------------------------------- */

function renderVerdict() {
  const info = state.info;
  $("plan-title").textContent = `${info.scenario} · ${info.drones} drones · ${info.method} / ${info.firmware}`;
  const v = $("verdict");
  const flightOk = info.flight_verified !== false;
  if (info.verified && flightOk) {
    v.textContent = "Verified: the independent verifier passed the trajectories" +
      (info.flight ? " and the modelled flight" : "") + ".";
    v.className = "verdict ok";
  } else {
    v.textContent = info.verified ? "NOT flyable: the modelled flight breaks the rules." :
      "NOT verified: this plan is never uploaded or flown.";
    v.className = "verdict bad";
  }
  const m = info.metrics || {};
  const lim = state.traj.limits;
  const rows = [
    ["path length", `${fmt(m.path_length_m)} m`],
    ["coverage of the streets", `${fmt(100 * (m.coverage_fraction || 0))} %`],
    ["min clearance to buildings", `${fmt(m.min_clearance_m, 2)} m (limit ${fmt(lim.clearance_m)} m)`],
    ["min separation", `${fmt(m.min_separation_m, 2)} m (limit ${fmt(lim.separation_m)} m)`],
    ["altitude band", `${fmt(lim.altitude_min_m)}-${fmt(lim.altitude_max_m)} m`],
    ["smoothness", fmt(m.smoothness)],
    ["planning", `${fmt(m.solve_time_s, 3)} s, ${m.iterations} iteration(s)`],
  ];
  if (info.flight) {
    const f = info.flight;
    rows.push(["modelled flight", `${f.model}: ${f.verified ? "verified" : "NOT verified"}`]);
    rows.push(["modelled flight time", `${fmt(f.duration_s)} s`]);
    rows.push(["modelled min separation", `${fmt(f.min_separation_m, 2)} m`]);
    rows.push(["modelled min clearance", `${fmt(f.min_clearance_m, 2)} m`]);
    rows.push(["start tolerance", `${fmt(f.start_tolerance_s, 2)} s`]);
  }
  const table = $("figures");
  clear(table);
  for (const [k, val] of rows) table.append(el("tr", {}, [el("td", { text: k }), el("td", { text: val })]));
  const problems = $("violations");
  clear(problems);
  for (const x of (info.verify && info.verify.violations) || []) {
    problems.append(el("li", { text: `drone ${x.drone_id} ${x.kind}: ${x.detail}` }));
  }
  for (const x of (info.flight && info.flight.violations) || []) problems.append(el("li", { text: x }));
  if (info.export_error) problems.append(el("li", { text: `mission export: ${info.export_error}` }));
  const files = $("files");
  clear(files);
  for (const name of info.files) {
    files.append(el("a", { href: `/api/plans/${info.id}/files/${name}`, target: "_blank", text: name }));
  }
  $("plan-png").src = `/api/plans/${info.id}/files/plan.png`;
  $("plan-png-link").href = `/api/plans/${info.id}/files/plan.png`;
  const flyable = Boolean(info.flyable);
  $("fly").disabled = !flyable;
  $("upload").disabled = !flyable;
  $("verify").disabled = false;
  $("check").disabled = !info.files.includes("fleet.json");
  $("check-result").textContent = "";
  const rowsDiv = $("upload-rows");
  clear(rowsDiv);
  for (const vid of info.vehicles) {
    rowsDiv.append(el("div", { className: "row" }, [
      el("label", { text: `vehicle ${vid} ` }, [el("input", { type: "text", "data-vehicle": vid, size: "26",
        placeholder: "udpout:HOST:PORT (empty: skip)" })]),
    ]));
  }
}

async function verifyAgain() {
  const out = $("check-result");
  out.textContent = "verifying ...";
  const r = await api(`/api/plans/${state.planId}/verify`);
  const t = r.trajectories;
  let text = `verified again from the files: ${r.ok ? "OK" : "FAILED"} (trajectories ${t.ok ? "ok" : "FAILED"}, ` +
    `min clearance ${fmt(t.min_clearance_m, 2)} m, min separation ${fmt(t.min_separation_m, 2)} m`;
  if (r.flight) text += `; modelled flight ${r.flight.ok ? "ok" : "FAILED"}`;
  out.textContent = `${text}; ${fmt(r.verify_s * 1000, 0)} ms)`;
}

async function checkMissions() {
  const out = $("check-result");
  out.textContent = "checking ...";
  const r = await api(`/api/plans/${state.planId}/check`);
  const lines = r.problems.map((p) => p.text || JSON.stringify(p));
  out.textContent = r.ok ? `missions: every vehicle passes the pre-upload checks (${r.vehicles.length} vehicles)` :
    `missions: ${lines.length} problem(s): ${lines.slice(0, 5).join("; ")}`;
}

async function submitPlan() {
  const err = $("plan-error");
  err.textContent = "";
  const body = $("scenario").value;
  const q = `method=${encodeURIComponent($("method").value)}&firmware=${encodeURIComponent($("firmware").value)}`;
  say("planning ...");
  try {
    const r = await api(`/api/plans?${q}`, { method: "POST", headers: { "Content-Type": "application/toml" }, body });
    await loadPlans();
    location.hash = `#/plans/${r.id}`;
  } catch (e) {
    err.textContent = e.message;
    say("the scenario was refused", true);
  }
}

async function loadExample() {
  const name = $("example").value;
  if (!name) return;
  const resp = await fetch(`/api/examples/${encodeURIComponent(name)}`, { credentials: "same-origin" });
  $("scenario").value = await resp.text();
}

async function fly() {
  const speedup = Number($("speedup").value) || 20;
  const r = await api(`/api/plans/${state.planId}/fly`, { method: "POST", headers: { "Content-Type":
    "application/json" }, body: JSON.stringify({ speedup }) });
  state.runId = r.id;
  await loadRuns();
  location.hash = `#/runs/${r.id}`;
}

async function upload() {
  const vehicles = {};
  for (const input of $("upload-rows").querySelectorAll("input[data-vehicle]")) {
    if (input.value.trim()) vehicles[input.dataset.vehicle] = input.value.trim();
  }
  const r = await api(`/api/plans/${state.planId}/upload`, { method: "POST", headers: { "Content-Type":
    "application/json" }, body: JSON.stringify({ vehicles, fly: $("upload-fly").checked }) });
  state.runId = r.id;
  await loadRuns();
  location.hash = `#/runs/${r.id}`;
}

/* ---- runs: the live fleet -------------------------------------------------------------------------------- */

async function showRun(runId) {
  const rec = await api(`/api/runs/${runId}`);
  await showPlan(rec.plan_id);
  if (state.source) { state.source.close(); state.source = null; }
  state.runId = runId;
  state.trails = {};
  $("layer-drones").setAttribute("class", "ghost");
  clear($("layer-trails"));
  clear($("layer-live"));
  for (const [vid, trail] of Object.entries(rec.trails || {})) state.trails[vid] = trail.slice();
  renderRun(rec);
  for (const li of $("run-list").children) li.className = li.dataset.id === runId ? "selected" : "";
  if (rec.status === "done" || rec.status === "failed" || rec.status === "interrupted") return;
  const es = new EventSource(`/api/runs/${runId}/events`);
  state.source = es;
  es.addEventListener("state", (ev) => {
    if (state.runId === runId) renderRun(JSON.parse(ev.data));
  });
  es.addEventListener("done", (ev) => {
    es.close();
    if (state.source === es) state.source = null;
    if (state.runId === runId) renderRun(JSON.parse(ev.data));
    loadRuns().catch(() => {});
  });
  es.onerror = () => {
    if (es.readyState === EventSource.CLOSED) say("the run's stream closed", true);
  };
}

function renderRun(run) {
  const live = run.live || { vehicles: [], alarms: [], separation: {} };
  const status = $("run-status");
  status.textContent = `${run.kind || "run"} ${run.id}: ${run.status}, ${run.phase}` +
    (run.error ? ` - ${run.error}` : "");
  status.className = run.status === "failed" ? "error" : "";
  const sep = live.separation || {};
  const sp = $("separation");
  if (sep.required_m !== undefined) {
    sp.textContent = `separation now ${fmt(sep.now_m, 1)} m` +
      (sep.now_pair ? ` (vehicles ${sep.now_pair.join("-")})` : "") +
      `, closest seen ${fmt(sep.seen_m, 1)} m` + (sep.seen_pair ? ` (${sep.seen_pair.join("-")})` : "") +
      `, required ${fmt(sep.required_m, 1)} m`;
    sp.className = `separation ${sep.state || "ok"}`;
  }
  const body = $("vehicles").tBodies[0];
  clear(body);
  const elapsed = [];
  for (const v of live.vehicles) {
    const mission = v.mission ? `${v.mission.seq ?? "-"}/${v.mission.last ?? "-"}` : "-";
    const tr = el("tr", { id: `vehicle-row-${v.id}`, "data-phase": v.phase }, [
      el("td", { text: `${v.id}` }),
      el("td", { className: `phase-${v.phase}`, text: v.phase }),
      el("td", { text: mission }),
      el("td", { className: "num", text: fmt(v.alt_m) }),
      el("td", { className: "num", text: fmt(v.lateness_s) }),
      el("td", { className: "num", text: fmt(v.deviation_m) }),
      el("td", { text: v.fence || "-" }),
    ]);
    if (v.alarms && v.alarms.length) tr.className = "alarm";
    body.append(tr);
    if (v.elapsed_s !== null && v.elapsed_s !== undefined) elapsed.push(v.elapsed_s);
    if (v.local_m) drawLive(v);
  }
  const alarms = $("alarms");
  clear(alarms);
  for (const a of live.alarms || []) {
    alarms.append(el("li", { className: a.includes("near the limit") ? "warn" : "", text: a }));
  }
  if ($("follow").checked && elapsed.length) {
    elapsed.sort((a, b) => a - b);
    const t = Math.min(state.duration, Math.max(0, elapsed[elapsed.length >> 1]));
    $("time").value = String(t);
    setTime(t);
  }
  const res = $("run-result");
  if (run.result && run.result.fleet) {
    const f = run.result.fleet;
    const fig = f.figures || {};
    res.textContent = `${f.all_completed ? "every vehicle completed its flight" :
      (f.all_accepted ? "accepted, but not every vehicle completed" : "not every vehicle accepted")}` +
      (fig.min_separation_m !== undefined ? `; min separation from the positions ${fmt(fig.min_separation_m, 2)} m` :
        "") + (fig.common_lateness_s !== undefined && fig.common_lateness_s !== null ?
      `; common lateness ${fmt(fig.common_lateness_s, 2)} s, spread ${fmt(fig.max_spread_s, 2)} s` : "") +
      (f.note ? `; ${f.note}` : "");
    res.className = f.all_completed || (!run.result.fly && run.kind === "upload" && f.all_accepted) ? "" : "error";
  } else {
    res.textContent = "";
  }
}

function resetRunPanel() {
  $("layer-drones").setAttribute("class", "");
  clear($("layer-live"));
  clear($("layer-trails"));
  clear($("vehicles").tBodies[0]);
  clear($("alarms"));
  $("run-status").textContent = "No run selected.";
  $("run-status").className = "";
  $("separation").textContent = "";
  $("run-result").textContent = "";
}

function drawLive(v) {
  const layer = $("layer-live");
  const idx = state.traj ? state.traj.drones.findIndex((d) => d.id === v.id) : v.id;
  const col = colour(idx < 0 ? v.id : idx);
  let g = document.getElementById(`live-${v.id}`);
  if (!g) {
    g = svg("g", { class: "live-vehicle", id: `live-${v.id}` });
    const s = state.unit * 2;
    g.append(svg("path", { d: `M0,${-s} L${s},0 L0,${s} L${-s},0 Z`, fill: col, "stroke-width": 1.5,
      "vector-effect": "non-scaling-stroke" }));
    const t = svg("text", { class: "live-label", x: state.unit * 2.4, y: state.unit * 3, "font-size": state.unit * 2.8,
      "stroke-width": state.unit * 0.5 });
    g.append(t);
    g.append(svg("title"));
    layer.append(g);
  }
  const [x, y, z] = v.local_m;
  g.setAttribute("transform", `translate(${x.toFixed(2)},${(-y).toFixed(2)})`);
  g.setAttribute("data-phase", v.phase);
  g.setAttribute("class", `live-vehicle${v.alarms && v.alarms.length ? " alarm" : ""}`);
  g.querySelector("text").textContent = `${v.id}`;
  g.querySelector("title").textContent = `vehicle ${v.id}: ${v.phase}, ${z.toFixed(1)} m` +
    (v.alarms && v.alarms.length ? ` - ${v.alarms.join("; ")}` : "");
  const trail = state.trails[v.id] || (state.trails[v.id] = []);
  const last = trail[trail.length - 1];
  if (!last || Math.hypot(last[0] - x, last[1] - y, last[2] - z) > 0.5) trail.push([x, y, z]);
  let line = document.getElementById(`trail-${v.id}`);
  if (!line) {
    line = svg("polyline", { id: `trail-${v.id}`, class: "trail", stroke: col, "stroke-width": 7,
      "vector-effect": "non-scaling-stroke" });
    $("layer-trails").append(line);
  }
  line.setAttribute("points", pointsAttr(trail));
}

/* ---- routing and start ------------------------------------------------------------------------------------- */

async function route() {
  const m = location.hash.match(/^#\/(plans|runs)\/([0-9a-f]+)$/);
  try {
    if (!m) {
      if (!state.planId && state.plans.length) location.hash = `#/plans/${state.plans[0].id}`;
      return;
    }
    if (m[1] === "plans") {
      if (state.source) { state.source.close(); state.source = null; }
      state.runId = null;
      resetRunPanel();
      await showPlan(m[2]);
    } else {
      await showRun(m[2]);
    }
  } catch (e) {
    say(e.message, true);
  }
}

function guard(fn) {
  return () => { fn().catch((e) => say(e.message, true)); };
}

async function start() {
  $("time").addEventListener("input", onSlider);
  $("play").addEventListener("click", () => togglePlay());
  $("submit-plan").addEventListener("click", guard(submitPlan));
  $("load-example").addEventListener("click", guard(loadExample));
  $("verify").addEventListener("click", guard(verifyAgain));
  $("check").addEventListener("click", guard(checkMissions));
  $("fly").addEventListener("click", guard(fly));
  $("upload").addEventListener("click", guard(upload));
  window.addEventListener("hashchange", () => { route(); });
  try {
    await Promise.all([loadPlans(), loadExamples()]);
    await loadRuns();
  } catch (e) {
    say(e.message, true);
  }
  await route();
  if (!state.plans.length) $("new-plan").open = true;
  if (!location.hash && !state.plans.length) say("no plans yet: post a scenario");
}

document.addEventListener("DOMContentLoaded", () => { start(); });
