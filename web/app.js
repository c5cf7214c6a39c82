// The convoy dashboard: live view, run control, live parameters and run history.
import { drawMap, setGeometry } from "./map.js";
import { drawSeries, drawByPosition } from "./plot.js";
import { sampleAt, trailUntil, seriesUntil, drawMarks, markerLines } from "./replay.js";

// Signed in by an HttpOnly session cookie: the page never holds a token after login, and no
// URL it requests carries one.
const api = (path, opts = {}) =>
  fetch(path, { credentials: "same-origin", ...opts, headers: { "Content-Type": "application/json", ...(opts.headers || {}) } });
const $ = (id) => document.getElementById(id);
const esc = (s) => String(s).replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`);
const q = (s) => encodeURIComponent(s);

const COLORS = ["#c0392b", "#2471a3", "#229954", "#8e44ad", "#d68910", "#17a589", "#7f8c8d", "#a04000"];
const WINDOW_S = 60;
const robots = new Map(); // id -> {role, online, telemetry, seenAt, pose, trail, gap, speed, beams_mm}
let runs = [];
// The run the controls act on: the one running, else the newest.
const currentRun = () => (runs.find((r) => r.state === "running") || runs[0] || {}).id || null;
let truthAt = 0; // when simulation ground truth last arrived (ms)
let ws = null;

function robot(id) {
  if (!robots.has(id)) robots.set(id, { trail: [], gap: [], speed: [] });
  return robots.get(id);
}
function orderNow() {
  const run = runs.find((r) => r.id === currentRun());
  const ids = run ? [...run.order] : [];
  for (const id of robots.keys()) if (!ids.includes(id)) ids.push(id);
  return ids;
}
const colorOf = (id) => COLORS[Math.max(0, orderNow().indexOf(id)) % COLORS.length];
function say(text, bad = false) { const m = $("message"); m.textContent = text; m.classList.toggle("bad", bad); }
async function errorText(r) { try { const v = await r.json(); return v.error || `HTTP ${r.status}`; } catch { return `HTTP ${r.status}`; } }

// ---- control ----
async function estop() {
  const r = await api("/api/estop", { method: "POST" });
  if (r.ok) { const v = await r.json(); say(`E-STOP sent to ${(v.estopped || []).join(", ") || "no robot (none online)"}`); }
  else say(`E-STOP failed: ${await errorText(r)}`, true);
}
$("estop").onclick = estop;
document.addEventListener("keydown", (e) => { if (e.key === "Escape") { e.preventDefault(); estop(); } });
let orderEdited = false;
$("order").addEventListener("input", () => { orderEdited = true; });
$("route").onchange = () => { $("routetext").hidden = $("route").value !== "custom"; };

$("create").onclick = async () => {
  const order = $("order").value.split(",").map((s) => s.trim()).filter(Boolean);
  const route = $("route").value === "custom" ? $("routetext").value : "thesis";
  const preset = $("preset").value;
  // A prepared run (created, never started) with exactly these settings is started as it is.
  const prepared = runs.find((x) => x.state === "created" && x.order.join(",") === order.join(",") && x.route === route && x.preset === preset);
  let v = prepared;
  if (!v) {
    const r = await api("/api/runs", { method: "POST", body: JSON.stringify({ order, route, preset }) });
    if (!r.ok) { say(await errorText(r), true); return; }
    v = await r.json();
  }
  const s = await api(`/api/runs/${q(v.id)}/start`, { method: "POST" });
  say(s.ok ? `run ${v.id} running` : `start failed: ${await errorText(s)}`, !s.ok);
  await refreshRuns();
  loadParams(true);
};
$("stop").onclick = async () => {
  const id = currentRun();
  if (!id) { say("no run to stop", true); return; }
  const r = await api(`/api/runs/${q(id)}/stop`, { method: "POST" });
  say(r.ok ? `run ${id} stopped` : `stop failed: ${await errorText(r)}`, !r.ok);
  refreshRuns();
};

$("simreset").onclick = async () => {
  const r = await api("/api/sim/reset", { method: "POST" });
  say(r.ok ? "robots are back on the start line" : `reset refused: ${await errorText(r)}`, !r.ok);
  if (r.ok) clearTrails();
};
// The server's health: "degraded" (the run store cannot write) is shown until it clears.
async function refreshHealth() {
  try {
    const h = await (await api("/api/health")).json();
    $("simreset").hidden = !h.simulation;
    const bad = h.status !== "ok";
    $("health").hidden = !bad;
    $("health").textContent = bad ? `server degraded: ${h.reason || h.status} (records wait on the robots)` : "";
  } catch (e) { /* the link state says the server is unreachable */ }
}
refreshHealth();

// ---- robots and runs ----
async function refreshRobots() {
  const r = await api("/api/robots");
  if (!r.ok) { $("link").textContent = r.status === 401 ? "token refused: open the URL the server printed" : `error ${r.status}`; return; }
  for (const x of await r.json()) { const e = robot(x.id); e.online = x.online; e.role = x.role; e.refused = x.refused || 0; }
  // Without any run yet, the leader first, then the others as they registered.
  if (!orderEdited && !runs.length) {
    const ids = [...robots.keys()].sort((a, b) => (robots.get(b).role === "leader") - (robots.get(a).role === "leader"));
    $("order").value = ids.join(",");
  }
  const sel = $("pushto");
  for (const id of robots.keys()) if (![...sel.options].some((o) => o.value === id)) sel.add(new Option(id, id));
}

function fmtDuration(run) {
  if (!run.started_at) return "";
  return `${((run.finished_at || Date.now() / 1000) - run.started_at).toFixed(1)} s`;
}

async function refreshRuns() {
  const r = await api("/api/runs");
  if (!r.ok) return;
  runs = await r.json();
  const t = "";
  $("runlist").innerHTML = runs.map((run) => {
    const base = `/api/runs/${q(run.id)}`;
    const files = `<details><summary>each robot's files</summary>` + run.order.map((id) => `<div class="files">${esc(id)}: ` +
      ["full_log.csv", "control_log.csv", "odometry.log"].map((f) => `<a href="${base}/robots/${q(id)}/${f}${t}" download>${f}</a>`).join(" ") +
      "</div>").join("") + "</details>";
    const route = run.route === "thesis" ? "thesis" : "custom";
    return `<tr data-run="${esc(run.id)}" data-state="${esc(run.state)}"><td>${esc(run.id)}</td><td>${esc(run.state)}</td>` +
      `<td>${run.order.map(esc).join(" → ")}</td><td>${route} · ${esc(run.preset)}</td><td>${fmtDuration(run)}</td>` +
      `<td><a class="zip" href="${base}/logs.zip${t}" download>logs.zip</a> <a href="${base}/events.jsonl${t}" download>events.jsonl</a>${files}</td>` +
      `<td>${run.started_at ? `<button class="analyze" data-run="${esc(run.id)}">analysis</button>` : ""}` +
      `${run.started_at && ["finished", "aborted"].includes(run.state) ? ` <button class="replay" data-run="${esc(run.id)}">replay</button>` : ""}</td></tr>`;
  }).join("");
  document.querySelectorAll("button.analyze").forEach((b) => { b.onclick = () => showAnalysis(b.dataset.run); });
  document.querySelectorAll("button.replay").forEach((b) => { b.onclick = () => startReplay(b.dataset.run); });
  const over = runs.filter((r) => r.started_at && ["finished", "aborted"].includes(r.state));
  const cmp = $("replaycompare"), keep = cmp.value;
  cmp.innerHTML = `<option value="">none</option>` + over.map((r) => `<option value="${esc(r.id)}">${esc(r.id)}</option>`).join("");
  cmp.value = keep;
  // The newest run's order is the best default (the demo prepares one in the thesis order).
  if (!orderEdited && runs.length) $("order").value = runs[0].order.join(",");
  const cur = runs.find((x) => x.id === currentRun());
  $("runbadge").textContent = cur ? `run ${cur.id}: ${cur.state}` : "no run";
}

