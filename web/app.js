// The convoy dashboard: live map and cards from the live WebSocket, run control, run history.
const token = new URLSearchParams(location.search).get("token") || "";
const api = (path, opts = {}) =>
  fetch(path, { ...opts, headers: { "Authorization": `Bearer ${token}`, "Content-Type": "application/json", ...(opts.headers || {}) } });

const robots = new Map(); // id -> {telemetry, online, trail: []}
let currentRun = null;

function say(text) { document.getElementById("message").textContent = text; }

async function estop() {
  const r = await api("/api/estop", { method: "POST" });
  say(r.ok ? "E-STOP sent to every robot" : `E-STOP failed: ${r.status}`);
}
document.getElementById("estop").onclick = estop;
document.addEventListener("keydown", (e) => { if (e.key === "Escape") estop(); });

document.getElementById("create").onclick = async () => {
  const order = document.getElementById("order").value.split(",").map((s) => s.trim()).filter(Boolean);
  const body = { order, route: document.getElementById("route").value, preset: document.getElementById("preset").value };
  const r = await api("/api/runs", { method: "POST", body: JSON.stringify(body) });
  const v = await r.json();
  if (!r.ok) { say(v.error || `error ${r.status}`); return; }
  currentRun = v.id;
  const s = await api(`/api/runs/${v.id}/start`, { method: "POST" });
  say(s.ok ? `run ${v.id} running` : `start failed: ${(await s.json()).error}`);
  refreshRuns();
};
document.getElementById("stop").onclick = async () => {
  if (!currentRun) return;
  const r = await api(`/api/runs/${currentRun}/stop`, { method: "POST" });
  say(r.ok ? `run ${currentRun} stopped` : `stop failed: ${r.status}`);
  refreshRuns();
};

async function refreshRobots() {
  const r = await api("/api/robots");
  if (!r.ok) { document.getElementById("link").textContent = `token refused (${r.status})`; return; }
  for (const x of await r.json()) {
    const e = robots.get(x.id) || { trail: [] };
    e.online = x.online; e.role = x.role;
    robots.set(x.id, e);
  }
  const order = document.getElementById("order");
  if (!order.value) {
    const ids = [...robots.keys()].sort((a, b) => (robots.get(b).role === "leader") - (robots.get(a).role === "leader"));
    order.value = ids.join(",");
  }
  drawCards();
}

async function refreshRuns() {
  const r = await api("/api/runs");
  if (!r.ok) return;
  const list = await r.json();
  const rows = list.map((run) => {
    const dur = run.started_at ? (((run.finished_at || Date.now() / 1000) - run.started_at).toFixed(1) + " s") : "";
    const files = run.order.map((id) => ["full_log.csv", "control_log.csv", "odometry.log"]
      .map((f) => `<a href="/api/runs/${run.id}/robots/${id}/${f}?token=${token}">${id}/${f}</a>`).join(" ")).join(" ");
    return `<tr><td>${run.id}</td><td>${run.state}</td><td>${run.order.join(" → ")}</td><td>${dur}</td>` +
      `<td><a href="/api/runs/${run.id}/logs.zip?token=${token}">logs.zip</a> ${files}</td></tr>`;
  });
  document.getElementById("runlist").innerHTML = rows.join("");
  if (!currentRun && list.length) currentRun = list[0].id;
  // The newest run's order is the best default (the demo prepares one in the thesis order).
  const order = document.getElementById("order");
  if (!order.value && list.length) order.value = list[0].order.join(",");
}

function drawCards() {
  const cards = [...robots.entries()].map(([id, r]) => {
    const t = r.telemetry || {};
    const gap = t.distance_m == null ? "–" : t.distance_m.toFixed(2) + " m";
    return `<div class="card ${r.online ? "" : "offline"}" data-robot="${id}"><b>${id}</b> ${r.role || ""}<br>` +
      `${r.online ? "online" : "offline"} · ${(t.speed_mps || 0).toFixed(2)} m/s<br>` +
      `ahead ${gap} · cluster ${t.cluster_size ?? "–"}<br>${t.state || ""} · params v${t.param_version ?? 0}</div>`;
  });
  document.getElementById("cards").innerHTML = cards.join("");
}

function drawMap() {
  const c = document.getElementById("map"), g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  const scale = 60, ox = c.width / 2, oy = c.height / 2;
  for (const [id, r] of robots) {
    const p = r.pose; if (!p) continue;
    g.strokeStyle = "#99a"; g.beginPath();
    r.trail.forEach((q, i) => { const x = ox + q.x * scale, y = oy - q.y * scale; i ? g.lineTo(x, y) : g.moveTo(x, y); });
    g.stroke();
    g.save(); g.translate(ox + p.x * scale, oy - p.y * scale); g.rotate(-p.heading_rad);
    g.fillStyle = r.role === "leader" ? "#c62" : "#26c";
    g.fillRect(-0.12 * scale, -0.14 * scale, 0.37 * scale, 0.28 * scale);
    g.restore();
    g.fillStyle = "#222"; g.fillText(id, ox + p.x * scale + 8, oy - p.y * scale - 8);
  }
}

