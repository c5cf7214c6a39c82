// Replay of a finished run on the live map: the run's tracks at a time, its timeline marks.

const MARK_COLORS = { params: "#2471a3", estop: "#c0392b", fallback: "#d68910", lost: "#8e44ad" };

/** Index of the last sample at or before `t` (0 when before the first). */
function before(samples, t) {
  let lo = 0, hi = samples.length - 1;
  if (hi < 0 || samples[0].t_s >= t) return 0;
  while (lo < hi) { const mid = (lo + hi + 1) >> 1; if (samples[mid].t_s <= t) lo = mid; else hi = mid - 1; }
  return lo;
}

/** A robot's sample at time `t`, its pose interpolated; null without samples. */
export function sampleAt(samples, t) {
  if (!samples.length) return null;
  const i = before(samples, t), a = samples[i], b = samples[Math.min(i + 1, samples.length - 1)];
  const f = b.t_s > a.t_s ? Math.min(1, Math.max(0, (t - a.t_s) / (b.t_s - a.t_s))) : 0;
  let dh = b.pose.heading_rad - a.pose.heading_rad;
  dh = Math.atan2(Math.sin(dh), Math.cos(dh));
  return { ...a, pose: { x: a.pose.x + (b.pose.x - a.pose.x) * f, y: a.pose.y + (b.pose.y - a.pose.y) * f, heading_rad: a.pose.heading_rad + dh * f } };
}

/** The positions driven up to `t`. */
export function trailUntil(samples, t) {
  return samples.slice(0, before(samples, t) + 1).map((s) => ({ x: s.pose.x, y: s.pose.y }));
}

/** `[[t_s, value]]` of `key` (gap_m or speed_mps) up to `t`, nulls left out. */
export function seriesUntil(samples, key, t) {
  return samples.filter((s) => s.t_s <= t && s[key] != null).map((s) => [s.t_s, s[key]]);
}

/** The timeline: a tick per marker (colour by kind), the play head at `t`. */
export function drawMarks(canvas, playback, t) {
  const g = canvas.getContext("2d");
  g.clearRect(0, 0, canvas.width, canvas.height);
  const d = Math.max(playback.duration_s, 1e-3);
  const x = (s) => (s / d) * (canvas.width - 2) + 1;
  for (const m of playback.markers) {
    g.fillStyle = MARK_COLORS[m.kind] || "#555";
    g.fillRect(x(m.t_s) - 1, 2, 2, canvas.height - 4);
  }
  g.fillStyle = "#000"; g.fillRect(x(t) - 1, 0, 2, canvas.height);
}

/** The markers' legend and list as HTML-safe text lines. */
export function markerLines(playback) {
  return playback.markers.map((m) => `${m.t_s.toFixed(1)} s · ${m.label}`);
}
