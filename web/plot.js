// Plots on uPlot (vendored in web/vendor/uplot, MIT): live time series with a time axis, a
// cursor whose values show in the legend, drag-to-zoom (double-click resets), the target gap
// as dashed lines, and vertical markers where parameters changed or an e-stop happened; and
// values against convoy position for the analysis.
import uPlot from "./vendor/uplot/uPlot.esm.js";

const MARK_COLORS = { params: "#0d47a1", estop: "#b71c1c" };

/** Draws the markers ([{t_s, kind}]) as vertical lines across the plot. */
function markerHook(getMarks) {
  return (u) => {
    const g = u.ctx, { top, height } = u.bbox;
    for (const m of getMarks()) {
      const x = Math.round(u.valToPos(m.t_s, "x", true));
      if (x < u.bbox.left || x > u.bbox.left + u.bbox.width) continue;
      g.save(); g.strokeStyle = MARK_COLORS[m.kind] || "#555"; g.lineWidth = 2 * devicePixelRatio;
      g.setLineDash(m.kind === "estop" ? [] : [6, 4]);
      g.beginPath(); g.moveTo(x, top); g.lineTo(x, top + height); g.stroke(); g.restore();
    }
  };
}

/**
 * The y range: at least `[lo, hi]` (a quantity's sensible span, so a plot of zeros does not
 * autoscale to nonsense), widened to the data where the data leave it.
 */
export function floorRange([lo, hi]) {
  return (u, min, max) => [
    min == null || !Number.isFinite(min) ? lo : Math.min(lo, min),
    max == null || !Number.isFinite(max) ? hi : Math.max(hi, max),
  ];
}

/**
 * A live time-series plot in `el`. `series()` gives [{label, color, dash, points: [[t_s, v]]}];
 * `marks()` the markers; `floor` the y span always shown. Call `update(window_s, now_s)` to
 * redraw with the newest data.
 */
export function timePlot(el, { ylabel, series, marks, floor = [0, 1] }) {
  let plot = null, labels = "";
  const width = () => Math.max(260, el.clientWidth || 320);
  function build(list) {
    if (plot) plot.destroy();
    el.innerHTML = "";
    plot = new uPlot({
      width: width(), height: 240,
      scales: { x: { time: true }, y: { range: floorRange(floor) } },
      axes: [{ label: "time" }, { label: ylabel, size: 56 }],
      cursor: { drag: { x: true, y: false } },
      legend: { live: true },
      series: [{ label: "time", value: "{HH}:{mm}:{ss}" }, ...list.map((s) => ({
        label: s.label, stroke: s.color, width: s.dash ? 1.5 : 2, dash: s.dash ? [6, 4] : undefined,
        value: (u, v) => (v == null ? "–" : v.toFixed(3)), spanGaps: true,
      }))],
      hooks: { draw: [markerHook(marks)], setSelect: [(u) => { if (u.select.width > 0) zoomed = true; }] },
    }, [[]], el);
    labels = list.map((s) => s.label).join("|");
  }
  // A drag zooms in and holds the view; a double-click goes back to following the newest data.
  let zoomed = false;
  el.addEventListener("dblclick", () => { zoomed = false; });
  return {
    update(window_s, now_s) {
      const list = series();
      if (!plot || list.map((s) => s.label).join("|") !== labels) build(list);
      if (plot.width !== width()) plot.setSize({ width: width(), height: 240 });
      const tables = list.map((s) => [s.points.map((p) => p[0]), s.points.map((p) => p[1])]);
      const data = tables.length ? uPlot.join(tables) : [[]];
      plot.setData(data, false);
      // The view follows the data: the last `window_s`, or from the oldest point when there
      // is less (no minute of empty axis before a run's first seconds).
      const oldest = Math.min(...list.filter((s) => s.points.length).map((s) => s.points[0][0]));
      if (!zoomed && now_s) {
        const from = Number.isFinite(oldest) ? Math.max(now_s - window_s, Math.min(oldest, now_s - 1)) : now_s - window_s;
        plot.setScale("x", { min: from, max: now_s });
      }
      const y = plot.scales.y, x = plot.scales.x;
      el.dataset.yrange = JSON.stringify([y.min, y.max]);
      el.dataset.xspan = String((x.max ?? 0) - (x.min ?? 0));
    },
    get plot() { return plot; },
  };
}

/** Values against convoy position: `series` [{label, color, values: [per position]}]. */
export function positionPlot(el, series, { ylabel }) {
  el.innerHTML = "";
  const n = Math.max(1, ...series.map((s) => s.values.length));
  const x = Array.from({ length: n }, (_, i) => i + 1);
  const width = () => Math.max(240, Math.min(560, el.clientWidth || 520));
  const u = new uPlot({
    width: width(), height: 220,
    scales: { x: { time: false, range: [0.5, n + 0.5] } },
    axes: [{ label: "convoy position (1 = first follower)", values: (u, ticks) => ticks.map((t) => (Number.isInteger(t) ? t : "")) }, { label: ylabel, size: 56 }],
    series: [{ label: "position" }, ...series.map((s) => ({ label: s.label, stroke: s.color, width: 2, points: { size: 8 } }))],
  }, [x, ...series.map((s) => s.values)], el);
  // Follows the page's width (a phone turned, a window resized).
  new ResizeObserver(() => { if (u.width !== width()) u.setSize({ width: width(), height: 220 }); }).observe(el);
  return u;
}
