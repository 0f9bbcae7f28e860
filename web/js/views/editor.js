// Map editor: pen and eraser (occupied, free, unknown), polygons (fill, keep-out and speed zones),
// stations (place, name, move, delete), undo/redo, save as a new version, restore or activate a
// version, import and export ROS map files. Edits are local until saved; a save sends the net
// difference to the head version as one edit request, which the server stores as a new version.
import { api, download, get, post } from "../api.js";
import { MapView } from "../mapview.js";
import { act, badge, clear, fmt, h, toast } from "../ui.js";

const VALUES = { occupied: 100, free: 0, unknown: -1 };
let cleanup = null;

const clone = (x) => JSON.parse(JSON.stringify(x));

export function mount(el, ctx) {
  const canEdit = ctx.can("admin");
  const st = {
    name: null, info: null, base: null, grid: null, stations: {}, zones: [],
    undo: [], redo: [], tool: "pan", value: "occupied", brush: 2, polyAction: "keepout",
    poly: [], hover: null, selected: null, selectedZone: null,
  };
  const mapBox = h("div.mapbox", { style: { height: "calc(100vh - 56px - 32px - 120px)" } });
  const toolbar = h("div.toolbar#editor-toolbar");
  const side = h("div.side");
  const coords = h("div.map-coords.mono", "—");
  el.append(
    h("div.page-head", h("h2", "Map editor"), h("select#editor-map", { onchange: (ev) => load(ev.target.value) }),
      h("span.muted#editor-version"), h("span.spacer"), h("span#editor-dirty.muted")),
    !canEdit ? h("div.locked-note", "Read only: editing maps needs the admin role.") : "",
    toolbar,
    h("div.split", { style: { gridTemplateColumns: "minmax(0, 1fr) 380px" } }, mapBox, side));
  mapBox.append(coords);
  const view = new MapView(mapBox);
  view.onHover = (w) => { coords.textContent = `x ${w[0].toFixed(2)}  y ${w[1].toFixed(2)}`; };

  // --- geometry ---
  const toCell = (x, y) => {
    const g = st.grid, o = g.origin, c = Math.cos(-o.yaw || 0), s = Math.sin(-o.yaw || 0);
    const dx = x - o.x, dy = y - o.y;
    return [Math.floor((c * dx - s * dy) / g.resolution), Math.floor((s * dx + c * dy) / g.resolution)];
  };
  const cellCentre = (col, row) => {
    const g = st.grid, o = g.origin, c = Math.cos(o.yaw || 0), s = Math.sin(o.yaw || 0);
    const lx = (col + 0.5) * g.resolution, ly = (row + 0.5) * g.resolution;
    return [o.x + c * lx - s * ly, o.y + s * lx + c * ly];
  };
  const inside = (pt, poly) => {
    let r = false;
    for (let i = 0, j = poly.length - 1; i < poly.length; j = i++) {
      const [xi, yi] = poly[i], [xj, yj] = poly[j];
      if ((yi > pt[1]) !== (yj > pt[1]) && pt[0] < ((xj - xi) * (pt[1] - yi)) / (yj - yi) + xi) r = !r;
    }
    return r;
  };

  // --- commands (undo/redo) ---
  const applyCells = (idx, vals) => { const d = st.grid.data; for (let i = 0; i < idx.length; i++) d[idx[i]] = vals[i]; view.repaintCells(idx); };
  const push = (cmd) => { st.undo.push(cmd); st.redo = []; update(); };
  const undo = () => {
    const c = st.undo.pop(); if (!c) return;
    if (c.kind === "cells") applyCells(c.idx, c.old); else { st.stations = clone(c.before.stations); st.zones = clone(c.before.zones); }
    st.redo.push(c); update();
  };
  const redo = () => {
    const c = st.redo.pop(); if (!c) return;
    if (c.kind === "cells") applyCells(c.idx, c.idx.map(() => c.val)); else { st.stations = clone(c.after.stations); st.zones = clone(c.after.zones); }
    st.undo.push(c); update();
  };
  const meta = () => ({ stations: clone(st.stations), zones: clone(st.zones) });
  const changeMeta = (fn) => { const before = meta(); fn(); push({ kind: "meta", before, after: meta() }); };

  /** Set cells (flat indices) to a value as one undoable command. */
  const setCells = (indices, val) => {
    const d = st.grid.data;
    const idx = [...indices].filter((i) => d[i] !== val);
    if (!idx.length) return;
    const old = idx.map((i) => d[i]);
    applyCells(idx, idx.map(() => val));
    push({ kind: "cells", idx, old, val });
  };

  // --- tools ---
  let stroke = null;
  const brushCells = (w) => {
    const g = st.grid, [c0, r0] = toCell(w[0], w[1]), r = st.brush - 1, out = [];
    for (let dr = -r; dr <= r; dr++) for (let dc = -r; dc <= r; dc++) {
      if (dr * dr + dc * dc > r * r + 0.5) continue;
      const c = c0 + dc, rr = r0 + dr;
      if (c >= 0 && rr >= 0 && c < g.width && rr < g.height) out.push(rr * g.width + c);
    }
    return out;
  };
  const paintAt = (w, val) => {
    const d = st.grid.data;
    const changed = [];
    // interpolate from the last pointer position so a fast stroke leaves no gaps
    const last = stroke.last || w;
    const n = Math.max(1, Math.ceil(Math.hypot(w[0] - last[0], w[1] - last[1]) / (st.grid.resolution * 0.5)));
    for (let k = 1; k <= n; k++) {
      const p = [last[0] + ((w[0] - last[0]) * k) / n, last[1] + ((w[1] - last[1]) * k) / n];
      for (const i of brushCells(p)) {
        if (!stroke.old.has(i)) stroke.old.set(i, d[i]);
        if (d[i] !== val) { d[i] = val; changed.push(i); }
      }
    }
    stroke.last = w;
    if (changed.length) view.repaintCells(changed);
  };
  const paintTool = (eraser) => ({
    cursor: "crosshair",
    down(w) { if (!canEdit) return false; stroke = { old: new Map(), val: eraser ? VALUES.free : VALUES[st.value] }; paintAt(w, stroke.val); return true; },
    move(w) { if (stroke) paintAt(w, stroke.val); },
    hover(w) { st.hover = w; view.redraw(); },
    up() {
      if (!stroke) return;
      const idx = [...stroke.old.keys()].filter((i) => stroke.old.get(i) !== stroke.val);
      if (idx.length) push({ kind: "cells", idx, old: idx.map((i) => stroke.old.get(i)), val: stroke.val });
      stroke = null;
    },
    draw(c) {
      if (!st.hover || !st.grid) return;
      c.beginPath();
      c.arc(st.hover[0], st.hover[1], Math.max(st.brush - 0.5, 0.5) * st.grid.resolution, 0, Math.PI * 2);
      c.strokeStyle = eraser ? "#1f6feb" : "#d0342c";
      c.lineWidth = view.px(1.5);
      c.stroke();
    },
  });
  const closePolygon = () => {
    const poly = st.poly.map((p) => [Math.round(p[0] * 1000) / 1000, Math.round(p[1] * 1000) / 1000]);
    st.poly = [];
    if (poly.length < 3) { toast("A polygon needs at least 3 points", "bad"); view.redraw(); return; }
    const a = st.polyAction;
    if (a === "keepout" || a === "speed") {
      const nameEl = el.querySelector("#zone-name");
      let name = (nameEl.value || "").trim() || `${a}_${st.zones.length + 1}`;
      if (st.zones.some((z) => z.name === name)) name = `${name}_${st.zones.length + 1}`;
      const speed = Number(el.querySelector("#zone-speed").value) || 0.3;
      st.selectedZone = name; // selected and scrolled into view in the zone list (renderSide)
      changeMeta(() => st.zones.push({ name, kind: a, polygon: poly, max_speed_mps: a === "speed" ? speed : null }));
      nameEl.value = "";
      toast(`Zone ${name} added`, "ok");
    } else {
      const g = st.grid, xs = poly.map((p) => p[0]), ys = poly.map((p) => p[1]);
      const corners = [[Math.min(...xs), Math.min(...ys)], [Math.max(...xs), Math.max(...ys)], [Math.min(...xs), Math.max(...ys)], [Math.max(...xs), Math.min(...ys)]].map((p) => toCell(p[0], p[1]));
      const c0 = Math.max(0, Math.min(...corners.map((c) => c[0]))), c1 = Math.min(g.width - 1, Math.max(...corners.map((c) => c[0])));
      const r0 = Math.max(0, Math.min(...corners.map((c) => c[1]))), r1 = Math.min(g.height - 1, Math.max(...corners.map((c) => c[1])));
      const idx = [];
      for (let r = r0; r <= r1; r++) for (let c = c0; c <= c1; c++) if (inside(cellCentre(c, r), poly)) idx.push(r * g.width + c);
      setCells(idx, VALUES[a]);
    }
    view.redraw();
  };
  const polygonTool = {
    cursor: "crosshair",
    down(w) {
      if (!canEdit) return false;
      const first = st.poly[0];
      if (first && st.poly.length >= 3 && Math.hypot(w[0] - first[0], w[1] - first[1]) < view.px(10)) { closePolygon(); return true; }
      st.poly.push(w); view.redraw(); return true;
    },
    hover(w) { st.hover = w; view.redraw(); },
    dblclick() {
      const n = st.poly.length;
      if (n >= 2 && Math.hypot(st.poly[n - 1][0] - st.poly[n - 2][0], st.poly[n - 1][1] - st.poly[n - 2][1]) < view.px(6)) st.poly.pop();
      if (st.poly.length >= 3) closePolygon();
    },
    draw(c) {
      if (!st.poly.length) return;
      const pts = [...st.poly, ...(st.hover ? [st.hover] : [])];
      view.polyline(c, pts, "#6f42c1", 2, [5, 3]);
      view.points(c, st.poly, "#6f42c1", 3.5);
    },
  };
  let drag = null;
  const hitStation = (w) => {
    let best = null, bd = Math.max(0.35, view.px(12));
    for (const [n, p] of Object.entries(st.stations)) { const d = Math.hypot(p.x - w[0], p.y - w[1]); if (d < bd) { bd = d; best = n; } }
    return best;
  };
  const stationTool = {
    cursor: "crosshair",
    down(w) {
      if (!canEdit) return false;
      const hit = hitStation(w);
      const before = meta();
      if (hit) { drag = { name: hit, mode: "move", before, dx: st.stations[hit].x - w[0], dy: st.stations[hit].y - w[1] }; }
      else {
        let i = 1; while (st.stations[`station_${i}`]) i++;
        const name = `station_${i}`;
        st.stations[name] = { x: w[0], y: w[1], yaw: 0 };
        drag = { name, mode: "new", before, start: w };
      }
      st.selected = drag.name; renderSide(); view.redraw();
      return true;
    },
    move(w, ev) {
      if (!drag) return;
      const p = st.stations[drag.name];
      if (drag.mode === "new") {
        if (Math.hypot(w[0] - drag.start[0], w[1] - drag.start[1]) > 0.05) p.yaw = Math.atan2(w[1] - drag.start[1], w[0] - drag.start[0]);
      } else if (ev.shiftKey) { p.yaw = Math.atan2(w[1] - p.y, w[0] - p.x); }
      else { p.x = w[0] + drag.dx; p.y = w[1] + drag.dy; }
      view.redraw();
    },
    up() {
      if (!drag) return;
      const p = st.stations[drag.name];
      p.x = Math.round(p.x * 1000) / 1000; p.y = Math.round(p.y * 1000) / 1000; p.yaw = Math.round(p.yaw * 10000) / 10000;
      const after = meta();
      if (JSON.stringify(after) !== JSON.stringify(drag.before)) push({ kind: "meta", before: drag.before, after });
      drag = null; renderSide();
    },
  };
  const TOOLS = { pan: null, pen: paintTool(false), eraser: paintTool(true), polygon: polygonTool, station: stationTool };
  const setTool = (t) => { st.tool = t; st.poly = []; view.setTool(TOOLS[t]); renderToolbar(); };

  view.overlays.push((c) => {
    view.zones(c, st.zones);
    view.stations(c, st.stations, { selected: st.selected });
  });

  // --- toolbar ---
  function renderToolbar() {
    const tb = (t, label, title) => h("button.btn", { type: "button", id: `tool-${t}`, class: `btn${st.tool === t ? " active" : ""}`, title, disabled: t !== "pan" && !canEdit, onclick: () => setTool(t) }, label);
    const sel = (id, value, options, onchange) => h("select", { id, onchange: (ev) => onchange(ev.target.value) },
      options.map(([v, l]) => h("option", { value: v, selected: v === value }, l)));
    clear(toolbar,
      tb("pan", "✥ Pan", "drag to pan, wheel to zoom"),
      tb("pen", "✎ Pen", "paint cells with the chosen value"),
      tb("eraser", "⌫ Eraser", "paint cells free"),
      tb("polygon", "⬠ Polygon", "click the corners; click the first corner or double-click to close"),
      tb("station", "⚑ Station", "click (and drag for heading) to place; drag a station to move it, shift-drag to turn it"),
      h("span.sep"),
      st.tool === "pen" ? [h("label", "value"), sel("pen-value", st.value, [["occupied", "Occupied"], ["free", "Free"], ["unknown", "Unknown"]], (v) => { st.value = v; })] : null,
      st.tool === "pen" || st.tool === "eraser" ? [h("label", "brush"), sel("brush-size", String(st.brush), [["1", "1 cell"], ["2", "3 cells"], ["3", "5 cells"], ["5", "9 cells"], ["8", "15 cells"]], (v) => { st.brush = Number(v); })] : null,
      st.tool === "polygon" ? [h("label", "polygon"), sel("poly-action", st.polyAction, [["keepout", "Keep-out zone"], ["speed", "Speed zone"], ["occupied", "Fill occupied"], ["free", "Fill free"], ["unknown", "Fill unknown"]], (v) => { st.polyAction = v; renderToolbar(); }),
        h("input#zone-name", { placeholder: "zone name", style: { width: "120px" }, hidden: !["keepout", "speed"].includes(st.polyAction) }),
        h("input#zone-speed", { type: "number", step: "0.05", min: "0.05", max: "2", value: "0.3", title: "max speed m/s", style: { width: "70px" }, hidden: st.polyAction !== "speed" })] : null,
      h("span.sep"),
      h("button.btn#btn-undo", { type: "button", disabled: !st.undo.length, onclick: undo, title: "Ctrl+Z" }, "↶ Undo"),
      h("button.btn#btn-redo", { type: "button", disabled: !st.redo.length, onclick: redo, title: "Ctrl+Y" }, "↷ Redo"),
      h("span.sep"),
      h("input#save-note", { placeholder: "what changed (note)", style: { width: "180px" }, disabled: !canEdit }),
      h("label.check", h("input#save-activate", { type: "checkbox", disabled: !canEdit }), "activate"),
      h("button.btn.primary#btn-save", { type: "button", disabled: !canEdit, onclick: (ev) => act(ev.currentTarget, save) }, "Save as new version"),
      h("button.btn", { type: "button", onclick: () => view.fit() }, "⤢ Fit"));
  }

  // --- side panel: stations, zones, versions, import/export ---
  function renderSide() {
    const sel = st.selected && st.stations[st.selected] ? st.selected : null;
    const stationForm = sel ? stationEditor(sel) : h("div.muted", "Select a station on the map or in the list.");
    const names = Object.keys(st.stations).sort();
    const versions = (st.info?.versions || []).slice().reverse();
    clear(side,
      h("div.card", h("h3", `Stations (${names.length})`),
        h("div.scroll", { style: { maxHeight: "160px" } }, h("table.list#station-list", names.map((n) => h("tr.click", {
          class: `click${n === sel ? " sel" : ""}`, dataset: { name: n }, onclick: () => { st.selected = n; renderSide(); view.redraw(); },
        }, h("td", n), h("td.mono", `${fmt.num(st.stations[n].x)}, ${fmt.num(st.stations[n].y)}`), h("td.mono", fmt.deg(st.stations[n].yaw, 0)))))),
        h("div", { style: { marginTop: "10px" } }, stationForm)),
      h("div.card", h("h3", `Zones (${st.zones.length})`),
        h("div.scroll", { style: { maxHeight: "130px" } }, h("table.list#zone-list", st.zones.map((z) => h("tr.click", {
          class: `click${z.name === st.selectedZone ? " sel" : ""}`, dataset: { name: z.name },
          onclick: () => { st.selectedZone = z.name; renderSide(); view.redraw(); } },
          h("td", z.name), h("td", badge(z.kind === "keepout" ? "keep-out" : `≤ ${z.max_speed_mps} m/s`, z.kind === "keepout" ? "bad" : "warn")),
          h("td", h("button.btn.small.danger", { type: "button", disabled: !canEdit, onclick: () => changeMeta(() => { st.zones = st.zones.filter((q) => q.name !== z.name); }) }, "✕"))))))),
      h("div.card", h("h3", "Versions"),
        h("div.scroll#version-list", { style: { maxHeight: "220px" } }, versions.map((v) => {
          const isHead = v.id === st.info.version_id;
          const isActive = v.id === st.info.active_version_id;
          return h("div.version", { dataset: { version: v.version } },
            h("div.row", h("b", `v${v.version}`), isHead ? badge("head", "info") : null, isActive ? badge("active", "ok") : null,
              h("span.spacer"),
              !isHead ? h("button.btn.small", { type: "button", disabled: !canEdit, title: "make this version the newest again", onclick: (ev) => act(ev.currentTarget, () => restore(v.version)) }, "Restore") : null,
              !isActive ? h("button.btn.small", { type: "button", disabled: !canEdit, title: "give the robot this version", onclick: (ev) => act(ev.currentTarget, () => activate(v.version)) }, "Activate") : null),
            h("div", v.note || ""),
            h("div.muted", { style: { fontSize: "11.5px" } }, `${v.created_by} · ${fmt.short(v.created_at)}`));
        }))),
      h("div.card", h("h3", "ROS map files"),
        h("div.row", h("button.btn#btn-export", { type: "button", onclick: (ev) => act(ev.currentTarget, () => download(`/api/maps/${encodeURIComponent(st.name)}/download?version=${st.info.version}`, `${st.name}.zip`)) }, "⇩ Export zip (YAML + image + stations)")),
        h("div.col", { style: { marginTop: "10px" } },
          h("label", "Import: a zip, or the YAML with its PGM/PNG image (and optional .stations.yaml)"),
          h("input#import-files", { type: "file", multiple: true, accept: ".zip,.yaml,.yml,.pgm,.png", disabled: !canEdit }),
          h("div.row", h("input#import-name", { placeholder: "map name", disabled: !canEdit, style: { flex: 1 } }),
            h("button.btn#btn-import", { type: "button", disabled: !canEdit, onclick: (ev) => act(ev.currentTarget, importFiles) }, "⇧ Import")))));
    // the selected zone (a new one is selected) is visible in its scrolled list, not below the fold
    const zoneRow = side.querySelector("#zone-list tr.sel");
    if (zoneRow) scrollIntoList(zoneRow);
  }

  /** Scroll the row's own list (not the page) so the row is fully visible. */
  function scrollIntoList(row) {
    const box = row.closest(".scroll");
    const r = row.getBoundingClientRect(), b = box.getBoundingClientRect();
    if (r.top < b.top) box.scrollTop -= b.top - r.top;
    else if (r.bottom > b.bottom) box.scrollTop += r.bottom - b.bottom;
  }

  function stationEditor(name) {
    const p = st.stations[name];
    const nameIn = h("input#station-name", { value: name });
    const num = (id, v) => h("input", { id, type: "number", step: "0.05", value: String(Math.round(v * 1000) / 1000), style: { width: "80px" } });
    const xi = num("station-x", p.x), yi = num("station-y", p.y), yawi = num("station-yaw", (p.yaw * 180) / Math.PI);
    return h("div.col",
      h("div.row", h("label", "name"), nameIn),
      h("div.row", h("label", "x"), xi, h("label", "y"), yi, h("label", "yaw°"), yawi),
      h("div.row",
        h("button.btn.small#btn-station-apply", { type: "button", disabled: !canEdit, onclick: () => {
          const nn = nameIn.value.trim();
          if (!/^[\w.-]+$/.test(nn)) { toast("A station name uses letters, digits, '_', '-' and '.'", "bad"); return; }
          if (nn !== name && st.stations[nn]) { toast(`There already is a station ${nn}`, "bad"); return; }
          if (nn !== name && name === "start") { toast("The start station cannot be renamed (move it instead)", "bad"); return; }
          changeMeta(() => {
            delete st.stations[name];
            st.stations[nn] = { x: Number(xi.value), y: Number(yi.value), yaw: (Number(yawi.value) * Math.PI) / 180 };
          });
          st.selected = nn; renderSide();
        } }, "Apply"),
        h("button.btn.small.danger#btn-station-delete", { type: "button", disabled: !canEdit || name === "start", title: name === "start" ? "the start station cannot be removed" : "", onclick: () => {
          changeMeta(() => { delete st.stations[name]; }); st.selected = null; renderSide();
        } }, "Delete")));
  }

  // --- diff and save ---
  function diffOps() {
    const ops = [];
    const g = st.grid, b = st.base.data, d = g.data;
    const byVal = { occupied: [], free: [], unknown: [] };
    for (let i = 0; i < d.length; i++) {
      if (d[i] === b[i]) continue;
      const key = d[i] < 0 ? "unknown" : d[i] === 0 ? "free" : "occupied";
      byVal[key].push([i % g.width, Math.floor(i / g.width)]);
    }
    for (const [value, cells] of Object.entries(byVal)) if (cells.length) ops.push({ op: "cells", cells, value });
    const bs = st.base.stations;
    for (const n of Object.keys(bs)) if (!st.stations[n]) ops.push({ op: "remove_station", name: n });
    for (const [n, p] of Object.entries(st.stations)) {
      const q = bs[n];
      if (!q || Math.abs(q.x - p.x) > 1e-6 || Math.abs(q.y - p.y) > 1e-6 || Math.abs(q.yaw - p.yaw) > 1e-6) ops.push({ op: "set_station", name: n, pose: { x: p.x, y: p.y, yaw: p.yaw } });
    }
    const bz = Object.fromEntries(st.base.zones.map((z) => [z.name, JSON.stringify(z)]));
    const names = new Set(st.zones.map((z) => z.name));
    for (const z of st.base.zones) if (!names.has(z.name)) ops.push({ op: "remove_zone", name: z.name });
    for (const z of st.zones) if (bz[z.name] !== JSON.stringify(z)) {
      const zone = { name: z.name, kind: z.kind, polygon: z.polygon };
      if (z.kind === "speed") zone.max_speed_mps = z.max_speed_mps;
      ops.push({ op: "set_zone", zone });
    }
    return ops;
  }

  async function save() {
    const ops = diffOps();
    if (!ops.length) throw new Error("Nothing to save: the map is unchanged.");
    const note = el.querySelector("#save-note").value.trim();
    const info = await post(`/api/maps/${encodeURIComponent(st.name)}/edits`, { ops, note });
    toast(`Saved ${st.name} version ${info.version}`, "ok");
    if (el.querySelector("#save-activate").checked) await activate(info.version);
    await load(st.name);
  }
  async function restore(version) {
    const info = await post(`/api/maps/${encodeURIComponent(st.name)}/versions/${version}/restore`);
    toast(`Version ${version} restored as version ${info.version}`, "ok");
    await load(st.name);
  }
  async function activate(version) {
    await post(`/api/maps/${encodeURIComponent(st.name)}/activate`, { version });
    ctx.invalidateMaps();
    toast(`${st.name} v${version} is now the robot's map`, "ok");
    await load(st.name);
  }
  async function importFiles() {
    const files = [...el.querySelector("#import-files").files];
    if (!files.length) throw new Error("Choose the map files first.");
    const zip = files.find((f) => f.name.endsWith(".zip"));
    const yamlFile = files.find((f) => /\.ya?ml$/.test(f.name) && !f.name.endsWith(".stations.yaml"));
    let name = el.querySelector("#import-name").value.trim();
    if (!name) name = ((zip || yamlFile)?.name || "").replace(/\.(zip|ya?ml)$/, "");
    let info;
    if (zip) {
      info = await api("POST", `/api/maps/${encodeURIComponent(name)}/zip`, await zip.arrayBuffer(), { contentType: "application/zip" });
    } else {
      if (!yamlFile) throw new Error("Choose the map's YAML file (and its image).");
      const yaml = await yamlFile.text();
      const m = /^\s*image\s*:\s*["']?([^"'\n#]+?)["']?\s*$/m.exec(yaml);
      const imgName = m ? m[1].split("/").pop() : null;
      const img = files.find((f) => f.name === imgName) || files.find((f) => /\.(pgm|png)$/i.test(f.name));
      if (!img) throw new Error(`The YAML names the image ${imgName}: choose it too.`);
      const side = files.find((f) => f.name.endsWith(".stations.yaml"));
      const bytes = new Uint8Array(await img.arrayBuffer());
      let bin = "";
      for (let i = 0; i < bytes.length; i += 0x8000) bin += String.fromCharCode(...bytes.subarray(i, i + 0x8000));
      info = await post("/api/maps", { name, yaml, image_base64: btoa(bin), stations: side ? await side.text() : null });
    }
    toast(`Imported ${name} version ${info.version}`, "ok");
    await loadList(name);
  }

  // --- loading ---
  async function loadList(select) {
    const maps = await get("/api/maps");
    const pick = select || (maps.find((m) => m.active) || maps[0])?.name;
    clear(el.querySelector("#editor-map"), maps.map((m) => h("option", { value: m.name, selected: m.name === pick }, `${m.name}${m.active ? " (active)" : ""}`)));
    if (pick) await load(pick);
  }
  async function load(name) {
    const info = await get(`/api/maps/${encodeURIComponent(name)}`);
    const base = await ctx.grid(name, info.version);
    st.name = name; st.info = info; st.base = base;
    st.grid = { ...base, data: new Int8Array(base.data) };
    st.stations = clone(base.stations); st.zones = clone(base.zones);
    st.undo = []; st.redo = []; st.poly = []; st.selected = null;
    view.setGrid(st.grid);
    el.querySelector("#editor-version").textContent = `version ${info.version} · ${info.width}×${info.height} cells at ${info.resolution} m`;
    update();
  }
  function update() {
    renderToolbar();
    renderSide();
    const n = st.base ? diffOps().length : 0;
    el.querySelector("#editor-dirty").textContent = n ? `● unsaved changes (${n} edit group${n > 1 ? "s" : ""})` : "saved";
    view.redraw();
  }

  const onKey = (ev) => {
    if (ev.target.tagName === "INPUT" || ev.target.tagName === "SELECT") return;
    if ((ev.ctrlKey || ev.metaKey) && ev.key.toLowerCase() === "z") { ev.preventDefault(); if (ev.shiftKey) redo(); else undo(); }
    else if ((ev.ctrlKey || ev.metaKey) && ev.key.toLowerCase() === "y") { ev.preventDefault(); redo(); }
    else if (ev.key === "Enter" && st.tool === "polygon" && st.poly.length >= 3) closePolygon();
    else if (ev.key === "Escape") { st.poly = []; view.redraw(); }
  };
  window.addEventListener("keydown", onKey);
  setTool("pan");
  // "#/editor?map=NAME" opens that map (a mapping stop sends the console here), else the active one
  const asked = new URLSearchParams(location.hash.split("?")[1] || "").get("map") || undefined;
  loadList(asked).catch((e) => toast(e.message, "bad"));
  cleanup = () => { window.removeEventListener("keydown", onKey); view.destroy(); };
}

export function unmount() { if (cleanup) cleanup(); cleanup = null; }
