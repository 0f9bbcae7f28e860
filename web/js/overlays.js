// Overlays of the live robot state on a MapView: zones, stations, particles, scan, paths, goal, robot.
const ACTIVE_NAV = ["planning", "following", "recovering", "paused"];
export const DEFAULT_LAYERS = { zones: true, stations: true, particles: true, scan: true, path: true, truth: true };

export function liveOverlay(view, getState, getMap, layers = DEFAULT_LAYERS) {
  return (ctx) => {
    const s = getState();
    const map = getMap();
    if (map && layers.zones) view.zones(ctx, map.zones);
    if (map && layers.stations) view.stations(ctx, map.stations);
    if (!s || !s.pose) return;
    if (layers.particles && s.particles) view.points(ctx, s.particles, "rgba(220,53,69,.55)", 1.3);
    // paths and the goal only while the robot is on its way (the last plan lingers in the state)
    const moving = ACTIVE_NAV.includes(s.navigation?.state);
    if (moving && layers.path && s.global_path) view.polyline(ctx, s.global_path, "rgba(31,111,235,.9)", 3);
    if (moving && layers.path && s.local_path) view.polyline(ctx, s.local_path, "rgba(26,154,90,.95)", 3);
    if (layers.scan && s.scan_points) view.points(ctx, s.scan_points, "#e8590c", 1.8);
    const g = s.navigation?.goal;
    if (g && moving) {
      view.robot(ctx, g, { ghost: true, stroke: "#1a9a5a" });
      view.arrow(ctx, g.x, g.y, g.yaw, 0.6, "#1a9a5a", 3);
    }
    if (layers.truth && s.sim_truth) view.robot(ctx, s.sim_truth, { ghost: true, stroke: "#5c677d" });
    covariance(ctx, view, s);
    view.robot(ctx, s.pose, { fill: s.estop ? "#e03131" : s.localized ? "#f5a623" : "#adb5bd" });
  };
}

/** The 2-sigma position ellipse of the pose estimate. */
function covariance(ctx, view, s) {
  const c = s.covariance;
  if (!c || !c[0]) return;
  const a = c[0][0], b = c[0][1], d = c[1][1];
  const tr = (a + d) / 2;
  const disc = Math.sqrt(Math.max(0, ((a - d) / 2) ** 2 + b * b));
  const l1 = tr + disc, l2 = tr - disc;
  const ang = 0.5 * Math.atan2(2 * b, a - d);
  const r1 = 2 * Math.sqrt(Math.max(l1, 0)), r2 = 2 * Math.sqrt(Math.max(l2, 0));
  if (!(r1 > 0)) return;
  ctx.beginPath();
  ctx.ellipse(s.pose.x, s.pose.y, Math.max(r1, view.px(2)), Math.max(r2, view.px(2)), ang, 0, Math.PI * 2);
  ctx.fillStyle = "rgba(31,111,235,.12)";
  ctx.strokeStyle = "rgba(31,111,235,.6)";
  ctx.lineWidth = view.px(1);
  ctx.fill();
  ctx.stroke();
}

export function legend(h) {
  return h("div.map-legend",
    h("span", h("i", { style: { background: "#f5a623" } }), "robot (estimate)"),
    h("span", h("i", { style: { background: "#5c677d" } }), "ground truth (sim)"),
    h("span", h("i", { style: { background: "#e8590c" } }), "laser scan"),
    h("span", h("i", { style: { background: "#1f6feb" } }), "planned path"),
    h("span", h("i", { style: { background: "#1a9a5a" } }), "goal"),
    h("span", h("i", { style: { background: "#dc3545" } }), "particles"));
}
