// A 2-D map canvas: occupancy grid image, pan/zoom, world<->screen transforms and drawing helpers.
// World frame is the map frame (x right, y up). Views add overlays with `view.overlays.push(fn)`
// where fn(ctx, view) draws in world coordinates (1 unit = 1 m), and tools with `view.tool`.
import { FOOTPRINT } from "./footprint.js";

export function decodeGrid(g) {
  const bin = atob(g.data);
  const data = new Int8Array(bin.length);
  for (let i = 0; i < bin.length; i++) data[i] = (bin.charCodeAt(i) << 24) >> 24;
  return { ...g, data };
}

export function cellColor(v) {
  if (v < 0) return [205, 209, 214];
  const c = Math.round(255 - (v * 255) / 100);
  return [c, c, c];
}

export class MapView {
  constructor(container, { interactive = true } = {}) {
    this.container = container;
    this.canvas = document.createElement("canvas");
    container.appendChild(this.canvas);
    container.mapView = this; // reachable from tests and the devtools console
    this.ctx = this.canvas.getContext("2d");
    this.grid = null;
    this.image = null; // offscreen canvas, top row = highest y
    this.scale = 40; // px per metre
    this.cx = 0;
    this.cy = 0;
    this.overlays = [];
    this.labelBoxes = [];
    this.screenOverlays = [];
    this.tool = null; // {down(w, ev), move(w, ev), up(w, ev), cursor}
    this.onHover = null;
    this._fitted = false;
    this._raf = 0;
    this.interactive = interactive;
    this._ro = new ResizeObserver(() => this._resize());
    this._ro.observe(container);
    this._bind();
    this._resize();
  }

  destroy() {
    this._ro.disconnect();
    cancelAnimationFrame(this._raf);
    this.canvas.remove();
  }

  setGrid(grid) {
    const first = !this.grid || this.grid.width !== grid.width || this.grid.height !== grid.height ||
      this.grid.origin.x !== grid.origin.x || this.grid.origin.y !== grid.origin.y;
    this.grid = grid;
    this.image = document.createElement("canvas");
    this.image.width = grid.width;
    this.image.height = grid.height;
    this.imageData = this.image.getContext("2d").createImageData(grid.width, grid.height);
    this.repaintCells();
    if (first || !this._fitted) this.fit();
    this.redraw();
  }

  /** Repaint the offscreen image from grid.data (all cells, or the given flat indices). */
  repaintCells(indices) {
    const g = this.grid;
    const px = this.imageData.data;
    const paint = (i) => {
      const col = i % g.width;
      const row = (i - col) / g.width;
      const o = ((g.height - 1 - row) * g.width + col) * 4;
      const [r, gg, b] = cellColor(g.data[i]);
      px[o] = r; px[o + 1] = gg; px[o + 2] = b; px[o + 3] = 255;
    };
    if (indices) for (const i of indices) paint(i);
    else for (let i = 0; i < g.data.length; i++) paint(i);
    this.image.getContext("2d").putImageData(this.imageData, 0, 0);
    this.redraw();
  }

  get width() { return this.canvas.clientWidth; }
  get height() { return this.canvas.clientHeight; }

  fit() {
    if (!this.grid || !this.width) return;
    const g = this.grid;
    const w = g.width * g.resolution;
    const hgt = g.height * g.resolution;
    this.scale = Math.max(2, Math.min((this.width - 40) / w, (this.height - 40) / hgt));
    this.cx = g.origin.x + w / 2;
    this.cy = g.origin.y + hgt / 2;
    this._fitted = true;
    this.redraw();
  }

  /** Show the world box [x0, x1] x [y0, y1] with a margin in metres. */
  fitBox(x0, y0, x1, y1, margin = 1.0) {
    if (!this.width) return;
    const w = Math.max(x1 - x0 + 2 * margin, 1), hgt = Math.max(y1 - y0 + 2 * margin, 1);
    this.scale = Math.max(2, Math.min(200, Math.min(this.width / w, this.height / hgt)));
    this.cx = (x0 + x1) / 2;
    this.cy = (y0 + y1) / 2;
    this._fitted = true;
    this.redraw();
  }

  toScreen(x, y) { return [(x - this.cx) * this.scale + this.width / 2, this.height / 2 - (y - this.cy) * this.scale]; }
  toWorld(sx, sy) { return [(sx - this.width / 2) / this.scale + this.cx, (this.height / 2 - sy) / this.scale + this.cy]; }