async function showAnalysis(id) {
  const out = $("analysis");
  out.innerHTML = `analysing run ${esc(id)}…`;
  const r = await api(`/api/runs/${q(id)}/analysis`);
  if (!r.ok) { out.textContent = `analysis failed: ${await errorText(r)}`; return; }
  const { source, report } = await r.json();
  const f = report.followers;
  const n3 = (x) => (x == null ? "–" : x.toFixed(3));
  out.innerHTML = `<h3>Run ${esc(id)} <small>(positions: ${esc(source)})</small></h3>` +
    `<div class="scroll"><table id="analysistable"><thead><tr><th>position</th><th>robot</th><th>cross-track mean</th><th>p95</th><th>max</th>` +
    `<th>thesis metric mean</th><th>median</th><th>max</th><th>gap mean</th><th>steady e0</th><th>fallback / lost frames</th></tr></thead><tbody>` +
    f.map((x) => `<tr><td>${x.position}</td><td>${esc(x.robot)}</td><td>${n3(x.cross_track_m.mean)}</td><td>${n3(x.cross_track_m.p95)}</td>` +
      `<td>${n3(x.cross_track_m.max)}</td><td>${n3(x.thesis_metric_m.mean)}</td><td>${n3(x.thesis_metric_m.median)}</td>` +
      `<td>${n3(x.thesis_metric_m.max)}</td><td>${n3(x.gap_m.mean)}</td><td>${n3(x.e0_m.steady_mean)}</td><td>${x.fallback_frames} / ${x.lost_frames}</td></tr>`).join("") +
    `</tbody></table></div><p>metres; the thesis metric compares index-resampled tracks (docs/thesis.md section 8), cross-track is the distance to the leader's path.</p>` +
    `<canvas id="positionplot" width="520" height="220"></canvas>`;
  drawByPosition($("positionplot"), [
    { label: "cross-track mean", color: COLORS[1], values: f.map((x) => x.cross_track_m.mean) },
    { label: "thesis metric mean", color: COLORS[0], values: f.map((x) => x.thesis_metric_m.mean) },
  ], { ylabel: "error (m)" });
}

