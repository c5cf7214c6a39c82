// The parameter form, built from the server's one description of FollowerParams
// (GET /api/params/schema: names, groups, units, ranges, meaning, which preset uses what; no
// list of fields is kept here): only the fields the run's preset uses (the rest behind "show
// all"), checks before a push in the server's words, every version with a diff between any
// two, and a parameter file exported and imported (JSON).
import { api, $, esc, q, clock } from "./util.js";

let schema = null; // {groups, fields, used_by_preset}
let running = null; // the set the run has now
let history = [];
let presetName = "";
let paramsRun = null;
let paramsVersion = -1;
let presets = {};

const getPath = (obj, path) => path.split(".").reduce((o, k) => (o == null ? undefined : o[k]), obj);
const shown = (v) => (Array.isArray(v) ? v.join(", ") : v === undefined ? "" : String(v));
const unit = (f) => (f.unit ? ` ${f.unit}` : "");

/** "[0, 5] s", as the server writes a range. */
export function rangeText(f) {
  if (f.min == null || f.max == null) return f.kind === "choice" ? f.choices.join(" | ") : f.kind === "numbers" ? "list of numbers" : "";
  return `${f.min_exclusive ? "(" : "["}${f.min}, ${f.max}]${unit(f)}`;
}

/** The same message the server gives for a value out of range, or null when it is fine. */
export function checkField(f, raw) {
  if (f.kind === "number" || f.kind === "integer") {
    const v = Number(raw);
    if (raw.trim() === "" || !Number.isFinite(v)) return `${f.name}: must be a finite number`;
    if (f.kind === "integer" && !Number.isInteger(v)) return `${f.name}: must be a whole number`;
    const low = f.min != null && (v < f.min || (f.min_exclusive && v === f.min));
    if (low || (f.max != null && v > f.max)) return `${f.name}: ${v} is outside ${rangeText(f)}`;
  } else if (f.kind === "choice" && !f.choices.includes(raw)) return `${f.name}: one of ${f.choices.join(", ")}`;
  else if (f.kind === "numbers" && raw.split(",").some((x) => !Number.isFinite(Number(x.trim())) || x.trim() === "")) return `${f.name}: numbers separated by commas`;
  return null;
}

export async function loadSchema() {
  const r = await api("/api/params/schema");
  if (r.ok) schema = await r.json();
  const p = await api("/api/presets");
  if (p.ok) presets = await p.json();
  return presets;
}

function input(f, v) {
  const common = `name="${esc(f.name)}" id="p-${esc(f.name)}" data-running="${esc(v)}" aria-describedby="d-${esc(f.name)}"`;
  if (f.kind === "choice") {
    return `<select ${common}>${f.choices.map((c) => `<option${c === v ? " selected" : ""}>${esc(c)}</option>`).join("")}</select>`;
  }
  if (f.kind === "numbers") return `<input ${common} value="${esc(v)}" inputmode="decimal" class="wide">`;
  const step = f.kind === "integer" ? "1" : "any";
  const lim = `${f.min != null ? ` min="${f.min}"` : ""}${f.max != null ? ` max="${f.max}"` : ""}`;
  return `<input type="number" step="${step}"${lim} ${common} value="${esc(v)}">`;
}

function render(current) {
  running = current;
  const all = $("showall").checked;
  const used = new Set((schema.used_by_preset || {})[presetName] || schema.fields.map((f) => f.name));
  $("paramform").innerHTML = schema.groups.map((g) => {
    const fields = schema.fields.filter((f) => f.group === g.id && getPath(current, f.name) !== undefined && (all || used.has(f.name)));
    if (!fields.length) return "";
    return `<fieldset><legend>${esc(g.title)}</legend>` + fields.map((f) => {
      const v = shown(getPath(current, f.name));
      return `<div class="field${used.has(f.name) ? "" : " unused"}" data-field="${esc(f.name)}">` +
        `<label for="p-${esc(f.name)}">${esc(f.name)}</label>${input(f, v)}` +
        `<span class="unit">${esc(f.unit)}</span>` +
        `<small id="d-${esc(f.name)}" class="hint">${esc(rangeText(f))} · ${esc(f.description)}${used.has(f.name) ? "" : " (not read by this preset)"}</small></div>`;
    }).join("") + `</fieldset>`;
  }).join("");
  $("paramform").querySelectorAll("input, select").forEach((i) => i.addEventListener("input", () => {
    i.classList.toggle("changed", i.value.trim() !== i.dataset.running);
    const f = schema.fields.find((x) => x.name === i.name);
    const div = i.closest(".field");
    div.querySelectorAll(".fielderror").forEach((e) => e.remove());
    const bad = checkField(f, i.value);
    if (bad) div.insertAdjacentHTML("beforeend", `<span class="fielderror" role="alert">${esc(bad)}</span>`);
  }));
}