  zoomAt(sx, sy, factor) {
    const [wx, wy] = this.toWorld(sx, sy);
    this.scale = Math.min(800, Math.max(1, this.scale * factor));
    const [nx, ny] = this.toWorld(sx, sy);
    this.cx += wx - nx;
    this.cy += wy - ny;
    this.redraw();
  }

  _resize() {
    const dpr = window.devicePixelRatio || 1;
    const w = this.container.clientWidth;
    const hgt = this.container.clientHeight;
    if (!w || !hgt) return;
    this.canvas.width = Math.round(w * dpr);
    this.canvas.height = Math.round(hgt * dpr);
    this.canvas.style.width = `${w}px`;
    this.canvas.style.height = `${hgt}px`;
    if (!this._fitted) this.fit();
    this.redraw();
  }

  _bind() {
    const c = this.canvas;
    let panning = null;
    const worldOf = (ev) => {
      const r = c.getBoundingClientRect();
      return this.toWorld(ev.clientX - r.left, ev.clientY - r.top);
    };
    c.addEventListener("contextmenu", (ev) => ev.preventDefault());
    c.addEventListener("pointerdown", (ev) => {
      if (!this.interactive) return;
      c.setPointerCapture(ev.pointerId);
      const w = worldOf(ev);
      if (ev.button === 0 && this.tool && this.tool.down && this.tool.down(w, ev) !== false) {
        this._toolActive = true;
        return;
      }
      panning = { x: ev.clientX, y: ev.clientY, cx: this.cx, cy: this.cy };
      c.style.cursor = "grabbing";
    });
    c.addEventListener("pointermove", (ev) => {
      const w = worldOf(ev);
      if (this.onHover) this.onHover(w);
      if (panning) {
        this.cx = panning.cx - (ev.clientX - panning.x) / this.scale;
        this.cy = panning.cy + (ev.clientY - panning.y) / this.scale;
        this.redraw();
      } else if (this._toolActive && this.tool && this.tool.move) {
        this.tool.move(w, ev);
      } else if (this.tool && this.tool.hover) {
        this.tool.hover(w, ev);
      }
    });
    const up = (ev) => {
      if (panning) { panning = null; c.style.cursor = this.tool?.cursor || "grab"; return; }
      if (this._toolActive) {
        this._toolActive = false;
        if (this.tool && this.tool.up) this.tool.up(worldOf(ev), ev);
      }
    };
    c.addEventListener("pointerup", up);
    c.addEventListener("pointercancel", up);
    c.addEventListener("dblclick", (ev) => { if (this.tool && this.tool.dblclick) this.tool.dblclick(worldOf(ev), ev); });
    c.addEventListener("wheel", (ev) => {
      if (!this.interactive) return;
      ev.preventDefault();
      const r = c.getBoundingClientRect();
      this.zoomAt(ev.clientX - r.left, ev.clientY - r.top, Math.exp(-ev.deltaY * 0.0015));
    }, { passive: false });
  }

  setTool(tool) {
    this.tool = tool;
    if (tool) tool.view = this;
    this.canvas.style.cursor = tool?.cursor || "grab";
    this.redraw();
  }

  redraw() {
    if (this._raf) return;
    this._raf = requestAnimationFrame(() => { this._raf = 0; this.draw(); });
  }

  /** Set the context to world coordinates (y up); line widths are then in metres. */
  worldTransform(ctx = this.ctx) {
    const dpr = window.devicePixelRatio || 1;
    const s = this.scale * dpr;
    ctx.setTransform(s, 0, 0, -s, dpr * (this.width / 2 - this.cx * this.scale), dpr * (this.height / 2 + this.cy * this.scale));
  }

  screenTransform(ctx = this.ctx) {
    const dpr = window.devicePixelRatio || 1;
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  }

  px(n) { return n / this.scale; } // a screen length in world units

