// Live map: the map, the robot footprint, scan, paths, goals and stations; pan/zoom;
// RViz-style "2D Pose Estimate" and "2D Nav Goal" by press-and-drag.
import { post } from "../api.js";
import { fleetOverlay, pollFleet, renderFleet } from "../fleet.js";
import { localization } from "../localization.js";
import { MapView, poseDragTool } from "../mapview.js";
import { DEFAULT_LAYERS, legend, liveOverlay } from "../overlays.js";
import { act, clear, fmt, h, toast } from "../ui.js";

let off = null;
let view = null;
let stopFleet = null;

export function mount(el, ctx) {
  const layers = { ...DEFAULT_LAYERS };
  const canDrive = ctx.can("operator");
  const mapBox = h("div.mapbox.full#live-map");
  const hint = h("div.map-hint", { hidden: true });
  const coords = h("div.map-coords.mono", "—");
  const tools = {};
  let follow = false;
  const centre = () => { const p = ctx.live.state?.pose; if (follow && p) { view.cx = p.x; view.cy = p.y; view.redraw(); } };
  const setMode = (mode) => {
    for (const [k, b] of Object.entries(tools)) b.classList.toggle("active", k === mode);
    if (mode === "pose") {
      view.setTool(poseDragTool("#1f6feb", (p) => sendPose(p)));
      hint.textContent = "Press at the robot's position, drag towards its heading, release.";
    } else if (mode === "goal") {
      view.setTool(poseDragTool("#1a9a5a", (p) => sendGoal(p)));
      hint.textContent = "Press at the goal, drag towards the heading, release.";
    } else {
      view.setTool(null);
    }
    hint.hidden = mode === "pan";
  };
  const sendPose = (p) => act(null, async () => {
    await post("/api/robot/initial-pose", { x: p.x, y: p.y, yaw: p.yaw });
    toast(`Initial pose set: (${p.x.toFixed(2)}, ${p.y.toFixed(2)}) ${fmt.deg(p.yaw)}`, "ok");
    setMode("pan");
  });
  const sendGoal = (p) => act(null, async () => {
    const m = await post("/api/robot/goal", { pose: { x: p.x, y: p.y, yaw: p.yaw } });
    toast(`Goal queued as mission #${m.id}`, "ok");
    setMode("pan");
  });
  const toolBtn = (mode, label, title, enabled = true) => {
    tools[mode] = h("button.btn", { type: "button", id: `tool-${mode}`, title, disabled: !enabled, onclick: () => setMode(mode) }, label);
    return tools[mode];
  };
  const layerBox = (key, label) => h("label.check", h("input", {
    type: "checkbox", checked: layers[key], onchange: (ev) => { layers[key] = ev.target.checked; view.redraw(); },
  }), label);

  const side = h("div.side");
  el.append(h("div.split",
    h("div", { style: { position: "relative" } },
      mapBox,
    ),
    side));
  mapBox.append(
    h("div.map-tools",
      toolBtn("pan", "✥ Pan", "drag to pan, wheel to zoom"),
      toolBtn("pose", "⊕ Set initial pose", canDrive ? "2D pose estimate: press and drag" : "needs the operator role", canDrive),
      toolBtn("goal", "⚑ Send goal", canDrive ? "2D nav goal: press and drag" : "needs the operator role", canDrive),
      h("button.btn", { type: "button", onclick: () => view.fit() }, "⤢ Fit"),
      h("button.btn#btn-follow", { type: "button", title: "keep the robot in the centre", onclick: (ev) => {
        follow = !follow;
        ev.currentTarget.classList.toggle("active", follow);
        if (follow && view.scale < 60) view.zoomAt(view.width / 2, view.height / 2, 60 / view.scale);
        centre();
      } }, "◎ Follow robot")),
    hint, coords, legend(h));
  view = new MapView(mapBox);
  let map = null;
  const mv = view;
  ctx.activeMap(true).then((m) => { map = m; mv.setGrid(m.grid); renderStations(); }).catch((e) => toast(e.message, "bad"));
  view.overlays.push(liveOverlay(view, () => ctx.live.state, () => map, layers));
  let fleet = null;
  view.overlays.push(fleetOverlay(view, () => fleet, () => ctx.live.state?.pose));
  view.onHover = (w) => { coords.textContent = `x ${w[0].toFixed(2)}  y ${w[1].toFixed(2)}`; };
  setMode("pan");

  const stateCard = h("div.card", h("h3", "Robot"), h("dl.kv#live-kv"));
  const stationsCard = h("div.card", h("h3", "Go to station"), h("div.col.scroll#live-stations"));
  const layersCard = h("div.card", h("h3", "Layers"), h("div.col",
    layerBox("scan", "Laser scan"), layerBox("path", "Planned path"), layerBox("particles", "Particle cloud"),
    layerBox("truth", "Ground truth (simulation)"), layerBox("stations", "Stations"), layerBox("zones", "Zones")));
  const cancelBtn = h("button.btn.danger.wide#btn-cancel-goal", {
    type: "button", disabled: !canDrive,
    onclick: (ev) => act(ev.currentTarget, async () => {
      const id = ctx.live.state?.mission?.id;
      if (!id) throw new Error("no mission is running");
      await post(`/api/missions/${id}/cancel`);
    }, "Mission canceled"),
  }, "Cancel current goal / mission");
  // the robot could not match its scan near the pose it was given (robot.nav.pose_refine): it will
  // not drive; offer the way out, global localization, or setting the pose again
  const locWhy = h("div.muted#loc-help-why");
  const locCard = h("div.card#loc-help", { hidden: true },
    h("h3", "Cannot localize"), locWhy,
    h("div.row", { style: { marginTop: "8px" } },
      h("button.btn#btn-global-loc", {
        type: "button", disabled: !canDrive, title: canDrive ? "search the whole map for the robot" : "needs the operator role",
        onclick: (ev) => act(ev.currentTarget, () => post("/api/robot/global-localization"), "Global localization started"),
      }, "⌖ Global localization"),
      h("button.btn", { type: "button", disabled: !canDrive, onclick: () => setMode("pose") }, "⊕ Set the pose again")));
  const fleetCard = h("div.card#fleet-card", h("h3", "Forklifts"), h("div.col#fleet-list"));
  side.append(stateCard, locCard, h("div.card", cancelBtn), fleetCard, stationsCard, layersCard);
  stopFleet = pollFleet((f) => {
    fleet = f;
    renderFleet(el.querySelector("#fleet-list"), f, canDrive);
    view.redraw();
  });

  function renderStations() {
    const box = el.querySelector("#live-stations");
    const names = Object.keys(map?.stations || {}).sort();
    clear(box, names.length ? names.map((n) => h("div.row", { style: { justifyContent: "space-between" } },
      h("span", n),
      h("button.btn.small", {
        type: "button", disabled: !canDrive, dataset: { station: n },
        onclick: (ev) => act(ev.currentTarget, () => post("/api/robot/goal", { station: n }), `Goal: ${n}`),
      }, "Go"))) : h("div.muted", "no stations on this map"));
  }

  off = ctx.live.on((s) => {
    centre();
    view.redraw();
    const kv = el.querySelector("#live-kv");
    if (!s || !s.pose) { clear(kv, h("dt", "state"), h("dd", "waiting for the robot…")); return; }
    const row = (k, v) => [h("dt", k), h("dd", v)];
    clear(kv,
      row("pose", `${fmt.num(s.pose.x)}, ${fmt.num(s.pose.y)}, ${fmt.deg(s.pose.yaw)}`),
      s.sim_truth ? row("truth (sim)", `${fmt.num(s.sim_truth.x)}, ${fmt.num(s.sim_truth.y)}, ${fmt.deg(s.sim_truth.yaw)}`) : null,
      row("localization", `${localization(s).label} (${fmt.pct(s.localization_score)})${s.localization_reason ? ` — ${s.localization_reason}` : ""}`),
      row("navigation", `${s.navigation?.state}${s.navigation?.reason ? ` — ${s.navigation.reason}` : ""}`),
      row("speed", `${s.velocity.v.toFixed(2)} m/s, ${fmt.deg(s.velocity.w)}/s`),
      row("mission", s.mission ? `#${s.mission.id} step ${s.mission.step + 1} (${s.mission.status})` : "none"));
    cancelBtn.disabled = !canDrive || !s.mission;
    const cannot = (s.errors || []).find((e) => e.code === "cannot_localize");
    locCard.hidden = !cannot;
    locWhy.textContent = cannot ? cannot.message : "";
  });
}

export function unmount() {
  if (off) off();
  if (stopFleet) stopFleet();
  stopFleet = null;
  if (view) view.destroy();
  off = view = null;
}
