// Runs: human names (start time and order), a search, downloads, and the analysis of one run
// or two side by side with grouped column headers.
import { api, $, esc, q, stamp, errorText, COLORS } from "./util.js";
import { positionPlot } from "./plot.js";

/** "Dec 18 19:20:31 · smr11 › smr8 › smr15 › smr6": when it started (or was made) and who. */
export const runName = (run) => `${stamp(run.started_at || run.created_at)} · ${run.order.join(" › ")}`;

function duration(run) {
  if (!run.started_at) return "";
  return `${((run.finished_at || Date.now() / 1000) - run.started_at).toFixed(1)} s`;
}

/** The downloads of a run's record, saying whether it is whole: complete, or what is still
 * missing, with links that wait for the rest (`?wait=20`). */
function records(run, base) {
  const rec = run.records || { state: "arriving", text: "unknown" };
  if (rec.state === "complete") {
    return `<a class="zip" href="${base}/logs.zip" download>logs.zip</a> <a href="${base}/run.mcap" download>run.mcap</a> `;
  }
  return `<span class="records rec-${esc(rec.state)}" title="the downloads hold what is stored so far">records ${esc(rec.text)}</span><br>` +
    `<a class="zip" href="${base}/logs.zip" download>logs.zip so far</a> <a href="${base}/run.mcap" download>run.mcap so far</a> · ` +
    `<a class="zipwait" href="${base}/logs.zip?wait=20" download title="held until the record is complete, 20 s at most">logs.zip when complete</a> `;
}

/** The runs table, filtered by the search box; `actions` wires the buttons. */
export function renderRuns(runs, { onAnalyze, onReplay, onSaveRoute }) {
  const needle = $("runsearch").value.trim().toLowerCase();
  const shown = runs.filter((r) => !needle || [runName(r), r.id, r.state, r.preset].join(" ").toLowerCase().includes(needle));
  const picked = new Set([...document.querySelectorAll("#runlist input.pick:checked")].map((i) => i.value));
  $("runlist").innerHTML = shown.map((run) => {
    const base = `/api/runs/${q(run.id)}`;
    const files = `<details><summary>each robot's files</summary>` + run.order.map((id) => `<div class="files">${esc(id)}: ` +
      ["full_log.csv", "control_log.csv", "odometry.log"].map((f) => `<a href="${base}/robots/${q(id)}/${f}" download>${f}</a>`).join(" ") + "</div>").join("") + "</details>";
    const over = run.started_at && ["finished", "aborted"].includes(run.state);
    return `<tr data-run="${esc(run.id)}" data-state="${esc(run.state)}">` +
      `<td>${run.started_at ? `<input type="checkbox" class="pick" value="${esc(run.id)}" aria-label="compare ${esc(runName(run))}"${picked.has(run.id) ? " checked" : ""}>` : ""}</td>` +
      `<td><span class="runname">${esc(runName(run))}</span><br><small>${esc(run.id)} · ${run.route === "thesis" ? "thesis route" : run.route === "hand" ? "driven by hand" : "custom route"} · ${esc(run.preset)}</small></td>` +
      `<td><span class="badge st-${esc(run.state)}">${esc(run.state)}</span></td><td>${duration(run)}</td>` +
      `<td>${records(run, base)}<a href="${base}/events.jsonl" download>events.jsonl</a>${files}</td>` +
      `<td>${run.started_at ? `<button class="analyze" data-run="${esc(run.id)}">analysis</button>` : ""}${over ? ` <button class="replay" data-run="${esc(run.id)}">replay</button>` : ""}` +
      `${over && run.route === "hand" ? ` <button class="saveroute" data-run="${esc(run.id)}" title="the path the leader was driven, as a route the leader can drive alone">save as route</button>` : ""}</td></tr>`;
  }).join("") || `<tr><td colspan="6">no run${needle ? " matches" : " yet"}</td></tr>`;
  document.querySelectorAll("#runlist button.analyze").forEach((b) => { b.onclick = () => onAnalyze([b.dataset.run]); });
  document.querySelectorAll("#runlist button.replay").forEach((b) => { b.onclick = () => onReplay(b.dataset.run); });
  document.querySelectorAll("#runlist button.saveroute").forEach((b) => { b.onclick = () => onSaveRoute(b.dataset.run); });
  const compare = () => [...document.querySelectorAll("#runlist input.pick:checked")].map((i) => i.value);
  $("compare").disabled = compare().length !== 2;
  document.querySelectorAll("#runlist input.pick").forEach((i) => { i.onchange = () => { $("compare").disabled = compare().length !== 2; }; });
  $("compare").onclick = () => onAnalyze(compare());
}