  draw() {
    const ctx = this.ctx;
    this.labelBoxes = []; // screen boxes of this frame's labels and station marks (see label)
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = "#d9dee5";
    ctx.fillRect(0, 0, this.canvas.width, this.canvas.height);
    if (this.grid && this.image) {
      const g = this.grid;
      this.worldTransform();
      ctx.save();
      ctx.translate(g.origin.x, g.origin.y);
      ctx.rotate(g.origin.yaw || 0);
      ctx.scale(g.resolution, -g.resolution);
      ctx.translate(0, -g.height);
      ctx.imageSmoothingEnabled = this.scale * g.resolution < 2;
      ctx.shadowColor = "rgba(0,0,0,.18)";
      ctx.shadowBlur = 12;
      ctx.drawImage(this.image, 0, 0);
      ctx.restore();
      this.drawScaleBar();
    }
    for (const fn of this.overlays) {
      this.worldTransform();
      ctx.save();
      try { fn(ctx, this); } catch (e) { console.error(e); }
      ctx.restore();
    }
    for (const fn of this.screenOverlays) {
      this.screenTransform();
      ctx.save();
      try { fn(ctx, this); } catch (e) { console.error(e); }
      ctx.restore();
    }
    if (this.tool && this.tool.draw) {
      this.worldTransform();
      ctx.save();
      this.tool.draw(ctx, this);
      ctx.restore();
    }
  }

  drawScaleBar() {
    const ctx = this.ctx;
    this.screenTransform();
    const target = 120 / this.scale;
    const steps = [0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50];
    const m = steps.find((s) => s >= target / 2) || 50;
    const len = m * this.scale;
    const x = this.width - len - 16;
    const y = this.height - 40;
    ctx.fillStyle = "rgba(255,255,255,.85)";
    ctx.fillRect(x - 6, y - 16, len + 12, 24);
    ctx.strokeStyle = "#333";
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.moveTo(x, y - 4); ctx.lineTo(x, y); ctx.lineTo(x + len, y); ctx.lineTo(x + len, y - 4);
    ctx.stroke();
    ctx.fillStyle = "#333";
    ctx.font = "11px system-ui, sans-serif";
    ctx.textAlign = "center";
    ctx.fillText(`${m} m`, x + len / 2, y - 5);
  }

  // --- drawing helpers (world coordinates) -------------------------------------------------
  polyline(ctx, pts, color, widthPx = 2, dash = null) {
    if (!pts || pts.length < 2) return;
    ctx.strokeStyle = color;
    ctx.lineWidth = this.px(widthPx);
    ctx.lineJoin = "round";
    ctx.lineCap = "round";
    if (dash) ctx.setLineDash(dash.map((d) => this.px(d)));
    ctx.beginPath();
    ctx.moveTo(pts[0][0], pts[0][1]);
    for (let i = 1; i < pts.length; i++) ctx.lineTo(pts[i][0], pts[i][1]);
    ctx.stroke();
    ctx.setLineDash([]);
  }

  points(ctx, pts, color, radiusPx = 2) {
    if (!pts) return;
    ctx.fillStyle = color;
    const r = this.px(radiusPx);
    for (const p of pts) ctx.fillRect(p[0] - r, p[1] - r, 2 * r, 2 * r);
  }

  arrow(ctx, x, y, yaw, lengthM, color, widthPx = 3) {
    const ex = x + Math.cos(yaw) * lengthM;
    const ey = y + Math.sin(yaw) * lengthM;
    ctx.strokeStyle = color;
    ctx.fillStyle = color;
    ctx.lineWidth = this.px(widthPx);
    ctx.lineCap = "round";
    ctx.beginPath(); ctx.moveTo(x, y); ctx.lineTo(ex, ey); ctx.stroke();
    const head = Math.max(this.px(10), lengthM * 0.25);
    ctx.beginPath();
    ctx.moveTo(ex + Math.cos(yaw) * head * 0.3, ey + Math.sin(yaw) * head * 0.3);
    ctx.lineTo(ex - Math.cos(yaw - 0.5) * head, ey - Math.sin(yaw - 0.5) * head);
    ctx.lineTo(ex - Math.cos(yaw + 0.5) * head, ey - Math.sin(yaw + 0.5) * head);
    ctx.closePath();
    ctx.fill();
  }

