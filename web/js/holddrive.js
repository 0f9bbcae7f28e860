// Hold-to-drive: buttons that drive only while pressed, and a gamepad while its deadman (LB or RB)
// is held. Commands go to POST /api/robot/teleop every 50 ms while held (well inside the robot's
// deadman, which stops it by itself when they stop coming); releasing sends one stop. Speeds are
// requests: the robot clamps them to its limits and its collision monitor slows or stops them.
import { post } from "./api.js";
import { h } from "./ui.js";

const PERIOD_MS = 50;
// (share of the speed, share of the yaw rate, label, what it does): the forklift turns on the spot
// (steering at 90 deg, pivoting about the front rolls), handy for seeing all round while mapping
const DIRS = { f: [1, 0, "▲", "forward"], b: [-1, 0, "▼", "reverse"], l: [0, 1, "⟲", "turn left on the spot"],
  r: [0, -1, "⟳", "turn right on the spot"] };

/** A card of hold-to-drive buttons (ids ``drive-f|b|l|r``) and gamepad status; ``destroy()`` stops. */
export function holdToDrive({ enabled = true, v = 0.3, w = 0.4, onError = () => {} } = {}) {
  let held = null; // the button held, or null
  let sending = false;
  let inFlight = false;
  const padInfo = h("div.muted#drive-gamepad", "Gamepad: none (hold LB or RB and steer with the sticks).");
  const button = (key) => {
    const [, , label, title] = DIRS[key];
    const b = h("button.btn#drive-" + key, { type: "button", disabled: !enabled, title: `hold: ${title}` }, label);
    const release = () => { if (held === key) { held = null; tick(); } };
    b.addEventListener("pointerdown", (ev) => { if (!enabled) return; b.setPointerCapture(ev.pointerId); held = key; tick(); });
    b.addEventListener("pointerup", release);
    b.addEventListener("pointercancel", release);
    b.addEventListener("lostpointercapture", release);
    return b;
  };
  const send = async (cv, cw, force = false) => {
    if (inFlight && !force) return; // never queue commands behind a slow answer
    inFlight = true;
    try { await post("/api/robot/teleop", { v: cv, w: cw }); onError(""); } catch (e) { onError(e.message); }
    inFlight = false;
  };
  const pad = () => {
    const p = navigator.getGamepads ? [...navigator.getGamepads()].find(Boolean) : null;
    if (!p) return null;
    const pressed = (i) => !!p.buttons[i] && p.buttons[i].pressed;
    const dz = (x) => (Math.abs(x) < 0.12 ? 0 : x);
    const dead = pressed(4) || pressed(5);
    padInfo.textContent = `Gamepad: ${p.id.slice(0, 50)} — deadman ${dead ? "held" : "released"}`;
    return dead ? { v: -dz(p.axes[1] ?? 0) * v, w: -dz(p.axes[2] ?? p.axes[0] ?? 0) * w } : null;
  };
  const tick = () => {
    let c = null;
    if (held) { const [fv, fw] = DIRS[held]; c = { v: fv * v, w: fw * w }; }
    else if (enabled) c = pad();
    if (c) { sending = true; send(Math.round(c.v * 1000) / 1000, Math.round(c.w * 1000) / 1000); }
    else if (sending) { sending = false; send(0, 0, true); }
  };
  const timer = setInterval(tick, PERIOD_MS);
  const blur = () => { held = null; tick(); };
  window.addEventListener("blur", blur);
  const el = h("div.col",
    h("div.row", { style: { justifyContent: "center" } }, button("f")),
    h("div.row", { style: { justifyContent: "center", gap: "8px" } }, button("l"), button("b"), button("r")),
    padInfo);
  return {
    el,
    destroy() { clearInterval(timer); window.removeEventListener("blur", blur); if (sending) send(0, 0, true); },
  };
}
