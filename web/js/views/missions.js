// Missions: compose from stations and actions (navigate, dock, lift, wait), queue them, and watch,
// pause, resume or cancel them step by step.
import { get, post } from "../api.js";
import { act, badge, clear, fmt, h, stepLabel, toast } from "../ui.js";

let timer = 0;
let offMissions = null;
const draft = { name: "", steps: [] }; // kept across visits to the view

// Goal tolerances as the API's defaults (server/models.py): navigate 5 cm / 0.035 rad (2 deg), dock
// 2 cm / 0.02 rad; the operator may loosen them per step (a 2 deg heading can take long to meet).
const STEP_DEFAULTS = {
  navigate: () => ({ type: "navigate", target: "station", station: "", x: 0, y: 0, yaw: 0, xy_tolerance: 0.05, yaw_tolerance: 0.035 }),
  dock: () => ({ type: "dock", station: "", xy_tolerance: 0.02, yaw_tolerance: 0.02 }),
  lift: () => ({ type: "lift", height: 0.2 }),
  wait: () => ({ type: "wait", seconds: 2 }),
};

export function mount(el, ctx) {
  const canRun = ctx.can("operator");
  let stations = [];
  const composer = h("div.card#composer");
  const queue = h("div#mission-list");
  el.append(
    h("div.page-head", h("h2", "Missions"), h("span.spacer"),
      h("span.muted", "Missions run one after the other, each step in order.")),
    h("div.split.left", composer, h("div.card", h("h3", "Queue and recent missions"), queue)));

  get("/api/stations").then((s) => { stations = s.map((x) => x.name); renderComposer(); }).catch((e) => toast(e.message, "bad"));

  function field(label, input) { return h("label.col", { style: { gap: "2px" } }, label, input); }

  function stationSelect(step) {
    return h("select", {
      class: "step-station",
      onchange: (ev) => { step.station = ev.target.value; },
    }, h("option", { value: "" }, "— station —"), stations.map((n) => h("option", { value: n, selected: step.station === n }, n)));
  }

  function num(step, key, attrs = {}) {
    return h("input", {
      type: "number", step: attrs.step || "0.1", value: String(step[key]), class: `step-${key}`,
      min: attrs.min, max: attrs.max,
      oninput: (ev) => { step[key] = Number(ev.target.value); },
    });
  }

  /** A heading tolerance kept in radians (as the API wants it), edited in degrees. */
  function degrees(step, key) {
    return h("input", {
      type: "number", step: "0.5", min: "0.1", value: ((step[key] * 180) / Math.PI).toFixed(1), class: `step-${key}`,
      oninput: (ev) => { step[key] = (Number(ev.target.value) * Math.PI) / 180; },
    });
  }

  function tolerances(step, xyMax) {
    return h("span.step-tolerances", { title: "how close the robot must come: position (m) and heading (degrees)" },
      h("span", "position ±", num(step, "xy_tolerance", { step: "0.01", min: "0.005", max: String(xyMax) }), "m"),
      h("span", "heading ±", degrees(step, "yaw_tolerance"), "°"));
  }

  function stepFields(step) {
    switch (step.type) {
      case "navigate": {
        const mode = h("select.step-target", {
          onchange: (ev) => { step.target = ev.target.value; renderComposer(); },
        }, h("option", { value: "station", selected: step.target === "station" }, "station"),
        h("option", { value: "pose", selected: step.target === "pose" }, "pose"));
        return step.target === "station" ? [mode, stationSelect(step), tolerances(step, 1.0)]
          : [mode, "x", num(step, "x"), "y", num(step, "y"), "yaw°", num(step, "yaw", { step: "5" }), tolerances(step, 1.0)];
      }
      case "dock": return [stationSelect(step), tolerances(step, 0.5)];
      case "lift": return ["height (m)", num(step, "height", { step: "0.05", min: "0", max: "0.3" })];
      case "wait": return ["seconds", num(step, "seconds", { step: "1", min: "0" })];
      default: return [];
    }
  }

  function renderComposer() {
    const rows = draft.steps.map((s, i) => h("div.step-row", { dataset: { index: i } },
      h("span.num", String(i + 1)),
      h("b", { style: { textTransform: "capitalize" } }, s.type),
      h("div.fields", stepFields(s)),
      h("div.row.tight",
        h("button.btn.small", { type: "button", title: "move up", disabled: i === 0, onclick: () => { draft.steps.splice(i - 1, 0, draft.steps.splice(i, 1)[0]); renderComposer(); } }, "↑"),
        h("button.btn.small", { type: "button", title: "move down", disabled: i === draft.steps.length - 1, onclick: () => { draft.steps.splice(i + 1, 0, draft.steps.splice(i, 1)[0]); renderComposer(); } }, "↓"),
        h("button.btn.small.danger", { type: "button", title: "remove", onclick: () => { draft.steps.splice(i, 1); renderComposer(); } }, "✕"))));
    const add = (type, label) => h("button.btn", { type: "button", id: `add-${type}`, onclick: () => { draft.steps.push(STEP_DEFAULTS[type]()); renderComposer(); } }, label);
    const name = h("input#mission-name", { placeholder: "e.g. exchange battery bay 1", value: draft.name, oninput: (ev) => { draft.name = ev.target.value; } });
    clear(composer,
      h("h3", "Compose a mission"),
      !canRun ? h("div.locked-note", "Viewing only: queuing missions needs the operator role.") : null,
      field("Name", name),
      h("div.steps", { style: { margin: "12px 0" } }, rows.length ? rows : h("div.empty", "Add steps below: navigate to a station, dock, lift the forks, wait.")),
      h("div.row", add("navigate", "+ Navigate"), add("dock", "+ Dock"), add("lift", "+ Lift"), add("wait", "+ Wait")),
      h("div.row", { style: { marginTop: "14px" } },
        h("button.btn.primary#btn-queue", { type: "button", disabled: !canRun || !draft.steps.length, onclick: (ev) => act(ev.currentTarget, queueMission) }, "Queue mission"),
        h("button.btn", { type: "button", disabled: !draft.steps.length, onclick: () => { draft.steps = []; renderComposer(); } }, "Clear")));
  }

  function toApi(s, i) {
    const need = (cond, msg) => { if (!cond) throw new Error(`step ${i + 1}: ${msg}`); };
    const tol = () => {
      need(s.xy_tolerance > 0 && s.yaw_tolerance > 0, "tolerances must be positive numbers");
      return { xy_tolerance: s.xy_tolerance, yaw_tolerance: s.yaw_tolerance };
    };
    switch (s.type) {
      case "navigate":
        if (s.target === "station") { need(s.station, "choose a station"); return { type: "navigate", station: s.station, ...tol() }; }
        need([s.x, s.y, s.yaw].every(Number.isFinite), "x, y and yaw must be numbers");
        return { type: "navigate", pose: { x: s.x, y: s.y, yaw: (s.yaw * Math.PI) / 180 }, ...tol() };
      case "dock": need(s.station, "choose a station"); return { type: "dock", station: s.station, ...tol() };
      case "lift": need(s.height >= 0 && s.height <= 0.3, "height must lie in 0..0.30 m"); return { type: "lift", height: s.height };
      case "wait": need(s.seconds >= 0, "seconds must not be negative"); return { type: "wait", seconds: s.seconds };
      default: throw new Error(`unknown step ${s.type}`);
    }
  }

  async function queueMission() {
    const steps = draft.steps.map(toApi);
    const m = await post("/api/missions", { name: draft.name, steps });
    toast(`Mission #${m.id} queued`, "ok");
    draft.steps = [];
    draft.name = "";
    renderComposer();
    refresh();
  }

  let shown = [];
  async function refresh() {
    let list;
    try { list = await get("/api/missions?limit=25"); } catch (e) {
      if (!shown.length) clear(queue, h("div.empty", e.message)); // else keep the cards (pushes update them)
      return;
    }
    render(list);
  }

  /** Missions pushed by the live socket replace their cards (new ones go on top). */
  function merge(changed) {
    const byId = new Map(shown.map((m) => [m.id, m]));
    for (const m of changed) byId.set(m.id, m);
    render([...byId.values()].sort((a, b) => b.id - a.id).slice(0, 25));
  }

  function render(list) {
    shown = list;
    const held = ctx.live.state?.queue_held;
    const waiting = list.some((m) => m.status === "queued");
    clear(queue,
      held && waiting ? h("div.locked-note#queue-held", `Queued missions are waiting: ${held}.`) : null,
      list.length ? list.map((m) => missionCard(m)) : h("div.empty", "No missions yet."));
  }

  function missionCard(m) {
    const done = m.steps.filter((s) => s.status === "succeeded").length;
    const action = (verb, label, cls = "") => h(`button.btn.small${cls}`, {
      type: "button", disabled: !canRun, dataset: { action: verb },
      onclick: (ev) => act(ev.currentTarget, async () => { await post(`/api/missions/${m.id}/${verb}`); refresh(); }),
    }, label);
    const actions = [];
    if (m.status === "running") actions.push(action("pause", "❚❚ Pause"));
    if (m.status === "paused") actions.push(action("resume", "▶ Resume"));
    if (["queued", "running", "paused"].includes(m.status)) actions.push(action("cancel", "✕ Cancel", ".danger"));
    if (["succeeded", "failed", "canceled"].includes(m.status)) {
      actions.push(h("button.btn.small", {
        type: "button", disabled: !canRun, dataset: { action: "repeat" }, title: "queue the same steps again",
        onclick: (ev) => act(ev.currentTarget, async () => {
          const r = await post("/api/missions", { name: m.name, steps: m.steps.map(repeatStep) });
          toast(`Mission #${r.id} queued`, "ok");
          refresh();
        }),
      }, "↻ Repeat"));
    }
    const icon = { succeeded: "✓", running: "▶", failed: "✕", canceled: "–", pending: "○", paused: "❚❚" };
    return h("div.mission", { class: `mission ${m.status}`, dataset: { id: m.id, status: m.status } },
      h("div.head", h("span.name", `#${m.id} ${m.name || "(unnamed)"}`), badge(m.status), ...actions),
      h("div.progress", h("i", { style: { width: `${(100 * done) / m.steps.length}%`, background: BAR[m.status] || "" } })),
      h("ol", m.steps.map((s) => h("li", { dataset: { status: s.status } },
        h("span.dot", icon[s.status] || "○"), stepLabel(s), " ", badge(s.status),
        s.reason ? h("span.muted", ` — ${s.reason}`) : null))),
      h("div.muted", { style: { marginTop: "6px", fontSize: "12px" } },
        `by ${m.created_by} · ${fmt.time(m.created_at)}${m.reason ? ` · ${m.reason}` : ""}${m.run_id ? ` · run #${m.run_id}` : ""}`));
  }

  renderComposer();
  refresh();
  offMissions = ctx.live.onMissions(merge);
  // the socket pushes every change; polling is the fallback while it is down (and a slow resync)
  let tick = 0;
  timer = setInterval(() => { if (!ctx.live.connected || ++tick % 10 === 0) refresh(); }, 1000);
}

const BAR = { succeeded: "#1a9a5a", failed: "#d0342c", canceled: "#adb5bd", paused: "#d48806" };

/** A recorded step back in the request shape (station steps stay station steps). */
function repeatStep(s) {
  switch (s.type) {
    case "navigate": return s.station ? { type: "navigate", station: s.station, xy_tolerance: s.xy_tolerance, yaw_tolerance: s.yaw_tolerance }
      : { type: "navigate", pose: s.pose || s.goal, xy_tolerance: s.xy_tolerance, yaw_tolerance: s.yaw_tolerance };
    case "dock": return { type: "dock", station: s.station, xy_tolerance: s.xy_tolerance, yaw_tolerance: s.yaw_tolerance };
    case "lift": return { type: "lift", height: s.height };
    case "wait": return { type: "wait", seconds: s.seconds };
    default: return { type: s.type };
  }
}

export function unmount() {
  clearInterval(timer);
  if (offMissions) offMissions();
  offMissions = null;
}