  /** The forklift footprint (chassis + forks) at a pose; `ghost` draws an outline only. */
  robot(ctx, pose, { fill = "#f5a623", stroke = "#7a4d00", ghost = false, alpha = 1 } = {}) {
    if (!pose) return;
    ctx.save();
    ctx.globalAlpha = alpha;
    ctx.translate(pose.x, pose.y);
    ctx.rotate(pose.yaw);
    const poly = (pts) => {
      ctx.beginPath();
      ctx.moveTo(pts[0][0], pts[0][1]);
      for (let i = 1; i < pts.length; i++) ctx.lineTo(pts[i][0], pts[i][1]);
      ctx.closePath();
    };
    ctx.lineWidth = this.px(1.5);
    ctx.strokeStyle = stroke;
    if (ghost) ctx.setLineDash([this.px(4), this.px(3)]);
    for (const t of FOOTPRINT.tines) {
      poly(t);
      if (!ghost) { ctx.fillStyle = "#5f6b78"; ctx.fill(); }
      ctx.stroke();
    }
    poly(FOOTPRINT.chassis);
    if (!ghost) { ctx.fillStyle = fill; ctx.fill(); }
    ctx.stroke();
    ctx.setLineDash([]);
    if (!ghost) {
      // rear steered wheel and the front axle (base_link)
      ctx.fillStyle = "#2b2b2b";
      ctx.fillRect(-FOOTPRINT.wheelbase - 0.08, -0.04, 0.16, 0.08);
      ctx.strokeStyle = "#2b2b2b";
      ctx.lineWidth = this.px(2);
      ctx.beginPath(); ctx.moveTo(0, -0.28); ctx.lineTo(0, 0.28); ctx.stroke();
      ctx.beginPath(); ctx.arc(0, 0, this.px(3.5), 0, Math.PI * 2); ctx.fillStyle = "#fff"; ctx.fill(); ctx.stroke();
      // heading chevron on the chassis
      ctx.fillStyle = "rgba(255,255,255,.85)";
      ctx.beginPath(); ctx.moveTo(-0.15, 0); ctx.lineTo(-0.45, 0.14); ctx.lineTo(-0.45, -0.14); ctx.closePath(); ctx.fill();
    }
    ctx.restore();
  }

  /**
   * A label in screen pixels at a world point, placed where it covers no earlier label or mark of
   * this frame: the first free one of the offsets around the point (``dx``/``dy`` first), then the
   * same at a smaller font; if none is free it is left out (``force``: drawn where asked anyway).
   * Returns the label's screen box, or null when left out.
   */
  label(ctx, x, y, text, { color = "#18212b", bg = "rgba(255,255,255,.85)", dy = -14, dx = 0, font = "12px system-ui, sans-serif", align = "center", force = false } = {}) {
    const [px, py] = this.toScreen(x, y);
    ctx.save();
    this.screenTransform(ctx);
    const size = Number(/(\d+)px/.exec(font)?.[1] || 12);
    let spot = null;
    for (const s of [size, Math.max(8, size - 2)]) {
      ctx.font = font.replace(/\d+px/, `${s}px`);
      const w = ctx.measureText(text).width + 8;
      const hgt = s + 4;
      const first = [dx + (align === "left" ? w / 2 : 0), dy];
      const around = [[0, -(hgt / 2 + 6)], [0, hgt / 2 + 7], [w / 2 + 9, 0], [-(w / 2 + 9), 0],
        [w / 2 + 4, -(hgt / 2 + 6)], [-(w / 2 + 4), -(hgt / 2 + 6)], [w / 2 + 4, hgt / 2 + 7], [-(w / 2 + 4), hgt / 2 + 7],
        [0, -(hgt * 1.5 + 8)], [0, hgt * 1.5 + 9]];
      for (const [ox, oy] of [first, ...around]) {
        const box = { x0: px + ox - w / 2, y0: py + oy - hgt / 2, x1: px + ox + w / 2, y1: py + oy + hgt / 2 };
        if (!this.labelBoxes.some((b) => boxesOverlap(b, box))) { spot = { box, s }; break; }
      }
      if (spot) break;
    }
    if (!spot && force) {
      ctx.font = font;
      const w = ctx.measureText(text).width + 8;
      const cx = px + dx + (align === "left" ? w / 2 : 0);
      spot = { box: { x0: cx - w / 2, y0: py + dy - (size + 4) / 2, x1: cx + w / 2, y1: py + dy + (size + 4) / 2 }, s: size };
    }
    if (spot) {
      const { box, s } = spot;
      this.labelBoxes.push({ ...box, text });
      ctx.font = font.replace(/\d+px/, `${s}px`);
      ctx.fillStyle = bg;
      ctx.fillRect(box.x0, box.y0, box.x1 - box.x0, box.y1 - box.y0);
      ctx.fillStyle = color;
      ctx.textAlign = "center";
      ctx.textBaseline = "middle";
      ctx.fillText(text, (box.x0 + box.x1) / 2, (box.y0 + box.y1) / 2 + 0.5);
    }
    ctx.restore();
    return spot ? spot.box : null;
  }