const n3 = (x) => (x == null ? "–" : x.toFixed(3));

function table(runLabel, report, k) {
  const f = report.followers;
  return `<div class="analysisrun"><h4>${esc(runLabel)}</h4><div class="scroll"><table class="analysistable" id="analysistable${k ? k : ""}">` +
    `<thead><tr><th rowspan="2">position</th><th rowspan="2">robot</th><th colspan="3" scope="colgroup">cross-track (m)</th>` +
    `<th colspan="3" scope="colgroup">thesis metric (m)</th><th rowspan="2">gap mean (m)</th><th rowspan="2">steady e0 (m)</th><th colspan="2" scope="colgroup">frames</th></tr>` +
    `<tr><th>mean</th><th>p95</th><th>max</th><th>mean</th><th>median</th><th>max</th><th>fallback</th><th>lost</th></tr></thead><tbody>` +
    f.map((x) => `<tr><td>${x.position}</td><td>${esc(x.robot)}</td><td>${n3(x.cross_track_m.mean)}</td><td>${n3(x.cross_track_m.p95)}</td>` +
      `<td>${n3(x.cross_track_m.max)}</td><td>${n3(x.thesis_metric_m.mean)}</td><td>${n3(x.thesis_metric_m.median)}</td>` +
      `<td>${n3(x.thesis_metric_m.max)}</td><td>${n3(x.gap_m.mean)}</td><td>${n3(x.e0_m.steady_mean)}</td><td>${x.fallback_frames}</td><td>${x.lost_frames}</td></tr>`).join("") +
    `</tbody></table></div></div>`;
}

/** The analysis of one run, or of two side by side. */
export async function showAnalysis(ids, runs) {
  const out = $("analysis");
  out.innerHTML = `analysing ${ids.length === 2 ? "two runs" : "the run"}…`;
  const results = [];
  for (const id of ids) {
    const r = await api(`/api/runs/${q(id)}/analysis`);
    if (!r.ok) { out.textContent = `analysis of ${id} failed: ${await errorText(r)}`; return; }
    results.push({ id, ...(await r.json()) });
  }
  const label = (id) => { const run = runs.find((x) => x.id === id); return run ? runName(run) : id; };
  out.innerHTML = `<h3>${ids.length === 2 ? "Two runs compared" : "Analysis"}</h3><div class="side-by-side">` +
    results.map((x, k) => table(`${label(x.id)} (positions: ${x.source})`, x.report, ids.length === 2 ? k + 1 : 0)).join("") +
    `</div><p>Metres. The thesis metric compares index-resampled tracks (docs/thesis.md section 8); cross-track is the distance to the leader's path.</p><div id="positionplot"></div>`;
  out.dataset.runs = ids.join(",");
  positionPlot($("positionplot"), results.flatMap((x, k) => [
    { label: `cross-track mean${ids.length === 2 ? ` (${k ? "B" : "A"})` : ""}`, color: COLORS[1 + 2 * k], values: x.report.followers.map((f) => f.cross_track_m.mean) },
    { label: `thesis metric mean${ids.length === 2 ? ` (${k ? "B" : "A"})` : ""}`, color: COLORS[2 * k], values: x.report.followers.map((f) => f.thesis_metric_m.mean) },
  ]), { ylabel: "error (m)" });
}
