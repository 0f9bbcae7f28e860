// Teleop: on-screen joystick, keyboard and gamepad (Gamepad API). Whatever the input, it only
// drives while it is held (deadman): release sends a stop, and the server's own deadman stops the
// robot too if commands stop arriving (they are re-sent every 50 ms while held).
import { post } from "../api.js";
import { followMappingGrid } from "../livegrid.js";
import { MapView } from "../mapview.js";
import { liveOverlay } from "../overlays.js";
import { clear, fmt, h } from "../ui.js";

const PERIOD_MS = 50; // well inside the server's deadman, even in a fast simulation
let cleanup = null;

export function mount(el, ctx) {
  const canDrive = ctx.can("operator");
  const limits = { v: 0.3, w: 0.6 };
  const input = { joy: null, keys: new Set(), pad: null };
  let sending = false;
  let lastError = "";

  const joy = h("canvas.joy#joystick", { width: 260, height: 260 });
  const deadman = h("div.deadman.off#deadman", "released — robot stopped");
  const cmd = h("div.mono#teleop-cmd", "v 0.00 m/s   w 0.00 rad/s");
  const err = h("div.form-error#teleop-error");
  const padInfo = h("div.muted#gamepad-info", "No gamepad. Connect one and press a button.");
  const slider = (key, label, max) => h("label.col", label,
    h("div.row", h("input", { type: "range", min: "0.05", max: String(max), step: "0.05", value: String(limits[key]),
      oninput: (ev) => { limits[key] = Number(ev.target.value); ev.target.nextSibling.textContent = ev.target.value; } }),
    h("span.mono", String(limits[key]))));
  const mapBox = h("div.mapbox", { style: { height: "calc(100vh - 56px - 32px - 70px)" } });
  el.append(
    h("div.page-head", h("h2", "Teleop"), h("span.spacer"), deadman),
    !canDrive ? h("div.locked-note", "Viewing only: driving by hand needs the operator role.") : "",
    h("div.split.left",
      h("div.col",
        h("div.card", h("h3", "Joystick"), h("div.row", { style: { justifyContent: "center" } }, joy), cmd, err),
        h("div.card", h("h3", "Limits"), slider("v", "max speed (m/s)", 1.0), slider("w", "max yaw rate (rad/s)", 1.5)),
        h("div.card", h("h3", "Keyboard and gamepad"),
          h("p", "Hold ", h("span.kbd", "W"), h("span.kbd", "A"), h("span.kbd", "S"), h("span.kbd", "D"), " or the arrow keys to drive; releasing every key stops."),
          h("p", "Gamepad: hold ", h("b", "LB or RB"), " (deadman) and steer with the left stick (forward/back) and the right stick (turn)."),
          padInfo)),
      h("div.card", { style: { padding: 0 } }, mapBox)));

  const view = new MapView(mapBox);
  let map = null;
  ctx.activeMap().then((m) => { map = m; view.setGrid(m.grid); }).catch(() => {});
  view.overlays.push(liveOverlay(view, () => ctx.live.state, () => map));
  const offLive = ctx.live.on(() => view.redraw());
  const offGrid = followMappingGrid(ctx, view, { // driving while mapping: the map being built
    onStart: () => { map = null; },
    onEnd: () => ctx.activeMap(true).then((m) => { map = m; view.setGrid(m.grid); }).catch(() => {}),
  });

  // --- joystick ---
  const jctx = joy.getContext("2d");
  let shown = null; // the command the knob shows when the keyboard or a gamepad drives
  const drawJoy = () => {
    const r = 130;
    jctx.clearRect(0, 0, 260, 260);
    jctx.strokeStyle = "#c5ced8"; jctx.lineWidth = 1;
    jctx.beginPath(); jctx.arc(r, r, 110, 0, Math.PI * 2); jctx.stroke();
    jctx.beginPath(); jctx.moveTo(r, 20); jctx.lineTo(r, 240); jctx.moveTo(20, r); jctx.lineTo(240, r); jctx.stroke();
    const [x, y] = input.joy ? [input.joy.x, input.joy.y] : shown ? [shown.x, shown.y] : [0, 0];
    jctx.fillStyle = input.joy ? "#1f6feb" : shown ? "#69a7ff" : "#8a96a3";
    jctx.beginPath(); jctx.arc(r + x * 100, r - y * 100, 30, 0, Math.PI * 2); jctx.fill();
  };
  const joyPos = (ev) => {
    const b = joy.getBoundingClientRect();
    let x = (ev.clientX - b.left - b.width / 2) / (b.width * 100 / 260);
    let y = -(ev.clientY - b.top - b.height / 2) / (b.height * 100 / 260);
    const n = Math.hypot(x, y);
    if (n > 1) { x /= n; y /= n; }
    return { x, y };
  };
  joy.addEventListener("pointerdown", (ev) => { if (!canDrive) return; joy.setPointerCapture(ev.pointerId); input.joy = joyPos(ev); drawJoy(); tick(); });
  joy.addEventListener("pointermove", (ev) => { if (input.joy) { input.joy = joyPos(ev); drawJoy(); } });
  const joyUp = () => { if (input.joy) { input.joy = null; drawJoy(); tick(); } };
  joy.addEventListener("pointerup", joyUp);
  joy.addEventListener("pointercancel", joyUp);
  drawJoy();

  // --- keyboard ---
  const KEYS = { w: "f", arrowup: "f", s: "b", arrowdown: "b", a: "l", arrowleft: "l", d: "r", arrowright: "r" };
  const kd = (ev) => {
    if (!canDrive || ev.target.tagName === "INPUT") return;
    const k = KEYS[ev.key.toLowerCase()];
    if (k) { ev.preventDefault(); if (!input.keys.has(k)) { input.keys.add(k); tick(); } }
  };
  const ku = (ev) => { const k = KEYS[ev.key.toLowerCase()]; if (k && input.keys.delete(k)) tick(); };
  const blur = () => { input.keys.clear(); input.joy = null; drawJoy(); tick(); };
  window.addEventListener("keydown", kd);
  window.addEventListener("keyup", ku);
  window.addEventListener("blur", blur);

  // --- gamepad ---
  const readPad = () => {
    const pads = navigator.getGamepads ? [...navigator.getGamepads()].filter(Boolean) : [];
    const p = pads[0];
    if (!p) { input.pad = null; return; }
    const held = (i) => !!p.buttons[i] && p.buttons[i].pressed;
    const dz = (v) => (Math.abs(v) < 0.12 ? 0 : v);
    const dead = held(4) || held(5);
    input.pad = dead ? { x: -dz(p.axes[2] ?? p.axes[0] ?? 0), y: -dz(p.axes[1] ?? 0) } : null;
    padInfo.textContent = `Gamepad: ${p.id.slice(0, 60)} — deadman ${dead ? "held" : "released"}`;
  };

  // --- command ---
  const command = () => {
    let v = 0, w = 0, active = false;
    if (input.joy) { v = input.joy.y; w = -input.joy.x; active = true; }
    else if (input.keys.size) {
      v = (input.keys.has("f") ? 1 : 0) - (input.keys.has("b") ? 1 : 0);
      w = (input.keys.has("l") ? 1 : 0) - (input.keys.has("r") ? 1 : 0);
      active = true;
    } else if (input.pad) { v = input.pad.y; w = input.pad.x; active = true; }
    return { active, v: Math.round(v * limits.v * 1000) / 1000, w: Math.round(w * limits.w * 1000) / 1000 };
  };
  let inFlight = false;
  const send = async (v, w, force = false) => {
    if (inFlight && !force) return; // never queue commands behind a slow answer
    inFlight = true;
    try { await post("/api/robot/teleop", { v, w }); lastError = ""; } catch (e) { lastError = e.message; }
    inFlight = false;
    err.textContent = lastError;
  };
  const tick = () => {
    readPad();
    const c = command();
    cmd.textContent = `v ${c.v.toFixed(2)} m/s   w ${c.w.toFixed(2)} rad/s`;
    deadman.className = `deadman ${c.active ? "on" : "off"}`;
    deadman.textContent = c.active ? "deadman held — driving" : "released — robot stopped";
    const next = c.active && !input.joy ? { x: -c.w / limits.w, y: c.v / limits.v } : null;
    if (JSON.stringify(next) !== JSON.stringify(shown)) { shown = next; drawJoy(); }
    if (c.active) { sending = true; send(c.v, c.w); }
    else if (sending) { sending = false; send(0, 0, true); }
  };
  const timer = setInterval(tick, PERIOD_MS);
  const onPad = (ev) => { padInfo.textContent = `Gamepad connected: ${ev.gamepad.id.slice(0, 60)}`; };
  window.addEventListener("gamepadconnected", onPad);

  const state = h("dl.kv");
  const offState = ctx.live.on((s) => {
    if (!s || !s.velocity) return;
    clear(state, h("dt", "measured"), h("dd", `${s.velocity.v.toFixed(2)} m/s, ${fmt.deg(s.velocity.w)}/s`));
  });
  el.querySelector(".card").append(state);

  cleanup = () => {
    clearInterval(timer);
    window.removeEventListener("keydown", kd);
    window.removeEventListener("keyup", ku);
    window.removeEventListener("blur", blur);
    window.removeEventListener("gamepadconnected", onPad);
    if (sending) send(0, 0, true);
    offLive(); offState(); offGrid();
    view.destroy();
  };
}

export function unmount() { if (cleanup) cleanup(); cleanup = null; }
