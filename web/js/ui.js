// Small DOM helpers: element builder, toasts, number formatting.

/** h("div.card#x", {onclick}, child, ...) builds an element; strings become text nodes. */
export function h(spec, attrs, ...children) {
  const m = /^([a-z0-9]+)?((?:[.#][\w-]+)*)$/i.exec(spec) || [];
  const el = document.createElement(m[1] || "div");
  for (const part of (m[2] || "").match(/[.#][\w-]+/g) || []) {
    if (part[0] === ".") el.classList.add(part.slice(1)); else el.id = part.slice(1);
  }
  if (attrs && (typeof attrs !== "object" || attrs instanceof Node || Array.isArray(attrs))) {
    children.unshift(attrs);
    attrs = null;
  }
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k.startsWith("on")) el.addEventListener(k.slice(2), v);
    else if (k === "class") el.className = v;
    else if (k === "style" && typeof v === "object") Object.assign(el.style, v);
    else if (k === "dataset") Object.assign(el.dataset, v);
    else if (k in el && typeof v !== "string") el[k] = v;
    else el.setAttribute(k, v === true ? "" : v);
  }
  append(el, children);
  return el;
}

export function append(el, children) {
  for (const c of children.flat(Infinity)) {
    if (c === null || c === undefined || c === false) continue;
    el.appendChild(c instanceof Node ? c : document.createTextNode(String(c)));
  }
}

export function clear(el, ...children) { el.replaceChildren(); append(el, children); return el; }

export function toast(message, kind = "") {
  const box = document.getElementById("toasts");
  const t = h("div.toast", { class: `toast ${kind}`, role: "status" }, message);
  box.appendChild(t);
  setTimeout(() => t.remove(), kind === "bad" ? 6000 : 3500);
}

/** Run an async action from a button: disable it meanwhile, toast failures. */
export async function act(button, fn, okMessage) {
  if (button) button.disabled = true;
  try {
    const r = await fn();
    if (okMessage) toast(okMessage, "ok");
    return r;
  } catch (e) {
    toast(e.message || String(e), "bad");
    return undefined;
  } finally {
    if (button) button.disabled = false;
  }
}

export const fmt = {
  m: (v, d = 2) => (v === null || v === undefined ? "—" : `${Number(v).toFixed(d)} m`),
  cm: (v) => (v === null || v === undefined ? "—" : `${(v * 100).toFixed(1)} cm`),
  deg: (rad, d = 1) => (rad === null || rad === undefined ? "—" : `${((rad * 180) / Math.PI).toFixed(d)}°`),
  s: (v) => {
    if (v === null || v === undefined) return "—";
    if (v < 60) return `${v.toFixed(1)} s`;
    const m = Math.floor(v / 60);
    return `${m} min ${Math.round(v - 60 * m)} s`;
  },
  pct: (v) => (v === null || v === undefined ? "—" : `${Math.round(v * 100)} %`),
  time: (iso) => (iso ? new Date(iso).toLocaleString([], { dateStyle: "short", timeStyle: "medium" }) : "—"),
  short: (iso) => {
    if (!iso) return "—";
    const d = new Date(iso);
    const today = d.toDateString() === new Date().toDateString();
    return today ? d.toLocaleTimeString([], { hour12: false })
      : d.toLocaleString([], { month: "short", day: "numeric", hour: "2-digit", minute: "2-digit", hour12: false });
  },
  num: (v, d = 2) => (v === null || v === undefined ? "—" : Number(v).toFixed(d)),
};

export function badge(text, kind) { return h("span.badge", { class: `badge ${kind || text}` }, text); }

export function stepLabel(s) {
  switch (s.type) {
    case "navigate":
      return s.station ? `Navigate to ${s.station}` : `Navigate to (${fmt.num(s.pose?.x ?? s.goal?.x)}, ${fmt.num(s.pose?.y ?? s.goal?.y)})`;
    case "dock": return `Dock at ${s.station}`;
    case "lift": return `Lift forks to ${fmt.num(s.height)} m`;
    case "wait": return `Wait ${s.seconds} s`;
    default: return s.type;
  }
}
