// Dashboard: the robot at a glance, errors with levels, the current mission, a live mini map.
import { get, post } from "../api.js";
import { localization } from "../localization.js";
import { MapView } from "../mapview.js";
import { liveOverlay } from "../overlays.js";
import { act, badge, clear, fmt, h, stepLabel } from "../ui.js";

let off = null;
let view = null;
let timer = 0;
let offMissions = null;

export function mount(el, ctx) {
  const kpis = h("div.grid.kpis#kpis");
  const errors = h("ul.errors#errors");
  const mission = h("div#dash-mission");
  const clearBtn = h("button.btn.small#btn-clear-errors", {
    type: "button",
    disabled: !ctx.can("operator"),
    title: ctx.can("operator") ? "clear drive faults and release the e-stop" : "needs the operator role",
    onclick: (ev) => act(ev.currentTarget, () => post("/api/robot/reset"), "Faults cleared, e-stop released"),
  }, "Reset e-stop");
  const ackBtn = h("button.btn.small#btn-ack-errors", {
    type: "button",
    disabled: !ctx.can("operator"),
    title: ctx.can("operator") ? "acknowledge the listed errors (the e-stop stays as it is)" : "needs the operator role",
    onclick: (ev) => act(ev.currentTarget, () => post("/api/robot/errors/clear"), "Errors acknowledged"),
  }, "Acknowledge");
  const mapBox = h("div.mapbox", { style: { flex: "1", minHeight: "360px", border: "0" } });
  el.append(
    h("div.page-head", h("h2", "Dashboard"), h("span.spacer"), h("span#dash-speed"), h("span.muted#dash-stamp")),
    kpis,
    h("div.split", { style: { marginTop: "14px" } },
      h("div.card", { style: { padding: "0", display: "flex", overflow: "hidden" } }, mapBox),
      h("div.col",
        h("div.card", h("div.row", h("h3", { style: { flex: 1, margin: 0 } }, "Errors"), ackBtn, clearBtn), errors),
        h("div.card", h("h3", "Current mission"), mission),
        h("div.card", h("h3", "System"), h("dl.kv#dash-system")),
        h("div.card", h("h3", "Recent missions"), h("table.list#dash-recent")))),
  );
  view = new MapView(mapBox, { interactive: true });
  let map = null;
  const mv = view;
  ctx.activeMap().then((m) => { map = m; mv.setGrid(m.grid); }).catch(() => {});
  view.overlays.push(liveOverlay(view, () => ctx.live.state, () => map));

  let missionCache = null;
  // the socket pushes mission changes; a read happens only for a mission not pushed yet, or while
  // the socket is down (fallback)
  const refreshMission = async () => {
    const s = ctx.live.state;
    if (s?.mission?.id) {
      if (!ctx.live.connected || missionCache?.id !== s.mission.id) {
        try { missionCache = await get(`/api/missions/${s.mission.id}`); } catch { missionCache = null; }
      }
    } else missionCache = null;
    renderMission(mission, missionCache);
  };
  offMissions = ctx.live.onMissions((list) => {
    const id = ctx.live.state?.mission?.id ?? missionCache?.id;
    const m = list.find((x) => x.id === id);
    if (m) { missionCache = ["running", "paused"].includes(m.status) ? m : null; renderMission(mission, missionCache); }
  });
  let tick = 0;
  const refreshSlow = async () => {
    try {
      const [health, recent] = await Promise.all([get("/api/health"), get("/api/missions?limit=5")]);
      renderSystem(el.querySelector("#dash-system"), health, ctx.live.state);
      renderRecent(el.querySelector("#dash-recent"), recent);
    } catch { /* shown by the connection chip */ }
  };
  timer = setInterval(() => { refreshMission(); if (tick++ % 3 === 0) refreshSlow(); }, 1000);
  refreshMission();
  refreshSlow();

  off = ctx.live.on((s) => {
    renderKpis(kpis, s);
    renderErrors(errors, s);
    el.querySelector("#dash-stamp").textContent = s?.stamp !== undefined ? `robot clock ${s.stamp.toFixed(1)} s` : "";
    renderSpeed(el.querySelector("#dash-speed"), s?.sim_speedup);
    view.redraw();
  });
}

export function unmount() {
  if (off) off();
  if (offMissions) offMissions();
  offMissions = null;
  clearInterval(timer);
  if (view) view.destroy();
  off = view = null;
}

function kpi(id, title, value, sub, kind = "", bar = null, barColor = null) {
  return h("div.card.kpi", { id },
    h("h3", title),
    h("div.value", { class: `value ${kind}` }, value),
    h("div.sub", sub),
    bar === null ? null : h("div.bar", h("i", { style: { width: `${Math.round(bar * 100)}%`, background: barColor || (bar > 0.6 ? "#1a9a5a" : bar > 0.3 ? "#d48806" : "#d0342c") } })));
}

/** The robot's own judgement (the navigator's), never a threshold of the console's. */
function locKpi(s, p) {
  const loc = localization(s);
  const where = p ? ` · x ${fmt.num(p.x)} y ${fmt.num(p.y)} θ ${fmt.deg(p.yaw)}` : " · no pose";
  return kpi("kpi-loc", "Localization", loc.label, `${loc.reason || `score ${fmt.pct(s.localization_score)}`}${where}`,
    "", s.localization_score ?? 0, `var(--${loc.kind})`);
}

