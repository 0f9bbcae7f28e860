// The console shell: sign-in, role, navigation between views, top bar status, e-stop, 3-D link.
import { ApiError, get, getToken, hooks, post, setToken } from "./api.js";
import { Live } from "./live.js";
import { localization } from "./localization.js";
import { decodeGrid } from "./mapview.js";
import { setFootprint } from "./footprint.js";
import { act, toast } from "./ui.js";
import * as dashboard from "./views/dashboard.js";
import * as livemap from "./views/livemap.js";
import * as mapping from "./views/mapping.js";
import * as missions from "./views/missions.js";
import * as station from "./views/station.js";
import * as teleop from "./views/teleop.js";
import * as editor from "./views/editor.js";
import * as history from "./views/history.js";
import * as access from "./views/access.js";

const VIEWS = { dashboard, map: livemap, station, missions, teleop, mapping, editor, history, access };
const RANK = { viewer: 0, operator: 1, admin: 2 };
const $ = (id) => document.getElementById(id);

/** What every view gets: the live state, the signed-in user and the shared map data. */
const ctx = {
  live: new Live(),
  me: null,
  health: null,
  can(role) { return !!this.me && RANK[this.me.role] >= RANK[role]; },
  _grids: new Map(),
  _active: null,
  /** The active map: {name, version, version_id, grid(decoded), stations, zones}. */
  async activeMap(force = false) {
    if (this._active && !force) return this._active;
    const maps = await get("/api/maps");
    const m = maps.find((x) => x.active) || maps[0];
    if (!m) throw new Error("the station has no map");
    const info = await get(`/api/maps/${encodeURIComponent(m.name)}`);
    const vid = m.active_version_id || m.head_version_id;
    const v = info.versions.find((x) => x.id === vid) || info.versions[info.versions.length - 1];
    const grid = await this.grid(m.name, v.version);
    this._active = { name: m.name, version: v.version, version_id: v.id, grid, stations: grid.stations, zones: grid.zones };
    return this._active;
  },
  async grid(name, version) {
    const key = `${name}@${version}`;
    if (!this._grids.has(key)) {
      const g = decodeGrid(await get(`/api/maps/${encodeURIComponent(name)}/grid?version=${version}`));
      this._grids.set(key, g);
    }
    return this._grids.get(key);
  },
  invalidateMaps() { this._active = null; },
};

let current = null;

async function signIn(token, remember) {
  setToken(token, remember);
  const me = await get("/api/auth/me");
  ctx.me = me;
  try { ctx.health = await get("/api/health"); } catch { ctx.health = null; }
  try {
    const info = await get("/api/robot/info");
    if (info && info.footprint) setFootprint(info.footprint);
    if (info && info.viser_url) ctx.viserUrl = info.viser_url;
  } catch { /* older servers: the footprint comes from robot/params figures */ }
  return me;
}

function showShell() {
  $("signin").hidden = true;
  $("shell").hidden = false;
  $("user-name").textContent = ctx.me.name;
  $("user-role").textContent = ctx.me.role;
  document.body.dataset.role = ctx.me.role;
  for (const a of document.querySelectorAll("#rail a[data-role]")) {
    const ok = ctx.can(a.dataset.role);
    a.classList.toggle("locked", !ok);
    a.title = ok ? "" : `read only: needs the ${a.dataset.role} role`;
    if (a.dataset.view === "access") a.hidden = !ok;
  }
  const link = $("link-3d");
  const port = ctx.health?.viser_port;
  const url = ctx.viserUrl || (port ? `${location.protocol}//${location.hostname}:${port}/` : "");
  if (url) { link.href = url; link.classList.remove("disabled"); link.title = `live 3-D view at ${url}`; }
  else { link.removeAttribute("href"); link.title = "the 3-D view is off on this server (viser_port 0)"; link.textContent = "3-D view off"; }
  ctx.live.start();
  ctx.live.refresh();
  route();
}

function showSignIn(message = "") {
  ctx.live.stop();
  if (current?.unmount) current.unmount();
  current = null;
  $("shell").hidden = true;
  $("signin").hidden = false;
  $("signin-error").textContent = message;
  $("signin-token").focus();
}

