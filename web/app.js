// The convoy dashboard: sign-in, the latched e-stop, the live map, robots table and plots, run
// control, alarms, runs and their analysis, live parameters, replay.
import { api, $, esc, q, errorText, COLORS, clock, setText } from "./util.js";
import { drawMap, setGeometry, view, fitTo, zoom, attach } from "./map.js";
import { timePlot } from "./plot.js";
import { sampleAt, trailUntil, seriesUntil, drawMarks, markerLines } from "./replay.js";
import { loadSchema, loadParams, targetGap, versionTimes, wire as wireParams } from "./params.js";
import { renderRuns, showAnalysis, runName } from "./runs.js";
import { drawing, hooks as drawHooks, ask as askDrawn, program as drawnProgram, planPoints as drawnPlan } from "./draw.js";
import * as teleop from "./teleop.js";

// History kept per series, and the span the live plots show (a drag zooms, a double-click
// follows again).
const WINDOW_S = 60;
const VIEW_S = 30;
const robots = new Map(); // id -> {role, online, telemetry, seenAt, pose, trail, gap, target, speed, beams_mm}
let runs = [];
let me = { role: "viewer" };
let latch = null;
let alarms = [];
let world = { walls: [] };
let plan = null;
let truthAt = 0;
let ws = null;
const estopMarks = [];

let opened = null; // the convoy the operator opened (null: the first running one)
const currentRun = () =>
  (runs.find((r) => r.id === opened) || runs.find((r) => r.state === "running") || runs[0] || {}).id || null;
const may = (role) => ["viewer", "operator", "admin"].indexOf(me.role) >= ["viewer", "operator", "admin"].indexOf(role);