function renderKpis(el, s) {
  if (!s) { clear(el, h("div.empty", "waiting for the robot…")); return; }
  const p = s.pose;
  const nav = s.navigation || {};
  clear(el,
    locKpi(s, p),
    kpi("kpi-nav", "Navigation", nav.state || "—", nav.reason || (nav.goal ? `goal (${fmt.num(nav.goal.x)}, ${fmt.num(nav.goal.y)})` : "no goal")),
    kpi("kpi-drives", "Drives", s.drives_ok ? "OK" : (s.available === false ? "Offline" : "Fault"),
      `${s.homed ? "steering homed" : "steering not homed"}${s.estop ? " · e-stop" : ""}`),
    batteryKpi(s.battery_state),
    kpi("kpi-mission", "Mission", s.mission ? `#${s.mission.id}` : "Idle",
      s.mission ? `step ${s.mission.step + 1} · ${s.mission.status}` : "no mission running"),
    kpi("kpi-speed", "Speed", s.velocity ? `${s.velocity.v.toFixed(2)} m/s` : "—",
      s.velocity ? `yaw rate ${fmt.deg(s.velocity.w)}/s · steer ${fmt.deg(s.steering_rad)} · lift ${fmt.m(s.lift_height_m)}` : ""),
  );
}

function batteryKpi(b) {
  const charge = b?.battery_charge;
  if (charge === null || charge === undefined) return kpi("kpi-battery", "Battery", "n/a", "not reported by this robot");
  return kpi("kpi-battery", "Battery", `${charge.toFixed(0)} %`, b.charging ? "charging" : "discharging", "", charge / 100);
}

// The simulated world's speed-up is a maximum: a stack that cannot follow makes simulated time wait.
// Shown as asked for, and with the measured factor when that falls clearly short (or when unbounded).
const SPEED_SHORTFALL = 0.9;
function renderSpeed(el, sp) {
  const max = sp?.max ?? null, actual = sp?.actual ?? null;
  const degraded = max !== null && actual !== null && actual < SPEED_SHORTFALL * max;
  el.dataset.degraded = String(degraded);
  el.className = degraded ? "badge warn" : "muted";
  el.style.textTransform = "none"; // a badge capitalizes; "× (actual …)" is not a title
  el.title = "simulated seconds per wall second: requested maximum and measured over the last seconds";
  if (max === null && actual === null) el.textContent = ""; // hardware
  else if (max === null) el.textContent = `sim as fast as possible (actual ${actual.toFixed(1)}×)`;
  else el.textContent = degraded ? `sim ${max}× (actual ${actual.toFixed(1)}×)` : `sim ${max}×`;
}

function renderErrors(el, s) {
  const errs = s?.errors || [];
  const acked = s?.acknowledged_errors || [];
  const since = (e) => (e.since ? `since ${fmt.time(e.since)}` : "");
  const note = acked.length ? h("li.muted#errors-acked", `${acked.length} acknowledged: ${acked.map((e) => e.code).join(", ")}`) : null;
  if (!errs.length) { clear(el, h("li.muted", "✓ no errors"), note); return; }
  clear(el, errs.map((e) => h("li", { dataset: { code: e.code, acknowledged: String(!!e.acknowledged) } },
    badge(e.level, e.level),
    h("div", h("b", e.code), e.acknowledged ? h("span.muted", " (acknowledged)") : null,
      h("div.muted", { style: { overflowWrap: "anywhere" } }, e.message), h("div.muted.since", { style: { fontSize: "11.5px" } }, since(e))))), note);
}

function renderMission(el, m) {
  if (!m) { clear(el, h("div.muted", "No mission is running. Compose one under Missions.")); return; }
  const done = m.steps.filter((s) => s.status === "succeeded").length;
  clear(el,
    h("div.row", h("b", `#${m.id} ${m.name || ""}`), badge(m.status)),
    h("div.progress", h("i", { style: { width: `${(100 * done) / m.steps.length}%` } })),
    h("ol.steps-mini", m.steps.map((s) => h("li", badge(s.status), " ", stepLabel(s)))));
}

function renderSystem(el, health, s) {
  const p = s?.process || {};
  clear(el,
    h("dt", "server"), h("dd", badge(health.status, health.status === "ok" ? "ok" : "warn")),
    h("dt", "robot process"), h("dd", p.alive ? `running (pid ${p.pid})` : "down", p.restarts ? ` · ${p.restarts} restart(s)` : ""),
    h("dt", "state age"), h("dd", health.state_age_s === null ? "—" : `${(health.state_age_s * 1000).toFixed(0)} ms`),
    h("dt", "mode"), h("dd", health.sim ? `simulation × ${health.sim_speed}` : "hardware"),
    p.last_death ? [h("dt", "last failure"), h("dd", p.last_death)] : null);
}

function renderRecent(el, list) {
  clear(el, list.length ? list.map((m) => h("tr",
    h("td", `#${m.id}`), h("td", m.name || m.steps.map((x) => x.type).join(" → ")), h("td", badge(m.status)))) : h("tr", h("td.muted", "none yet")));
}
