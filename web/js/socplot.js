// A battery's state of charge over robot time as an SVG line with point markers (no library).
// The SVG namespace as the HTML parser assigns it to an <svg> (a URI is an identifier, nothing is
// fetched; taken from the parser so the page holds no outside address at all).
const NS = (() => { const t = document.createElement("template"); t.innerHTML = "<svg></svg>"; return t.content.firstChild.namespaceURI; })();
const W = 640, H = 220;
const PAD = { l: 44, r: 14, t: 12, b: 30 };
const MAX_MARKERS = 400; // beyond this the line alone is drawn (every point still on it)

function el(name, attrs = {}, text) {
  const e = document.createElementNS(NS, name);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, String(v));
  if (text !== undefined) e.textContent = text;
  return e;
}

/** An empty <svg> element to draw into. */
export function createSvg() { return document.createElementNS(NS, "svg"); }

/** A round step for about ``n`` ticks across ``span``. */
function niceStep(span, n) {
  const raw = span / n;
  const p = 10 ** Math.floor(Math.log10(raw));
  return [1, 2, 5, 10].map((m) => m * p).find((s) => s >= raw) || 10 * p;
}

/**
 * Draw ``points`` ([[robot_t_s, soc_percent], ...]) into ``svg`` (replacing what it held).
 * The x axis is robot time (minutes when the span is long), the y axis 0..100 %.
 * ``svg.dataset.points`` says how many points the line has, for tests and readers alike.
 */
export function drawSocPlot(svg, points, { minSoc = null } = {}) {
  svg.replaceChildren();
  svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
  svg.dataset.points = String(points.length);
  const x0 = PAD.l, x1 = W - PAD.r, y0 = H - PAD.b, y1 = PAD.t;
  const ts = points.map((p) => p[0]);
  let tMin = ts.length ? Math.min(...ts) : 0;
  let tMax = ts.length ? Math.max(...ts) : 1;
  if (tMax - tMin < 1e-6) { tMin -= 30; tMax += 30; }
  const minutes = tMax - tMin > 300;
  const unit = minutes ? 60 : 1;
  const sx = (t) => x0 + ((t - tMin) / (tMax - tMin)) * (x1 - x0);
  const sy = (soc) => y0 - (Math.max(0, Math.min(100, soc)) / 100) * (y0 - y1);

  const grid = el("g", { class: "soc-grid" });
  for (const v of [0, 25, 50, 75, 100]) {
    grid.append(el("line", { x1: x0, x2: x1, y1: sy(v), y2: sy(v) }));
    grid.append(el("text", { x: x0 - 6, y: sy(v) + 4, "text-anchor": "end" }, `${v}%`));
  }
  const step = niceStep((tMax - tMin) / unit, 6) * unit;
  for (let t = Math.ceil(tMin / step) * step; t <= tMax + 1e-9; t += step) {
    grid.append(el("line", { x1: sx(t), x2: sx(t), y1: y0, y2: y0 + 4 }));
    grid.append(el("text", { x: sx(t), y: y0 + 17, "text-anchor": "middle" }, (t / unit).toFixed(step / unit < 1 ? 1 : 0)));
  }
  grid.append(el("text", { x: x1, y: H - 2, "text-anchor": "end" }, `robot time (${minutes ? "min" : "s"})`));
  svg.append(grid);
  if (minSoc !== null) {
    svg.append(el("line", { class: "soc-min", x1: x0, x2: x1, y1: sy(minSoc), y2: sy(minSoc) }));
  }
  if (!points.length) {
    svg.append(el("text", { x: (x0 + x1) / 2, y: (y0 + y1) / 2, "text-anchor": "middle", class: "soc-empty" }, "no samples yet"));
    return;
  }
  svg.append(el("polyline", { class: "soc-line", points: points.map(([t, s]) => `${sx(t).toFixed(1)},${sy(s).toFixed(1)}`).join(" ") }));
  if (points.length <= MAX_MARKERS) {
    const marks = el("g", { class: "soc-points" });
    for (const [t, s] of points) {
      const c = el("circle", { cx: sx(t).toFixed(1), cy: sy(s).toFixed(1), r: 2.6 });
      c.append(el("title", {}, `${(t / unit).toFixed(1)} ${minutes ? "min" : "s"}: ${s.toFixed(1)} %`));
      marks.append(c);
    }
    svg.append(marks);
  }
}