function route() {
  if (!ctx.me) return;
  const name = (location.hash.replace(/^#\/?/, "") || "dashboard").split("?")[0];
  const view = VIEWS[name] || dashboard;
  const key = VIEWS[name] ? name : "dashboard";
  for (const a of document.querySelectorAll("#rail a")) a.classList.toggle("current", a.dataset.view === key);
  if (current?.unmount) current.unmount();
  const el = $("view");
  // a fresh container per visit: late answers for a view that was left land in a detached tree
  const box = document.createElement("div");
  el.replaceChildren(box);
  el.dataset.view = key;
  current = view;
  view.mount(box, ctx);
}

function updateTop(s, live) {
  const chip = (id, text, kind) => { const c = $(id); c.textContent = text; c.className = `chip ${kind}`; };
  chip("chip-conn", live.connected ? "live" : "reconnecting…", live.connected ? "ok" : "bad");
  if (!s) return;
  const loc = localization(s);
  chip("chip-loc", loc.text, loc.kind);
  $("chip-loc").title = `localization: ${loc.reason || loc.label}`;
  $("chip-loc").dataset.level = loc.level;
  const nav = s.navigation?.state || "—";
  chip("chip-nav", `nav ${nav}`, nav === "aborted" ? "bad" : ["following", "planning", "recovering"].includes(nav) ? "info" : "");
  const m = s.mission;
  chip("chip-mission", m ? `mission #${m.id} · step ${m.step + 1} · ${m.status}` : "no mission", m ? "info" : "");
  $("estop-banner").hidden = !s.estop;
  $("btn-estop").classList.toggle("engaged", !!s.estop);
  $("btn-estop-reset").hidden = !ctx.can("operator");
  // after a release nothing starts by itself: the queue waits for an operator (EN ISO 13850)
  $("queue-banner").hidden = !!s.estop || !s.queue_resume_required;
  $("btn-resume-queue").hidden = !ctx.can("operator");
}

$("signin-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const btn = $("signin-submit");
  btn.disabled = true;
  $("signin-error").textContent = "";
  try {
    await signIn($("signin-token").value.trim(), $("signin-remember").checked);
    $("signin-token").value = "";
    showShell();
  } catch (e) {
    setToken("");
    $("signin-error").textContent = e instanceof ApiError && e.status === 401 ? "This token is unknown or revoked." : e.message;
  } finally {
    btn.disabled = false;
  }
});

// The 3-D view signs in with a one-time link (POST /api/view3d/link), never with the token itself:
// open the tab at once (a popup opened after the await would be blocked), then send it there.
$("link-3d").addEventListener("click", async (ev) => {
  if (!ctx.me || !$("link-3d").hasAttribute("href")) return;
  ev.preventDefault();
  const tab = window.open("about:blank", "_blank");
  if (tab) tab.opener = null;
  try {
    const { url } = await post("/api/view3d/link");
    if (tab) tab.location.href = url;
    else window.location.href = url;
  } catch (e) {
    if (tab) tab.close();
    toast(`3-D view: ${e.message}`, "bad");
  }
});
$("btn-signout").addEventListener("click", () => { setToken(""); ctx.me = null; showSignIn(); });
$("btn-estop").addEventListener("click", (ev) => act(ev.currentTarget, () => post("/api/robot/estop"), "E-stop sent"));
$("btn-estop-reset").addEventListener("click", (ev) => act(ev.currentTarget, () => post("/api/robot/reset"), "E-stop released"));
$("btn-resume-queue").addEventListener("click", (ev) => act(ev.currentTarget, () => post("/api/missions/resume-queue"), "Queue resumed"));
window.addEventListener("hashchange", route);
hooks.unauthorized = (detail) => {
  if (!ctx.me) return;
  setToken("");
  ctx.me = null;
  showSignIn(`Signed out: ${detail}.`);
};
ctx.live.on(updateTop);

(async () => {
  if (getToken()) {
    try { await signIn(getToken(), !!localStorage.getItem("fk_token")); showShell(); return; } catch (e) {
      setToken("");
      showSignIn(e.status === 401 ? "Your session has ended: sign in again." : e.message);
      return;
    }
  }
  showSignIn();
})();

window.addEventListener("unhandledrejection", (ev) => {
  console.error("unhandled:", ev.reason);
  toast(ev.reason?.message || String(ev.reason), "bad");
});
export { ctx };