function robot(id) {
  if (!robots.has(id)) robots.set(id, { trail: [], gap: [], target: [], speed: [] });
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

// ---- e-stop: pressed from the button or Escape, latched on the server until an operator clears it ----
async function estop(source) {
  const r = await api("/api/estop", { method: "POST", body: JSON.stringify({ source }) });
  if (r.ok) { const v = await r.json(); latch = v.latch; drawBanner(); say(`E-STOP sent to ${(v.estopped || []).join(", ") || "no robot (none online)"}`); }
  else say(`E-STOP failed: ${await errorText(r)}`, true);
}
$("estop").onclick = () => estop("button");
document.addEventListener("keydown", (e) => { if (e.key === "Escape") { e.preventDefault(); estop("key"); } });
$("clearestop").onclick = async () => {
  const r = await api("/api/estop/clear", { method: "POST" });
  if (r.ok) { latch = null; drawBanner(); say("e-stop cleared: runs may start again"); } else say(`clear refused: ${await errorText(r)}`, true);
};
async function refreshEstop() {
  const r = await api("/api/estop");
  if (r.ok) { latch = (await r.json()).latch; drawBanner(); }
}
function drawBanner() {
  const b = $("estopbanner");
  b.hidden = !latch;
  document.body.classList.toggle("estopped", !!latch);
  if (!latch) return;
  if (!estopMarks.includes(latch.since_s)) estopMarks.push(latch.since_s);
  const confirmed = Object.values(latch.robots).filter((c) => c.stopped_s != null).length;
  setText($("estopwhat"), `E-STOPPED at ${clock(latch.since_s)} from the ${latch.source} by ${latch.by}` +
    `${latch.again ? ` (pressed ${latch.again + 1} times)` : ""} · ${confirmed}/${Object.keys(latch.robots).length} robots confirmed stopped`);
  $("estoprobots").innerHTML = Object.entries(latch.robots).map(([id, c]) => `<li data-robot="${esc(id)}" data-confirmed="${c.stopped_s != null}">` +
    `${esc(id)}: ${c.stopped_s != null ? `✓ wheels at zero at ${clock(c.stopped_s)} (${(c.stopped_s - c.sent_s).toFixed(2)} s)` : "… not confirmed yet"}</li>`).join("");
  $("clearestop").hidden = !may("operator");
  $("clearnote").hidden = may("operator");
}

// ---- run control ----
let orderEdited = false;
$("order").addEventListener("input", () => { orderEdited = true; });
$("route").onchange = () => {
  $("routetext").hidden = $("route").value !== "custom";
  const s = savedChosen();
  $("savedsmr").hidden = !s;
  if (s) { $("savedsmr").href = `/api/routes/${q(s.name)}/route.smr`; $("savedsmr").download = `${s.name}.smr`; }
  $("drawpanel").hidden = !drawingRoute();
  if (drawingRoute()) askDrawn(leaderChosen());
  loadPlan();
};
$("routetext").addEventListener("change", loadPlan);
const drawingRoute = () => $("route").value === "draw";
const leaderChosen = () => $("order").value.split(",").map((s) => s.trim()).filter(Boolean)[0] || null;
/** Saved routes by name (GET /api/routes): their programs. */
let saved = new Map();
async function refreshSaved() {
  const r = await api("/api/routes");
  if (!r.ok) return;
  const list = await r.json();
  saved = new Map(list.map((x) => [x.name, x]));
  const keep = $("route").value;
  $("savedroutes").innerHTML = list.map((x) => `<option value="saved:${esc(x.name)}">${esc(x.name)} (${x.length_m.toFixed(1)} m)</option>`).join("");
  if ([...$("route").options].some((o) => o.value === keep)) $("route").value = keep;
}
const savedChosen = () => ($("route").value.startsWith("saved:") ? saved.get($("route").value.slice(6)) : null);
$("drawsave").onclick = async () => {
  const program = drawnProgram(), name = $("drawname").value.trim();
  if (!program) { say("the drawn route is refused or not ready", true); return; }
  const body = { name, program };
  if (leaderChosen()) body.leader = leaderChosen();
  const r = await api("/api/routes", { method: "POST", body: JSON.stringify(body) });
  if (!r.ok) { say(`not saved: ${await errorText(r)}`, true); return; }
  const v = await r.json();
  if (v.refused) { say(`not saved: ${v.refused}`, true); return; }
  say(`route ${v.route.name} saved (${v.route.length_m.toFixed(2)} m)`);
  await refreshSaved();
};
/** A hand-driven run's path saved as a named route (POST /api/runs/{id}/route). */
async function saveDrivenRoute(id) {
  const name = (window.prompt("Save the path the leader was driven as the route named:") || "").trim();
  if (!name) return;
  const r = await api(`/api/runs/${q(id)}/route`, { method: "POST", body: JSON.stringify({ name }) });
  if (!r.ok) { say(`not saved: ${await errorText(r)}`, true); return; }
  const v = await r.json();
  if (v.refused) { say(`not saved: ${v.refused}`, true); return; }
  say(`route ${v.route.name} saved from run ${id} (${v.route.length_m.toFixed(2)} m)`);
  await refreshSaved();
}
const runActions = { onAnalyze: (ids) => showAnalysis(ids, runs), onReplay: (id) => startReplay(id), onSaveRoute: saveDrivenRoute };
const routeChosen = () => {
  if ($("route").value === "custom") return $("routetext").value;
  if (savedChosen()) return savedChosen().program;
  if (drawingRoute()) return drawnProgram();
  if ($("route").value === "hand") return "hand";
  return "thesis";
};
let drawTimer = null;
/** A drawing changed: ask the server now (`done`) or once it has been still a moment. */
function drawChanged(done) {
  clearTimeout(drawTimer);
  drawTimer = setTimeout(() => askDrawn(leaderChosen()), done ? 0 : 150);
}
for (const id of ["drawspeed", "drawradius"]) $(id).addEventListener("change", () => drawChanged(true));
$("drawclear").onclick = () => { drawing.points = []; drawChanged(true); };

$("create").onclick = async () => {
  const order = $("order").value.split(",").map((s) => s.trim()).filter(Boolean);
  const route = routeChosen(), preset = $("preset").value;
  if (!route) { say("the drawn route is refused or not ready: see the message under the drawing", true); return; }
  // A prepared run (created, never started) with exactly these settings is started as it is.
  let v = runs.find((x) => x.state === "created" && x.order.join(",") === order.join(",") && x.route === route && x.preset === preset);
  if (!v) {
    const r = await api("/api/runs", { method: "POST", body: JSON.stringify({ order, route, preset }) });
    if (!r.ok) { say(await errorText(r), true); return; }
    v = await r.json();
  }
  const s = await api(`/api/runs/${q(v.id)}/start`, { method: "POST" });
  say(s.ok ? `run ${v.id} running` : `start refused: ${await errorText(s)}`, !s.ok);
  await refreshRuns();
  loadParams(currentRun(), true);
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
async function refreshHealth() {
  try {
    const h = await (await api("/api/health")).json();
    $("simreset").hidden = !h.simulation || !may("operator");
    const bad = h.status !== "ok";
    $("health").hidden = !bad;
    setText($("health"), bad ? `server degraded: ${h.reason || h.status} (records wait on the robots)` : "");
  } catch (e) { /* the link state says the server is unreachable */ }
}

// ---- alarms ----
async function refreshAlarms() {
  const r = await api("/api/alarms");
  if (!r.ok) return;
  alarms = await r.json();
  const active = alarms.filter((a) => a.cleared_s == null);
  setText($("alarmcount"), active.length ? `${active.length} active` : "none active");
  $("alarmlist").innerHTML = alarms.slice(0, 50).map((a) => `<tr data-alarm="${a.id}" data-kind="${esc(a.kind)}" class="${a.cleared_s == null ? "active" : "cleared"}">` +
    `<td><span class="badge al-${esc(a.kind)}">${esc(a.kind.replace("_", " "))}</span></td><td>${esc(a.robot || "hall")}</td><td>${esc(a.detail)}</td>` +
    `<td>${clock(a.raised_s)}</td><td>${a.cleared_s == null ? "active" : clock(a.cleared_s)}</td>` +
    `<td>${a.acked_by ? `✓ ${esc(a.acked_by)} ${clock(a.acked_s)}` : may("operator") ? `<button class="ack" data-alarm="${a.id}">acknowledge</button>` : "–"}</td></tr>`).join("") ||
    `<tr><td colspan="6">no alarm since the server started</td></tr>`;
  document.querySelectorAll("#alarmlist button.ack").forEach((b) => {
    b.onclick = async () => { const r2 = await api(`/api/alarms/${b.dataset.alarm}/ack`, { method: "POST" }); if (!r2.ok) say(await errorText(r2), true); refreshAlarms(); };
  });
}

// ---- robots and runs ----
async function refreshRobots() {
  const r = await api("/api/robots");
  if (!r.ok) { setText($("link"), r.status === 401 ? "signed out: sign in again" : `error ${r.status}`); return; }
  for (const x of await r.json()) { const e = robot(x.id); e.online = x.online; e.role = x.role; e.refused = x.refused || 0; }
  if (!orderEdited && !runs.length) {
    const ids = [...robots.keys()].sort((a, b) => (robots.get(b).role === "leader") - (robots.get(a).role === "leader"));
    $("order").value = ids.join(",");
  }
  const sel = $("pushto");
  for (const id of robots.keys()) if (![...sel.options].some((o) => o.value === id)) sel.add(new Option(id, id));
}

async function refreshRuns() {
  const r = await api("/api/runs");
  if (!r.ok) return;
  runs = await r.json();
  renderRuns(runs, runActions);
  const over = runs.filter((x) => x.started_at && ["finished", "aborted"].includes(x.state));
  const cmp = $("replaycompare"), keep = cmp.value;
  cmp.innerHTML = `<option value="">none</option>` + over.map((x) => `<option value="${esc(x.id)}">${esc(runName(x))}</option>`).join("");
  cmp.value = keep;
  if (!orderEdited && runs.length) $("order").value = runs[0].order.join(",");
  const cur = runs.find((x) => x.id === currentRun());
  setText($("runbadge"), cur ? `${runName(cur)}: ${cur.state}` : "no run");
  teleop.show(cur, may("operator"));
  renderConvoys();
  loadPlan();
}

/** The running convoys: each opens (the map's route, the plots' targets and the parameters
 * follow it) or e-stops alone; the hall's e-stop stays at the top. */
const holds = new Map(); // run id -> {robot, cause, since_s} while the convoy is held
/** Each running run's hold (the convoy stopped together when one of its robots stopped). */
async function refreshHolds() {
  const running = runs.filter((r) => r.state === "running");
  let changed = false;
  for (const r of running) {
    const h = await api(`/api/runs/${q(r.id)}/hold`);
    if (!h.ok) continue;
    const held = (await h.json()).held;
    if (JSON.stringify(held) !== JSON.stringify(holds.get(r.id) || null)) changed = true;
    if (held) holds.set(r.id, held); else holds.delete(r.id);
  }
  if (changed) renderConvoys();
}
setInterval(() => { if (runs.some((r) => r.state === "running")) refreshHolds(); }, 1000);
function heldText(r) {
  const h = holds.get(r.id);
  return h ? ` <span class="held" role="status">HELD: ${esc(h.robot)} stopped (${esc(h.cause)})</span>` +
    (may("operator") ? ` <button class="resumerun" data-run="${esc(r.id)}" type="button">resume</button>` : "") : "";
}
function renderConvoys() {
  const running = runs.filter((r) => r.state === "running");
  setText($("convoycount"), running.length ? `${running.length} running` : "");
  $("convoylist").innerHTML = running.map((r) =>
    `<li data-run="${esc(r.id)}"${r.id === currentRun() ? ' class="opened"' : ""}><span class="runname">${esc(runName(r))}</span> ` +
    `<button class="openrun" data-run="${esc(r.id)}" type="button"${r.id === currentRun() ? " aria-pressed=\"true\"" : ""}>open</button> ` +
    `<button class="estoprun" data-run="${esc(r.id)}" type="button">e-stop this convoy</button>${heldText(r)}</li>`).join("") || "<li>none running</li>";
  document.querySelectorAll("#convoylist button.resumerun").forEach((b) => {
    b.onclick = async () => {
      const r = await api(`/api/runs/${q(b.dataset.run)}/resume`, { method: "POST" });
      say(r.ok ? `run ${b.dataset.run} resumed: the convoy drives on` : `resume refused: ${await errorText(r)}`, !r.ok);
      refreshHolds();
    };
  });
  document.querySelectorAll("#convoylist button.openrun").forEach((b) => {
    b.onclick = () => { opened = b.dataset.run; refreshRuns(); loadParams(currentRun(), true); };
  });
  document.querySelectorAll("#convoylist button.estoprun").forEach((b) => {
    b.onclick = async () => {
      const r = await api(`/api/runs/${q(b.dataset.run)}/estop`, { method: "POST" });
      if (r.ok) { const v = await r.json(); say(`E-STOP of ${v.run} sent to ${(v.estopped || []).join(", ") || "no robot (none online)"}`); refreshRuns(); }
      else say(`E-STOP of the convoy failed: ${await errorText(r)}`, true);
    };
  });
}

/** The current run is driving (its plan is drawn, not a drawing; a prepared one is not). */
function currentRunActive() {
  return runs.some((x) => x.id === currentRun() && !["created", "finished", "aborted"].includes(x.state));
}

/** The route to draw: the current run's (created or running), else the chosen named route. */
async function loadPlan() {
  const run = runs.find((x) => x.id === currentRun() && !["finished", "aborted"].includes(x.state));
  const path = run ? `/api/runs/${q(run.id)}/plan` : routeChosen() === "thesis" ? "/api/plan?route=thesis" : null;
  if (path === planPath) return;
  planPath = path;
  const r = path ? await api(path) : null;
  plan = r && r.ok ? (await r.json()).points_m : null;
  $("map").dataset.plan = plan ? plan.length : 0;
}
let planPath;

// ---- live ----
function setBeams() { if (ws && ws.readyState === 1) ws.send(JSON.stringify({ type: "beams", on: $("beams").checked })); }
$("beams").onchange = setBeams;
function clearTrails() { for (const r of robots.values()) { r.trail = []; r.gap = []; r.target = []; r.speed = []; } }
function pushPose(r, pose) {
  r.pose = pose;
  const last = r.trail[r.trail.length - 1];
  if (!last || Math.hypot(last.x - pose.x, last.y - pose.y) > 0.01) r.trail.push({ x: pose.x, y: pose.y });
  if (r.trail.length > 5000) r.trail.shift();
}

function connectLive() {
  ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/api/live/ws`);
  ws.onopen = () => { setText($("link"), "server: live"); setBeams(); refreshRobots(); refreshRuns(); refreshEstop(); refreshAlarms(); refreshControls(); };
  ws.onclose = () => { setText($("link"), "server: reconnecting…"); teleop.disconnected(); setTimeout(connectLive, 1000); };
  ws.onmessage = (m) => {
    const v = JSON.parse(m.data);
    if (teleop.onLive(v, say)) return;
    const now = Date.now() / 1000;
    if (v.type === "telemetry") {
      const r = robot(v.robot), t = v.telemetry;
      r.telemetry = t; r.seenAt = Date.now(); r.online = true; r.lidar_x_m = v.lidar_x_m;
      if (Date.now() - truthAt > 1500 && v.aligned_pose) pushPose(r, v.aligned_pose);
      if (t.distance_m != null) r.gap.push([now, t.distance_m]);
      if (r.role !== "leader") { const g = targetGap(t.speed_mps); if (g != null) r.target.push([now, g]); }
      r.speed.push([now, t.speed_mps]);
      for (const s of [r.gap, r.target, r.speed]) while (s.length && s[0][0] < now - WINDOW_S) s.shift();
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
      latch = v.latch; drawBanner(); refreshRuns();
    } else if (v.type === "alarm") {
      refreshAlarms();
    } else if (v.type === "params" || v.type === "params_ack") {
      loadParams(currentRun(), false);
    }
  };
}

/** Who drives the hand-driven runs now (a page opened or reconnected mid-run). */
async function refreshControls() {
  const r = await api("/api/controls");
  if (r.ok) teleop.setHolders(await r.json());
}

function linkAge(r) {
  if (!r.online) return "offline";
  if (!r.seenAt) return "no data";
  return `${((Date.now() - r.seenAt) / 1000).toFixed(1)} s`;
}

// The collision guard's interventions and the latest (speeds before and after, when).
function guardText(t) {
  const n = t.guard_interventions || 0, g = t.guard_last;
  if (!n || !g) return "–";
  return `${n}: ${g.speed_before_mps.toFixed(2)} → ${g.speed_after_mps.toFixed(2)} m/s, ${g.free_m == null ? "nothing within reach" : `${g.free_m.toFixed(2)} m free`}`;
}
const COLUMNS = ["robot", "role", "state", "link", "scans", "speed", "gap", "target", "cluster", "relay", "guard", "params", "alarms"];

/** The robots table: one row per robot, cells updated in place (text stays selectable). */
function drawTable() {
  const body = $("robotrows");
  const ids = orderNow();
  if ([...body.rows].map((r) => r.dataset.robot).join(",") !== ids.join(",")) {
    body.innerHTML = ids.map((id) => `<tr data-robot="${esc(id)}">${COLUMNS.map((c) => `<td class="c-${c}"></td>`).join("")}</tr>`).join("");
  }
  for (const row of body.rows) {
    const id = row.dataset.robot, r = robot(id), t = r.telemetry || {}, leader = r.role === "leader";
    const state = !r.online ? "offline" : leader ? (Math.abs(t.speed_mps || 0) > 0.01 ? "driving" : "standing") : (t.state || "–");
    const mine = alarms.filter((a) => a.cleared_s == null && a.robot === id).map((a) => a.kind.replace("_", " "));
    const target = leader ? null : targetGap(t.speed_mps);
    const cells = {
      robot: id, role: r.role || "–", state, link: linkAge(r), scans: t.scan_hz ? `${t.scan_hz.toFixed(0)} Hz` : "–",
      speed: `${(t.speed_mps || 0).toFixed(2)} m/s`, gap: t.distance_m == null ? "–" : `${t.distance_m.toFixed(3)} m`,
      target: target == null ? "–" : `${target.toFixed(3)} m`, cluster: leader ? "–" : String(t.cluster_size ?? "–"),
      relay: leader ? "–" : t.relayed ? "relayed" : "LiDAR only", guard: guardText(t), params: `v${t.param_version ?? 0}`, alarms: mine.join(", ") || "–",
    };
    for (const c of COLUMNS) setText(row.querySelector(`.c-${c}`), cells[c]);
    row.querySelector(".c-robot").style.borderLeft = `6px solid ${colorOf(id)}`;
    row.dataset.state = t.state || state;
    row.dataset.speed = (t.speed_mps || 0).toFixed(3);
    row.className = `st-${state}${mine.length ? " alarmed" : ""}`;
  }
}

const marks = () => [...versionTimes().map((t_s) => ({ t_s, kind: "params" })), ...estopMarks.map((t_s) => ({ t_s, kind: "estop" }))];
const gapPlot = timePlot($("gapplot"), {
  ylabel: "gap (m)", marks, floor: [0, 1],
  series: () => orderNow().filter((id) => robot(id).role !== "leader").flatMap((id) => [
    { label: id, color: colorOf(id), points: robot(id).gap },
    { label: `${id} target`, color: colorOf(id), dash: true, points: robot(id).target },
  ]),
});
const speedPlot = timePlot($("speedplot"), {
  ylabel: "speed (m/s)", marks, floor: [0, 0.5],
  series: () => orderNow().map((id) => ({ label: id, color: colorOf(id), points: robot(id).speed })),
});

function drawLive() {
  if (replay) { drawReplay(); return; }
  const canvas = $("map");
  canvas.dataset.mode = "live";
  const sim = Date.now() - truthAt < 1500;
  setText($("source"), sim ? "positions: simulation ground truth" : "positions: odometry aligned at the start line");
  const list = orderNow().map((id) => {
    const r = robot(id), t = r.telemetry || {};
    return { id, role: r.role, color: colorOf(id), pose: r.pose, trail: r.trail, target_lidar_m: t.target_lidar_m, lidar_x_m: r.lidar_x_m, beams_mm: r.beams_mm };
  });
  const drawn = drawingRoute() && !currentRunActive();
  drawMap(canvas, list, { showBeams: $("beams").checked, world, plan: drawn ? drawnPlan() : plan, waypoints: drawn ? drawing.points : null });
  canvas.dataset.waypoints = drawn ? drawing.points.length : 0;
  canvas.dataset.view = JSON.stringify(view);
  canvas.dataset.poses = JSON.stringify(Object.fromEntries(list.filter((r) => r.pose).map((r) => [r.id, r.pose])));
  canvas.dataset.targets = list.filter((r) => r.pose && r.target_lidar_m).length;
  canvas.dataset.beams = $("beams").checked ? list.filter((r) => r.pose && r.beams_mm && r.beams_mm.length).length : 0;
  canvas.dataset.walls = (world.walls || []).length;
  $("follow").setAttribute("aria-pressed", String(view.follow));
}

function drawPlots() {
  if (replay) return;
  const now = Date.now() / 1000;
  gapPlot.update(VIEW_S, now);
  speedPlot.update(VIEW_S, now);
}

$("zoomin").onclick = () => zoom(1.25);
$("zoomout").onclick = () => zoom(1 / 1.25);
$("follow").onclick = () => { view.follow = !view.follow; };
$("fitview").onclick = () => { view.follow = false; fitHall(); };
function fitHall() {
  const pts = (world.walls || []).flatMap(([a, b, c, d]) => [{ x: a, y: b }, { x: c, y: d }]);
  for (const [x, y] of plan || []) pts.push({ x, y });
  pts.push({ x: -2, y: 0 });
  fitTo($("map"), pts);
}

// ---- replay of a finished run on the same map ----
let replay = null;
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
  const run = runs.find((x) => x.id === id);
  $("replaytitle").textContent = `replay of ${run ? runName(run) : id}`;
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
$("replaycompare").onchange = async () => { if (replay) { const id = $("replaycompare").value; replay.compare = id ? await fetchPlayback(id) : null; } };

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
  setText($("source"), `replay: odometry placed at the start line, ${pb.run}`);
  const list = pb.robots.map((r, k) => {
    const s = sampleAt(r.samples, t);
    return { id: r.id, role: k === 0 ? "leader" : "follower", color: colorOf(r.id), pose: s && s.pose, trail: trailUntil(r.samples, t) };
  });
  const canvas = $("map");
  drawMap(canvas, list, { showBeams: false, world, plan });
  canvas.dataset.mode = "replay";
  canvas.dataset.replayT = t.toFixed(2);
  canvas.dataset.poses = JSON.stringify(Object.fromEntries(list.filter((r) => r.pose).map((r) => [r.id, r.pose])));
  drawMarks($("replaymarks"), pb, t);
  // The plots show the run from its start, with a second run's faint when chosen.
  const t0 = Date.now() / 1000 - t;
  for (const r of robots.values()) { r.gap = []; r.target = []; r.speed = []; }
  for (const [k, r] of pb.robots.entries()) {
    const e = robot(r.id);
    e.speed = seriesUntil(r.samples, "speed_mps", t).map(([s, v]) => [t0 + s, v]);
    if (k > 0) e.gap = seriesUntil(r.samples, "gap_m", t).map(([s, v]) => [t0 + s, v]);
  }
  gapPlot.update(Math.max(pb.duration_s, 1), t0 + Math.max(pb.duration_s, 1));
  speedPlot.update(Math.max(pb.duration_s, 1), t0 + Math.max(pb.duration_s, 1));
}

// ---- sign-in: a token in the address's fragment (`/#token=...`, which browsers never send)
// or typed into the form is traded for the session cookie, then taken out of the address bar.
async function signIn(token) {
  const r = await api("/api/login", { method: "POST", body: JSON.stringify({ token }) });
  return r.ok ? r.json() : null;
}
async function whoAmI() { const r = await api("/api/me"); return r.ok ? r.json() : null; }
$("loginform").onsubmit = async (e) => {
  e.preventDefault();
  const who = await signIn($("logintoken").value.trim());
  $("logintoken").value = "";
  if (!who) { $("loginerror").textContent = "That token was refused."; return; }
  location.reload();
};
$("logout").onclick = async () => { await api("/api/logout", { method: "POST" }); location.reload(); };

async function boot() {
  const frag = new URLSearchParams(location.hash.slice(1));
  if (frag.has("token")) {
    const t = frag.get("token");
    history.replaceState(null, "", location.pathname + location.search);
    await signIn(t);
  }
  const who = await whoAmI();
  refreshHealth();
  if (!who) { $("login").hidden = false; $("logintoken").focus(); return; }
  me = who;
  document.body.dataset.role = me.role;
  setText($("whoami"), `${me.name} (${me.role})`);
  for (const el of document.querySelectorAll("[data-needs=operator]")) el.hidden = !may("operator");
  const g = await api("/api/robot");
  if (g.ok) setGeometry(await g.json());
  const w = await api("/api/world");
  if (w.ok) world = await w.json();
  const presets = await loadSchema();
  $("preset").innerHTML = Object.keys(presets).map((n) => `<option>${esc(n)}</option>`).join("");
  $("preset").value = Object.keys(presets).includes("v2") ? "v2" : "thesis";
  wireParams(currentRun);
  await refreshSaved();
  await refreshRuns(); await loadPlan();
  fitHall();
  attach($("map"), drawHooks(() => drawingRoute() && !currentRunActive(), drawChanged));
  teleop.wire(() => ws);
  await refreshRobots(); await refreshEstop(); await refreshAlarms();
  loadParams(currentRun(), true);
  connectLive();
  setInterval(() => loadParams(currentRun(), false), 2000);
  setInterval(refreshRuns, 3000);
  setInterval(refreshHealth, 2000);
  setInterval(refreshRobots, 5000);
  setInterval(refreshAlarms, 2000);
  setInterval(drawTable, 250);
  setInterval(drawLive, 100);
  setInterval(drawPlots, 500);
}
$("runsearch").addEventListener("input", () => renderRuns(runs, runActions));
boot();