/** The edited fields as a partial FollowerParams; null with the first problem when invalid. */
function changedPatch() {
  const patch = {};
  for (const i of document.querySelectorAll("#paramform .changed")) {
    const f = schema.fields.find((x) => x.name === i.name);
    const bad = checkField(f, i.value);
    if (bad) return { bad, field: f.name };
    let v = i.value.trim();
    if (f.kind === "numbers") v = v.split(",").map((x) => Number(x.trim()));
    else if (f.kind === "number" || f.kind === "integer") v = Number(v);
    const [a, b] = f.name.split(".");
    if (b) { patch[a] = patch[a] || {}; patch[a][b] = v; } else patch[a] = v;
  }
  return { patch };
}

function fieldError(field, text) {
  const div = document.querySelector(`#paramform .field[data-field="${CSS.escape(field)}"]`) ||
    document.querySelector(`#paramform .field[data-field^="${CSS.escape(field.split(".")[0])}"]`);
  if (div) div.insertAdjacentHTML("beforeend", `<span class="fielderror" role="alert">${esc(text)}</span>`);
}

/** Every field whose value differs between two sets. */
function diffRows(a, b) {
  return schema.fields.map((f) => [f, shown(getPath(a, f.name)), shown(getPath(b, f.name))]).filter(([, x, y]) => x !== y);
}

function renderHistory() {
  const opts = history.map((v) => `<option value="${v.version}">v${v.version} · ${clock(v.created_at)}${v.robot ? ` · ${esc(v.robot)}` : ""}</option>`).join("");
  for (const [id, pick] of [["diffa", history.length - 2], ["diffb", history.length - 1]]) {
    const sel = $(id), keep = sel.value;
    sel.innerHTML = opts;
    sel.value = keep && history.some((v) => String(v.version) === keep) ? keep : String((history[Math.max(0, pick)] || {}).version ?? "");
  }
  $("versions").innerHTML = history.slice().reverse().map((v) => `<li>v${v.version} at ${clock(v.created_at)} to ${v.robot ? esc(v.robot) : "all"}: ` +
    Object.entries(v.acked).map(([r, ok]) => `<span class="ack ${ok ? "ok" : "wait"}" data-robot="${esc(r)}" data-acked="${ok}">${esc(r)} ${ok ? "✓" : "…"}</span>`).join(" ") + "</li>").join("");
  renderDiff();
}

function renderDiff() {
  const a = history.find((v) => String(v.version) === $("diffa").value), b = history.find((v) => String(v.version) === $("diffb").value);
  if (!a || !b) { $("diff").innerHTML = ""; return; }
  const rows = diffRows(a.params, b.params);
  $("diff").innerHTML = rows.length
    ? `<div class="scroll"><table id="difftable"><thead><tr><th>field</th><th>v${a.version}</th><th>v${b.version}</th></tr></thead><tbody>` +
      rows.map(([f, x, y]) => `<tr data-field="${esc(f.name)}"><td>${esc(f.name)}</td><td>${esc(x)}${unit(f)}</td><td>${esc(y)}${unit(f)}</td></tr>`).join("") + "</tbody></table></div>"
    : `<p>v${a.version} and v${b.version} are the same.</p>`;
}