  stations(ctx, stations, { selected = null, color = "#6f42c1", labels = this.scale >= 30 } = {}) {
    const all = Object.entries(stations || {});
    // every mark first, so no label covers another station; the selected station's label first
    for (const [, p] of all) {
      const [sx, sy] = this.toScreen(p.x, p.y);
      this.labelBoxes.push({ x0: sx - 6, y0: sy - 6, x1: sx + 6, y1: sy + 6, mark: true });
    }
    all.sort(([a], [b]) => (b === selected) - (a === selected));
    for (const [name, p] of all) {
      const sel = name === selected;
      ctx.save();
      ctx.translate(p.x, p.y);
      ctx.rotate(p.yaw);
      const r = this.px(sel ? 9 : 7);
      ctx.fillStyle = sel ? "#f5a623" : color;
      ctx.strokeStyle = "#fff";
      ctx.lineWidth = this.px(1.5);
      ctx.beginPath();
      ctx.moveTo(r * 1.6, 0); ctx.lineTo(-r, r); ctx.lineTo(-r * 0.4, 0); ctx.lineTo(-r, -r); ctx.closePath();
      ctx.fill(); ctx.stroke();
      ctx.restore();
      if (labels || sel) this.label(ctx, p.x, p.y, name, { color: sel ? "#7a4d00" : "#3d2466", force: sel });
    }
  }

  zones(ctx, zones) {
    for (const z of zones || []) {
      if (!z.polygon || z.polygon.length < 3) continue;
      const keep = z.kind === "keepout";
      ctx.beginPath();
      ctx.moveTo(z.polygon[0][0], z.polygon[0][1]);
      for (const p of z.polygon.slice(1)) ctx.lineTo(p[0], p[1]);
      ctx.closePath();
      ctx.fillStyle = keep ? "rgba(208,52,44,.16)" : "rgba(212,136,6,.14)";
      ctx.fill();
      ctx.strokeStyle = keep ? "rgba(208,52,44,.8)" : "rgba(212,136,6,.85)";
      ctx.lineWidth = this.px(1.5);
      ctx.setLineDash([this.px(6), this.px(4)]);
      ctx.stroke();
      ctx.setLineDash([]);
      const cx = Math.min(...z.polygon.map((p) => p[0]));
      const cy = Math.min(...z.polygon.map((p) => p[1]));
      const text = keep ? `✕ ${z.name}` : `${z.name} ≤ ${z.max_speed_mps ?? "?"} m/s`;
      if (this.scale >= 30) this.label(ctx, cx, cy, text, { color: keep ? "#8f1d17" : "#7a4d00", bg: "rgba(255,255,255,.7)", dy: -10, dx: 3, align: "left", font: "11px system-ui, sans-serif" });
    }
  }
}

function boxesOverlap(a, b) {
  return a.x0 < b.x1 && b.x0 < a.x1 && a.y0 < b.y1 && b.y0 < a.y1;
}

/** RViz-style press-and-drag pose tool: press sets the position, dragging sets the heading. */
export function poseDragTool(color, onPose) {
  let start = null;
  let yaw = 0;
  let moved = false;
  return {
    cursor: "crosshair",
    down(w) { start = w; yaw = 0; moved = false; return true; },
    move(w) {
      if (!start) return;
      const dx = w[0] - start[0];
      const dy = w[1] - start[1];
      if (Math.hypot(dx, dy) > 0.05) { yaw = Math.atan2(dy, dx); moved = true; }
      this.view?.redraw();
    },
    up() {
      if (!start) return;
      const s = start;
      start = null;
      this.view?.redraw();
      onPose({ x: s[0], y: s[1], yaw, dragged: moved });
    },
    draw(ctx, view) {
      if (!start) return;
      view.robot(ctx, { x: start[0], y: start[1], yaw }, { ghost: true, stroke: color });
      view.arrow(ctx, start[0], start[1], yaw, 1.0, color, 3);
      ctx.beginPath();
      ctx.arc(start[0], start[1], view.px(5), 0, Math.PI * 2);
      ctx.fillStyle = color;
      ctx.fill();
    },
  };
}