// ---- live ----
function setBeams() { if (ws && ws.readyState === 1) ws.send(JSON.stringify({ type: "beams", on: $("beams").checked })); }
$("beams").onchange = setBeams;

function clearTrails() { for (const r of robots.values()) { r.trail = []; r.gap = []; r.speed = []; } }

function pushPose(r, pose) {
  r.pose = pose;
  const last = r.trail[r.trail.length - 1];
  if (!last || Math.hypot(last.x - pose.x, last.y - pose.y) > 0.01) r.trail.push({ x: pose.x, y: pose.y });
  if (r.trail.length > 5000) r.trail.shift();
}

function connectLive() {
  ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/api/live/ws`);
  ws.onopen = () => { $("link").textContent = "server: live"; setBeams(); refreshRobots(); refreshRuns(); };
  ws.onclose = () => { $("link").textContent = "server: reconnecting…"; setTimeout(connectLive, 1000); };
  ws.onmessage = (m) => {
    const v = JSON.parse(m.data);
    const now = Date.now() / 1000;
    if (v.type === "telemetry") {
      const r = robot(v.robot);
      r.telemetry = v.telemetry; r.seenAt = Date.now(); r.online = true; r.lidar_x_m = v.lidar_x_m;
      if (Date.now() - truthAt > 1500 && v.aligned_pose) pushPose(r, v.aligned_pose);
      if (v.telemetry.distance_m != null) r.gap.push([now, v.telemetry.distance_m]);
      r.speed.push([now, v.telemetry.speed_mps]);
      for (const s of [r.gap, r.speed]) while (s.length && s[0][0] < now - WINDOW_S) s.shift();
    } else if (v.type === "truth") {
      truthAt = Date.now();
      for (const [id, pose] of Object.entries(v.poses)) pushPose(robot(id), pose);
    } else if (v.type === "beams") {
      robot(v.robot).beams_mm = v.points_mm;
    } else if (v.type === "robot") {
      const r = robot(v.robot); r.online = v.online; if (v.role) r.role = v.role;
      refreshRobots();
    } else if (v.type === "run_state" || v.type === "run") {
      if (v.type === "run_state" && v.state === "running") clearTrails();
      refreshRuns();
    } else if (v.type === "sim_reset") {
      clearTrails();
    } else if (v.type === "estop") {
      refreshRuns();
    } else if (v.type === "params" || v.type === "params_ack") {
      loadParams(false);
    }
  };
}

function linkState(r) {
  if (!r.online) return "offline";
  if (!r.seenAt) return "online, no data";
  const age = (Date.now() - r.seenAt) / 1000;
  return age < 1 ? "live" : `silent ${age.toFixed(0)} s`;
}

function drawCards() {
  $("cards").innerHTML = orderNow().map((id) => {
    const r = robot(id), t = r.telemetry || {};
    const gap = t.distance_m == null ? "–" : `${t.distance_m.toFixed(2)} m`;
    const state = r.role === "leader" ? (Math.abs(t.speed_mps || 0) > 0.01 ? "driving the route" : "standing") : (t.state || "–");
    const alarm = ["fallback", "estop", "lost"].includes(t.state) ? " alarm" : "";
    return `<div class="card${r.online ? "" : " offline"}${alarm}" data-robot="${esc(id)}" data-state="${esc(t.state || "")}" ` +
      `data-speed="${(t.speed_mps || 0).toFixed(3)}" style="border-left-color:${colorOf(id)}"><b>${esc(id)}</b> ${esc(r.role || "")}<br>` +
      `link ${linkState(r)} · scans ${t.scan_hz ? t.scan_hz.toFixed(0) + " Hz" : "–"}<br>` +
      `speed ${(t.speed_mps || 0).toFixed(2)} m/s · ahead ${gap}<br>cluster ${r.role === "leader" ? "–" : (t.cluster_size ?? "–")} · ${esc(state)}<br>` +
      (r.role === "leader" ? "" : `speed of the robot ahead: ${t.relayed ? "relayed" : "LiDAR only"}<br>`) +
      `params v${t.param_version ?? 0} acknowledged` +
      (r.refused ? `<br><span class="refused" title="messages from this robot's agent the server refused: for runs it is not in, or past its ceiling">refused ${r.refused}</span>` : "") + `</div>`;
  }).join("");
}

function drawLive() {
  if (replay) { drawReplay(); return; }
  $("map").dataset.mode = "live";
  const sim = Date.now() - truthAt < 1500;
  $("source").textContent = sim ? "positions: simulation ground truth"
    : "positions: odometry aligned at the start line (chained from each follower's first LiDAR fix)";
  const list = orderNow().map((id) => {
    const r = robot(id), t = r.telemetry || {};
    return { id, role: r.role, color: colorOf(id), pose: r.pose, trail: r.trail, target_lidar_m: t.target_lidar_m, lidar_x_m: r.lidar_x_m, beams_mm: r.beams_mm };
  });
  const canvas = $("map");
  drawMap(canvas, list, { showBeams: $("beams").checked });
  // What the map shows, for tests and for anyone inspecting the page.
  canvas.dataset.poses = JSON.stringify(Object.fromEntries(list.filter((r) => r.pose).map((r) => [r.id, r.pose])));
  canvas.dataset.targets = list.filter((r) => r.pose && r.target_lidar_m).length;
  canvas.dataset.beams = $("beams").checked ? list.filter((r) => r.pose && r.beams_mm && r.beams_mm.length).length : 0;
  const now = Date.now() / 1000;
  const followers = list.filter((r) => r.role !== "leader");
  drawSeries($("gapplot"), followers.map((r) => ({ label: r.id, color: r.color, points: robot(r.id).gap })), { ylabel: "gap (m)", window_s: WINDOW_S, now_s: now });
  drawSeries($("speedplot"), list.map((r) => ({ label: r.id, color: r.color, points: robot(r.id).speed })), { ylabel: "speed (m/s)", window_s: WINDOW_S, now_s: now });
}

// ---- replay of a finished run on the same map ----
let replay = null; // {pb, t, playing, speed, wallAt, compare}

async function fetchPlayback(id) {
  const r = await api(`/api/runs/${q(id)}/playback`);
  if (!r.ok) { say(`replay of ${id} failed: ${await errorText(r)}`, true); return null; }
  return r.json();
}

async function startReplay(id) {
  const pb = await fetchPlayback(id);
  if (!pb) return;
  replay = { pb, t: 0, playing: false, speed: Number($("replayspeed").value), wallAt: Date.now(), compare: null };
  $("replaybar").hidden = false;
  $("replaytitle").textContent = `replay of ${id}`;
  $("replaytime").max = pb.duration_s.toFixed(1);
  $("replaytime").value = 0;
  $("replaymarklist").innerHTML = markerLines(pb).map((l) => `<li>${esc(l)}</li>`).join("");
  $("replayplay").textContent = "Play";
  $("live").scrollIntoView({ block: "start" });
}

function setPlaying(on) {
  if (!replay) return;
  if (on && replay.t >= replay.pb.duration_s) replay.t = 0;
  replay.playing = on; replay.wallAt = Date.now();
  $("replayplay").textContent = on ? "Pause" : "Play";
}
$("replayplay").onclick = () => setPlaying(!(replay && replay.playing));
$("replayspeed").onchange = () => { if (replay) { replay.speed = Number($("replayspeed").value); replay.wallAt = Date.now(); } };
$("replaytime").oninput = () => { if (replay) { replay.t = Number($("replaytime").value); replay.wallAt = Date.now(); } };
$("replayexit").onclick = () => { replay = null; $("replaybar").hidden = true; };
$("replaycompare").onchange = async () => {
  if (!replay) return;
  const id = $("replaycompare").value;
  replay.compare = id ? await fetchPlayback(id) : null;
};

function drawReplay() {
  const now = Date.now();
  if (replay.playing) {
    replay.t = Math.min(replay.pb.duration_s, replay.t + ((now - replay.wallAt) / 1000) * replay.speed);
    if (replay.t >= replay.pb.duration_s) setPlaying(false);
  }
  replay.wallAt = now;
  const { pb, t } = replay;
  $("replaytime").value = t.toFixed(1);
  $("replayclock").textContent = `${t.toFixed(1)} / ${pb.duration_s.toFixed(1)} s`;
  $("source").textContent = `replay: odometry placed at the start line, ${pb.run}`;
  const list = pb.robots.map((r, k) => {
    const s = sampleAt(r.samples, t);
    return { id: r.id, role: k === 0 ? "leader" : "follower", color: colorOf(r.id), pose: s && s.pose, trail: trailUntil(r.samples, t) };
  });
  const canvas = $("map");
  drawMap(canvas, list, { showBeams: false });
  canvas.dataset.mode = "replay";
  canvas.dataset.replayT = t.toFixed(2);
  canvas.dataset.poses = JSON.stringify(Object.fromEntries(list.filter((r) => r.pose).map((r) => [r.id, r.pose])));
  drawMarks($("replaymarks"), pb, t);
  const window_s = Math.max(pb.duration_s, replay.compare ? replay.compare.duration_s : 0, 1);
  const series = (p, key, dim) => p.robots.filter((r, k) => key !== "gap_m" || k > 0).map((r) => ({
    label: dim ? `${r.id} (${p.run})` : r.id, color: colorOf(r.id) + (dim ? "66" : ""), points: seriesUntil(r.samples, key, dim ? Infinity : t),
  }));
  for (const [id, key, ylabel] of [["gapplot", "gap_m", "gap (m)"], ["speedplot", "speed_mps", "speed (m/s)"]]) {
    const all = series(pb, key, false).concat(replay.compare ? series(replay.compare, key, true) : []);
    const xlabel = `0-${window_s.toFixed(1)} s of the run${replay.compare ? `; faint: ${replay.compare.run}` : ""}`;
    drawSeries($(id), all, { ylabel, window_s, now_s: window_s, xlabel });
  }
}

// ---- parameters: grouped as in docs/thesis.md (perception, speed control, steering) ----
const GROUPS = {
  "Perception": ["range_min_m", "range_max_m", "cluster_min", "cluster_max", "search_window_deg", "selection", "projection",
    "score_weight_angle", "score_weight_count", "target_half_width_m", "phi_threshold_deg", "phi_gain_turning",
    "phi_gain_straight", "fallback_frames", "estop_half_angle_deg", "estop_range_min_m", "estop_range_max_m"],
  "Speed control": ["desired_distance_m", "controller.b", "controller.a", "controller.scale", "controller.u_min", "controller.u_max"],
  "Steering": ["lookahead_m", "curvature_threshold_deg", "curvature_gain", "wheel_base_m", "delay_frames"],
  // Preset v2 only: tracking, path following and time-headway spacing.
  "v2 follower": ["v2.lidar_x_m", "v2.rear_offset_m", "v2.time_headway_s", "v2.spacing_gain_per_s", "v2.spacing_integral_per_s2",
    "v2.integral_limit_mps", "v2.speed_feedforward", "v2.lateral_gain_per_m2", "v2.heading_gain_per_m", "v2.preview_s",
    "v2.accel_noise_mps2", "v2.measurement_sd_m", "v2.gate_m", "v2.coast_s", "v2.coast_speed_fraction", "v2.accel_limit_mps2",
    "v2.relay_feedforward", "v2.relay_max_age_s"],
};
let running = null; // the parameter set the run has now
let presets = {};
let presetName = "";
let paramsRun = null;
let paramsVersion = -1;
const getPath = (obj, path) => path.split(".").reduce((o, k) => (o == null ? undefined : o[k]), obj);
const shown = (v) => (Array.isArray(v) ? v.join(", ") : v === undefined ? "" : String(v));
const allKeys = () => Object.values(GROUPS).flat();

function renderParams(current) {
  running = current;
  // Any field the groups do not name (a newer agent's) is still shown, under "Other".
  const flat = Object.entries(current).flatMap(([k, v]) =>
    v && typeof v === "object" && !Array.isArray(v) ? Object.keys(v).map((s) => `${k}.${s}`) : [k]);
  const extra = flat.filter((k) => !allKeys().includes(k));
  const groups = { ...GROUPS };
  if (extra.length) groups["Other"] = extra;
  $("paramform").innerHTML = Object.entries(groups).filter(([, keys]) => keys.some((k) => getPath(current, k) !== undefined)).map(([group, keys]) =>
    `<fieldset><legend>${group}</legend>` + keys.filter((k) => getPath(current, k) !== undefined).map((k) => {
      const v = shown(getPath(current, k));
      return `<label data-field="${k}"><span>${k}</span><input name="${k}" value="${esc(v)}" data-running="${esc(v)}"></label>`;
    }).join("") + `</fieldset>`).join("");
  $("paramform").querySelectorAll("input").forEach((i) => i.addEventListener("input", () => {
    i.classList.toggle("changed", i.value.trim() !== i.dataset.running);
    renderDiff();
  }));
  renderDiff();
}

function renderDiff() {
  if (!running) return;
  const preset = presets[presetName];
  const rows = [];
  for (const i of $("paramform").querySelectorAll("input")) {
    const k = i.name, run = i.dataset.running, p = preset ? shown(getPath(preset, k)) : run;
    const edited = i.value.trim() !== run;
    if (edited || p !== run) rows.push(`<tr class="${edited ? "edited" : ""}"><td>${k}</td><td>${esc(p)}</td><td>${esc(run)}</td><td>${edited ? esc(i.value) : ""}</td></tr>`);
    i.closest("label").classList.toggle("offpreset", p !== run);
  }
  $("diff").innerHTML = rows.length
    ? `<table><thead><tr><th>field</th><th>preset ${esc(presetName)}</th><th>running</th><th>your edit (not pushed)</th></tr></thead><tbody>${rows.join("")}</tbody></table>`
    : `<p>Running exactly preset ${esc(presetName)}; no edits.</p>`;
}

function changedPatch() {
  const patch = {};
  document.querySelectorAll("#paramform input.changed").forEach((i) => {
    const old = getPath(running, i.name);
    let v = i.value.trim();
    if (Array.isArray(old)) v = v.split(",").map((x) => Number(x.trim()));
    else if (typeof old === "number") v = v === "" ? NaN : Number(v);
    const [a, b] = i.name.split(".");
    if (b) { patch[a] = patch[a] || {}; patch[a][b] = v; } else patch[a] = v;
  });
  return patch;
}

async function loadParams(force) {
  const id = currentRun();
  if (!id) return;
  const r = await api(`/api/runs/${q(id)}/params`);
  if (!r.ok) return;
  const p = await r.json();
  presetName = p.preset;
  $("paramrun").textContent = `run ${id}`;
  $("derived").textContent = `Derived from preset ${p.preset}; fields that differ from it are outlined.`;
  const last = p.history[p.history.length - 1];
  // Only when the parameters changed, and never under the user's hands (a field edited, or
  // the focus in the form).
  const editing = document.querySelector("#paramform input.changed") || $("paramform").contains(document.activeElement);
  const version = last ? last.version : 0;
  if (force || paramsRun !== id || (version !== paramsVersion && !editing)) {
    renderParams(p.current);
    paramsVersion = version;
  }
  paramsRun = id;
  $("acks").innerHTML = last
    ? `<b>v${last.version}</b>${last.robot ? ` (to ${esc(last.robot)})` : " (to all)"}: ` + Object.entries(last.acked)
      .map(([id, ok]) => `<span class="ack ${ok ? "ok" : "wait"}" data-robot="${esc(id)}" data-acked="${ok}">${esc(id)} ${ok ? "✓ acknowledged" : "… waiting"}</span>`).join(" ")
    : "";
}

$("revert").onclick = () => { if (running) renderParams(running); };
$("push").onclick = async () => {
  document.querySelectorAll(".fielderror").forEach((e) => e.remove());
  const id = currentRun();
  if (!id) { $("pushresult").textContent = "no run: create one first"; return; }
  const patch = changedPatch();
  if (!Object.keys(patch).length) { $("pushresult").textContent = "nothing changed"; return; }
  const robotId = $("pushto").value;
  const r = await api(`/api/runs/${q(id)}/params${robotId ? `?robot=${q(robotId)}` : ""}`, { method: "PUT", body: JSON.stringify(patch) });
  const v = await r.json().catch(() => ({ error: `HTTP ${r.status}` }));
  if (r.ok) {
    $("pushresult").textContent = `pushed as version ${v.version}`;
    await loadParams(true);
  } else {
    $("pushresult").textContent = v.error;
    const field = v.field || "";
    const label = document.querySelector(`#paramform label[data-field="${field}"]`) || document.querySelector(`#paramform label[data-field^="${field.split(".")[0]}"]`);
    if (label) label.insertAdjacentHTML("beforeend", `<span class="fielderror">${esc(v.error)}</span>`);
  }
};