function connectLive() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/api/live/ws?token=${token}`);
  ws.onopen = () => { document.getElementById("link").textContent = "live"; };
  ws.onclose = () => { document.getElementById("link").textContent = "reconnecting…"; setTimeout(connectLive, 1000); };
  ws.onmessage = (m) => {
    const v = JSON.parse(m.data);
    if (v.type === "telemetry") {
      const r = robots.get(v.robot) || { trail: [], online: true };
      r.telemetry = v.telemetry; robots.set(v.robot, r);
    } else if (v.type === "truth") {
      document.getElementById("source").textContent = "(positions: simulation ground truth)";
      for (const [id, pose] of Object.entries(v.poses)) {
        const r = robots.get(id) || { trail: [] };
        r.pose = pose; r.trail.push({ x: pose.x, y: pose.y }); if (r.trail.length > 600) r.trail.shift();
        robots.set(id, r);
      }
    } else if (v.type === "robot") {
      refreshRobots();
    } else if (v.type === "run_state" || v.type === "run" || v.type === "estop") {
      refreshRuns();
    }
  };
}

// Parameters: grouped as in thesis.md (perception, speed control, steering).
const GROUPS = {
  "Perception": ["range_min_m", "range_max_m", "cluster_min", "cluster_max", "search_window_deg", "selection", "projection",
    "score_weight_angle", "score_weight_count", "target_half_width_m", "phi_threshold_deg", "phi_gain_turning",
    "phi_gain_straight", "fallback_frames", "estop_half_angle_deg", "estop_range_min_m", "estop_range_max_m"],
  "Speed control": ["desired_distance_m", "controller.b", "controller.a", "controller.scale", "controller.u_min", "controller.u_max"],
  "Steering": ["lookahead_m", "curvature_threshold_deg", "curvature_gain", "wheel_base_m", "delay_frames"],
};
let running = null; // the parameter set the run has now

const getPath = (obj, path) => path.split(".").reduce((o, k) => (o == null ? undefined : o[k]), obj);

function renderParams(current) {
  running = current;
  const form = document.getElementById("paramform");
  form.innerHTML = Object.entries(GROUPS).map(([group, keys]) =>
    `<fieldset><legend>${group}</legend>` + keys.map((k) => {
      const v = getPath(current, k);
      const shown = Array.isArray(v) ? v.join(", ") : v;
      return `<label data-field="${k}">${k}<input name="${k}" value="${shown}" data-running="${shown}"></label>`;
    }).join("") + `</fieldset>`).join("");
  form.querySelectorAll("input").forEach((i) => i.addEventListener("input", () => i.classList.toggle("changed", i.value !== i.dataset.running)));
}

function changedPatch() {
  const patch = {};
  document.querySelectorAll("#paramform input.changed").forEach((i) => {
    const old = getPath(running, i.name);
    let v = i.value.trim();
    if (Array.isArray(old)) v = v.split(",").map((x) => Number(x.trim()));
    else if (typeof old === "number") v = Number(v);
    const [a, b] = i.name.split(".");
    if (b) { patch[a] = patch[a] || {}; patch[a][b] = v; } else patch[a] = v;
  });
  return patch;
}

async function loadParams() {
  if (!currentRun) return;
  document.getElementById("paramrun").textContent = `run ${currentRun}`;
  const r = await api(`/api/runs/${currentRun}/params`);
  if (!r.ok) return;
  const p = await r.json();
  if (!document.querySelector("#paramform input.changed")) renderParams(p.current);
  const last = p.history[p.history.length - 1];
  document.getElementById("acks").innerHTML = last
    ? `v${last.version}: ` + Object.entries(last.acked).map(([id, ok]) => `${id} ${ok ? "✓ acknowledged" : "… waiting"}`).join(" · ")
    : "";
  const sel = document.getElementById("pushto");
  if (sel.options.length === 1) for (const id of robots.keys()) sel.add(new Option(id, id));
}

document.getElementById("push").onclick = async () => {
  document.querySelectorAll(".fielderror").forEach((e) => e.remove());
  const robot = document.getElementById("pushto").value;
  const r = await api(`/api/runs/${currentRun}/params${robot ? `?robot=${robot}` : ""}`, { method: "PUT", body: JSON.stringify(changedPatch()) });
  const v = await r.json();
  if (r.ok) {
    document.getElementById("pushresult").textContent = `pushed as version ${v.version}`;
    document.querySelectorAll("#paramform input.changed").forEach((i) => { i.dataset.running = i.value; i.classList.remove("changed"); });
  } else {
    document.getElementById("pushresult").textContent = v.error;
    const label = document.querySelector(`#paramform label[data-field="${v.field}"]`) || document.querySelector(`#paramform label[data-field^="${v.field}"]`);
    if (label) label.insertAdjacentHTML("beforeend", `<span class="fielderror">${v.error}</span>`);
  }
  loadParams();
};

setInterval(loadParams, 1000);
setInterval(drawCards, 250);
setInterval(drawMap, 100);
refreshRuns().then(refreshRobots); connectLive();
