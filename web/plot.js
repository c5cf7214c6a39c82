// Small canvas plots: time series per robot, and values against convoy position.

function frame(canvas, { x0, x1, y0, y1, xlabel, ylabel }) {
  const g = canvas.getContext("2d");
  g.clearRect(0, 0, canvas.width, canvas.height);
  const m = { l: 44, r: 8, t: 8, b: 26 };
  const W = canvas.width - m.l - m.r, H = canvas.height - m.t - m.b;
  const sx = (x) => m.l + ((x - x0) / (x1 - x0 || 1)) * W;
  const sy = (y) => m.t + H - ((y - y0) / (y1 - y0 || 1)) * H;
  g.strokeStyle = "#999"; g.strokeRect(m.l, m.t, W, H);
  g.fillStyle = "#444"; g.font = "11px system-ui";
  for (let k = 0; k <= 4; k++) {
    const y = y0 + ((y1 - y0) * k) / 4;
    g.fillText(y.toFixed(2), 2, sy(y) + 4);
    g.strokeStyle = "#eee"; g.beginPath(); g.moveTo(m.l, sy(y)); g.lineTo(m.l + W, sy(y)); g.stroke();
  }
  g.fillText(xlabel, m.l, canvas.height - 6);
  g.fillText(ylabel, m.l + 4, m.t + 12);
  return { g, sx, sy };
}

/** `series`: [{label, color, points: [[t_s, value], ...]}] over the last `window_s` seconds. */
export function drawSeries(canvas, series, { ylabel, window_s, now_s, xlabel }) {
  const vals = series.flatMap((s) => s.points.map((p) => p[1]));
  const y0 = Math.min(0, ...vals), y1 = Math.max(0.1, ...vals) * 1.1;
  const { g, sx, sy } = frame(canvas, { x0: now_s - window_s, x1: now_s, y0, y1, xlabel: xlabel ?? `last ${window_s} s`, ylabel });
  series.forEach((s, i) => {
    g.strokeStyle = s.color; g.lineWidth = 1.5; g.beginPath();
    s.points.forEach(([t, v], k) => (k ? g.lineTo(sx(t), sy(v)) : g.moveTo(sx(t), sy(v))));
    g.stroke(); g.lineWidth = 1;
    g.fillStyle = s.color; g.fillText(s.label, canvas.width - 60, 20 + 13 * i);
  });
}

/** `series`: [{label, color, values: [per position 1..n]}] as lines with markers. */
export function drawByPosition(canvas, series, { ylabel }) {
  const n = Math.max(1, ...series.map((s) => s.values.length));
  const vals = series.flatMap((s) => s.values);
  const { g, sx, sy } = frame(canvas, { x0: 0.5, x1: n + 0.5, y0: 0, y1: Math.max(0.05, ...vals) * 1.15, xlabel: "convoy position (1 = first follower)", ylabel });
  for (let k = 1; k <= n; k++) g.fillText(String(k), sx(k) - 3, canvas.height - 14);
  series.forEach((s, i) => {
    g.strokeStyle = s.color; g.fillStyle = s.color; g.beginPath();
    s.values.forEach((v, k) => (k ? g.lineTo(sx(k + 1), sy(v)) : g.moveTo(sx(k + 1), sy(v))));
    g.stroke();
    s.values.forEach((v, k) => g.fillRect(sx(k + 1) - 3, sy(v) - 3, 6, 6));
    g.fillText(s.label, canvas.width - 150, 20 + 13 * i);
  });
}