async function loadPresets() {
  const r = await api("/api/presets");
  if (!r.ok) return;
  presets = await r.json();
  $("preset").innerHTML = Object.keys(presets).map((n) => `<option>${esc(n)}</option>`).join("");
  const def = Object.keys(presets).includes("v2") ? "v2" : "thesis";
  $("preset").value = def;
}

setInterval(() => loadParams(false), 2000);
setInterval(refreshRuns, 3000);
setInterval(refreshHealth, 2000);
setInterval(refreshRobots, 5000);
setInterval(drawCards, 250);
setInterval(drawLive, 100);
async function loadGeometry() {
  const r = await api("/api/robot");
  if (r.ok) setGeometry(await r.json());
}

// ---- sign-in: a token in the address's fragment (`/#token=...`, which browsers never send)
// or typed into the form is traded for the session cookie, then taken out of the address bar.
async function signIn(token) {
  const r = await api("/api/login", { method: "POST", body: JSON.stringify({ token }) });
  return r.ok ? r.json() : null;
}

async function whoAmI() {
  const r = await api("/api/me");
  return r.ok ? r.json() : null;
}

async function boot() {
  const frag = new URLSearchParams(location.hash.slice(1));
  if (frag.has("token")) {
    const t = frag.get("token");
    history.replaceState(null, "", location.pathname + location.search);
    await signIn(t);
  }
  const me = await whoAmI();
  if (!me) { showLogin(); return; }
  document.body.dataset.role = me.role;
  $("whoami").textContent = `${me.name} (${me.role})`;
  $("login").hidden = true;
  await loadGeometry(); await loadPresets(); await refreshRuns(); await refreshRobots(); loadParams(true);
  connectLive();
}

function showLogin() {
  $("login").hidden = false;
  $("logintoken").focus();
}
$("loginform").onsubmit = async (e) => {
  e.preventDefault();
  const me = await signIn($("logintoken").value.trim());
  $("logintoken").value = "";
  if (!me) { $("loginerror").textContent = "That token was refused."; return; }
  location.reload();
};
$("logout").onclick = async () => { await api("/api/logout", { method: "POST" }); location.reload(); };
boot();
