// The top-down map: oriented footprints, trails, the leader's path, target points, LiDAR beams.

// The robot's geometry as the server defines it (GET /api/robot), set before the first draw;
// nothing is drawn until it is known.
let GEOMETRY = null;

/** Takes the server's robot geometry: {footprint: {rear_m, front_m, half_width_m}, lidar_x_m}. */
export function setGeometry(g) { GEOMETRY = g; }

/** World (x forward, y left) to canvas pixels, fitted to everything that will be drawn. */
function fit(canvas, points) {
  let [x0, x1, y0, y1] = [Infinity, -Infinity, Infinity, -Infinity];
  for (const p of points) { x0 = Math.min(x0, p.x); x1 = Math.max(x1, p.x); y0 = Math.min(y0, p.y); y1 = Math.max(y1, p.y); }
  if (!Number.isFinite(x0)) { x0 = -1.5; x1 = 1.5; y0 = -1.5; y1 = 1.5; }
  const minSpan = 4, pad = 0.6;
  const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
  const w = Math.max(x1 - x0 + 2 * pad, minSpan), h = Math.max(y1 - y0 + 2 * pad, minSpan);
  const scale = Math.min(canvas.width / w, canvas.height / h);
  return { scale, px: (p) => [canvas.width / 2 + (p.x - cx) * scale, canvas.height / 2 - (p.y - cy) * scale] };
}

const transform = (pose, x, y) => {
  const c = Math.cos(pose.heading_rad), s = Math.sin(pose.heading_rad);
  return { x: pose.x + c * x - s * y, y: pose.y + s * x + c * y };
};

function polyline(g, view, pts) {
  g.beginPath();
  pts.forEach((q, i) => { const [x, y] = view.px(q); i ? g.lineTo(x, y) : g.moveTo(x, y); });
  g.stroke();
}

/**
 * Draws the convoy. `robots` is a list of {id, role, color, pose, trail, target_lidar_m,
 * lidar_x_m, beams_mm}; poses in one world frame.
 */
export function drawMap(canvas, robots, { showBeams }) {
  const g = canvas.getContext("2d");
  g.clearRect(0, 0, canvas.width, canvas.height);
  if (!GEOMETRY) return;
  const BODY = { rear: GEOMETRY.footprint.rear_m, front: GEOMETRY.footprint.front_m, half: GEOMETRY.footprint.half_width_m };
  const all = robots.flatMap((r) => (r.pose ? [r.pose, ...r.trail] : r.trail));
  const view = fit(canvas, all);
  // A 1 m grid.
  g.strokeStyle = "#eee"; g.lineWidth = 1;
  const [gx0, gy0] = [Math.floor(Math.min(...all.map((p) => p.x), 0)) - 3, Math.floor(Math.min(...all.map((p) => p.y), 0)) - 3];
  for (let k = 0; k < 40; k++) {
    polyline(g, view, [{ x: gx0 + k, y: gy0 - 40 }, { x: gx0 + k, y: gy0 + 80 }]);
    polyline(g, view, [{ x: gx0 - 40, y: gy0 + k }, { x: gx0 + 80, y: gy0 + k }]);
  }
  for (const r of robots) {
    // The leader's trail is the path everyone should be on.
    g.strokeStyle = r.role === "leader" ? "#e0a060" : r.color + "88";
    g.lineWidth = r.role === "leader" ? 4 : 1.5;
    polyline(g, view, r.trail);
  }
  g.lineWidth = 1;
  for (const r of robots) {
    const p = r.pose; if (!p) continue;
    const lidar = transform(p, r.lidar_x_m ?? GEOMETRY.lidar_x_m, 0);
    if (showBeams && r.beams_mm) {
      g.fillStyle = r.color + "99";
      for (const [bx, by] of r.beams_mm) {
        const [x, y] = view.px(transform(p, (r.lidar_x_m ?? GEOMETRY.lidar_x_m) + bx / 1000, by / 1000));
        g.fillRect(x - 1, y - 1, 2, 2);
      }
    }
    if (r.target_lidar_m) {
      const t = transform(p, (r.lidar_x_m ?? GEOMETRY.lidar_x_m) + r.target_lidar_m.x, r.target_lidar_m.y);
      g.strokeStyle = r.color; g.setLineDash([4, 3]); polyline(g, view, [lidar, t]); g.setLineDash([]);
      const [tx, ty] = view.px(t);
      g.beginPath(); g.arc(tx, ty, 4, 0, 2 * Math.PI); g.stroke();
    }
    const corners = [[-BODY.rear, -BODY.half], [BODY.front, -BODY.half], [BODY.front + 0.05, 0], [BODY.front, BODY.half], [-BODY.rear, BODY.half]]
      .map(([x, y]) => transform(p, x, y));
    g.fillStyle = r.color; g.beginPath();
    corners.forEach((c, i) => { const [x, y] = view.px(c); i ? g.lineTo(x, y) : g.moveTo(x, y); });
    g.closePath(); g.fill();
    const [lx, ly] = view.px(p);
    g.fillStyle = "#222"; g.font = "12px system-ui"; g.fillText(r.id, lx + 10, ly - 10);
  }
  g.fillStyle = "#666"; g.font = "11px system-ui";
  g.fillText(`1 m grid · ${view.scale.toFixed(0)} px/m`, 8, canvas.height - 8);
}
