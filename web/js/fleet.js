// Every forklift on the station's VDA 5050 broker (GET /api/fleet): polled while a view shows it,
// drawn on a MapView in its colour with its serial, listed with its state and pause/resume/cancel.
import { get, post } from "./api.js";
import { act, clear, h } from "./ui.js";

/** Poll /api/fleet every ``periodMs`` and hand each answer to ``onData``; returns a stop function. */
export function pollFleet(onData, periodMs = 1000) {
  let stopped = false;
  let timer = null;
  const tick = async () => {
    try { onData(await get("/api/fleet")); } catch { /* a failed poll: the next one tries again */ }
    if (!stopped) timer = setTimeout(tick, periodMs);
  };
  tick();
  return () => { stopped = true; clearTimeout(timer); };
}

/** The other forklifts on the map (the station's own one is drawn from its live state) and every
 *  forklift's serial beside it. ``getOwnPose``: the own forklift's live pose. */
export function fleetOverlay(view, getFleet, getOwnPose) {
  return (ctx) => {
    const fleet = getFleet();
    if (!fleet || !fleet.forklifts) return;
    for (const [serial, f] of Object.entries(fleet.forklifts)) {
      const own = serial === fleet.own_serial;
      const pose = own ? getOwnPose() || f.pose : f.pose;
      if (!pose) continue;
      if (!own) view.robot(ctx, pose, { fill: f.colour, stroke: f.colour, alpha: f.connection === "ONLINE" ? 0.9 : 0.35 });
      view.label(ctx, pose.x, pose.y, serial, { color: "#fff", bg: f.colour, dy: -22, force: true });
    }
  };
}

function summary(f) {
  const s = f.state;
  if (f.connection !== "ONLINE") return f.connection || "no connection state";
  if (!s) return "online, no state yet";
  const parts = [s.paused ? "paused" : s.driving ? "driving" : "standing"];
  if (s.order_id) parts.push(`order ${s.order_id}${s.last_node_id ? ` at ${s.last_node_id}` : ""}`);
  if (s.estop && s.estop !== "NONE") parts.push("e-stop");
  const worst = (s.errors || []).find((e) => e.level === "FATAL" || e.level === "CRITICAL") || (s.errors || [])[0];
  if (worst) parts.push(`${worst.type}`);
  return parts.join(", ");
}

/** Fill ``box`` with one row per forklift: colour, serial, state, and (operators) the buttons. */
export function renderFleet(box, fleet, canDrive) {
  const list = Object.entries(fleet?.forklifts || {});
  if (!fleet?.vda5050) { clear(box, h("div.muted", "VDA 5050 is off (no MQTT broker)")); return; }
  if (!list.length) { clear(box, h("div.muted", "no forklift on the broker yet")); return; }
  clear(box, list.map(([serial, f]) => {
    const online = f.connection === "ONLINE";
    const btn = (what, label) => h(`button.btn.small`, {
      type: "button", disabled: !canDrive || !online, dataset: { fleetAction: what, serial },
      title: canDrive ? `${label} ${serial} (VDA 5050 instant action)` : "needs the operator role",
      onclick: (ev) => act(ev.currentTarget, () => post(`/api/fleet/${encodeURIComponent(serial)}/${what}`),
        `${serial}: ${label.toLowerCase()} sent`),
    }, label);
    return h("div.fleet-row", { dataset: { serial } },
      h("div.row", { style: { justifyContent: "space-between" } },
        h("span", h("i.swatch", { style: { background: f.colour } }), h("b", serial)),
        h("span.fleet-state.muted", summary(f))),
      h("div.row", btn("pause", "Pause"), btn("resume", "Resume"), btn("cancel", "Cancel order")));
  }));
}