/** Fetches the run's parameters; re-renders the form only when they changed and nobody is editing. */
export async function loadParams(id, force) {
  if (!id || !schema) return;
  const r = await api(`/api/runs/${q(id)}/params`);
  if (!r.ok) return;
  const p = await r.json();
  presetName = p.preset;
  history = p.history;
  $("paramrun").textContent = `run ${id} · preset ${p.preset}`;
  const last = history[history.length - 1];
  const version = last ? last.version : 0;
  const editing = document.querySelector("#paramform .changed") || $("paramform").contains(document.activeElement);
  if (force || paramsRun !== id || (version !== paramsVersion && !editing)) { render(p.current); paramsVersion = version; }
  paramsRun = id;
  renderHistory();
  $("acks").innerHTML = last ? `<b>v${last.version}</b>${last.robot ? ` (to ${esc(last.robot)})` : " (to all)"}: ` + Object.entries(last.acked)
    .map(([rid, ok]) => `<span class="ack ${ok ? "ok" : "wait"}" data-robot="${esc(rid)}" data-acked="${ok}">${esc(rid)} ${ok ? "✓ acknowledged" : "… waiting"}</span>`).join(" ") : "";
}

/** The target gap a follower holds at `speed`: d0 + h v for v2, the fixed gap otherwise. */
export function targetGap(speed) {
  if (!running) return null;
  const h = running.v2 ? running.v2.time_headway_s : 0;
  return running.desired_distance_m + h * Math.max(0, speed || 0);
}

/** When each version was made, for the plots' markers. */
export const versionTimes = () => history.filter((v) => v.version > 1).map((v) => v.created_at);

export function wire(currentRun) {
  $("showall").onchange = () => { if (running) render(running); };
  $("diffa").onchange = renderDiff;
  $("diffb").onchange = renderDiff;
  $("revert").onclick = () => { if (running) render(running); };
  $("push").onclick = async () => {
    document.querySelectorAll("#paramform .fielderror").forEach((e) => e.remove());
    const id = currentRun();
    if (!id) { $("pushresult").textContent = "no run: create one first"; return; }
    const { patch, bad, field } = changedPatch();
    if (bad) { $("pushresult").textContent = bad; fieldError(field, bad); return; }
    if (!Object.keys(patch).length) { $("pushresult").textContent = "nothing changed"; return; }
    const robotId = $("pushto").value;
    const r = await api(`/api/runs/${q(id)}/params${robotId ? `?robot=${q(robotId)}` : ""}`, { method: "PUT", body: JSON.stringify(patch) });
    const v = await r.json().catch(() => ({ error: `HTTP ${r.status}` }));
    if (r.ok) { $("pushresult").textContent = `pushed as version ${v.version}`; await loadParams(id, true); } else { $("pushresult").textContent = v.error; fieldError(v.field || "", v.error); }
  };
  $("export").onclick = () => {
    if (!running) return;
    const blob = new Blob([JSON.stringify(running, null, 2) + "\n"], { type: "application/json" });
    const a = document.createElement("a");
    a.href = URL.createObjectURL(blob);
    a.download = `params-${paramsRun}-v${paramsVersion}.json`;
    document.body.append(a); a.click(); a.remove();
    setTimeout(() => URL.revokeObjectURL(a.href), 1000);
    $("pushresult").textContent = `exported v${paramsVersion} as ${a.download}`;
  };
  $("import").onchange = async () => {
    const file = $("import").files[0];
    if (!file) return;
    let set;
    try { set = JSON.parse(await file.text()); } catch (e) { $("pushresult").textContent = `${file.name}: not JSON (${e.message})`; return; }
    if (!set || typeof set !== "object" || Array.isArray(set)) { $("pushresult").textContent = `${file.name}: not a parameter set`; return; }
    let n = 0;
    const unknown = [], hidden = [];
    const walk = (o, prefix) => Object.entries(o).forEach(([k, v]) => {
      const name = prefix ? `${prefix}.${k}` : k;
      if (v && typeof v === "object" && !Array.isArray(v)) { walk(v, name); return; }
      const i = document.querySelector(`#paramform [name="${CSS.escape(name)}"]`);
      if (!schema.fields.some((f) => f.name === name)) { unknown.push(name); return; }
      if (!i) { if (shown(getPath(running, name)) !== shown(v)) hidden.push(name); return; }
      if (i.value !== shown(v)) { i.value = shown(v); i.dispatchEvent(new Event("input")); n += 1; }
    });
    walk(set, "");
    $("import").value = "";
    $("pushresult").textContent = `${file.name}: ${n} field(s) differ from the running set; review and push` + (unknown.length ? `; unknown fields ignored: ${unknown.join(", ")}` : "") +
      (hidden.length ? `; differing but not shown (tick "show all fields" and import again): ${hidden.join(", ")}` : "");
  };
}
