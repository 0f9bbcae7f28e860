// Mapping: start live mapping, drive the robot round the station (hold-to-drive buttons, gamepad),
// watch the map grow, then stop and save it as a new map (it becomes the active map and opens in
// the editor) or cancel. The robot builds the map (graph SLAM); the server holds the rules.
import { get, post } from "../api.js";
import { holdToDrive } from "../holddrive.js";
import { followMappingGrid } from "../livegrid.js";
import { MapView } from "../mapview.js";
import { liveOverlay } from "../overlays.js";
import { act, clear, fmt, h, toast } from "../ui.js";

let cleanup = null;

export function mount(el, ctx) {
  const canMap = ctx.can("operator");
  const mapBox = h("div.mapbox#mapping-map", { style: { height: "calc(100vh - 56px - 32px - 70px)" } });
  const chip = h("span.chip#mapping-chip", "not mapping");
  const name = h("input#mapping-name", { type: "text", placeholder: "new map name (default: mapped_<date>)", maxlength: 64 });
  const progress = h("dl.kv#mapping-progress");
  const err = h("div.form-error#mapping-error");
  const startBtn = h("button.btn.primary#btn-mapping-start", { type: "button", disabled: !canMap,
    onclick: (ev) => act(ev.currentTarget, () => post("/api/mapping/start"), "Mapping started") }, "● Start mapping");
  const stopBtn = h("button.btn.primary#btn-mapping-stop", { type: "button", disabled: true,
    onclick: (ev) => act(ev.currentTarget, stop) }, "■ Stop and save");
  const cancelBtn = h("button.btn.danger#btn-mapping-cancel", { type: "button", disabled: true,
    onclick: (ev) => act(ev.currentTarget, () => post("/api/mapping/cancel"), "Mapping canceled: the map was dropped") },
  "✕ Cancel");
  const drive = holdToDrive({ enabled: canMap, onError: (m) => { err.textContent = m; } });
  el.append(
    h("div.page-head", h("h2", "Mapping"), h("span.spacer"), chip),
    !canMap ? h("div.locked-note", "Viewing only: mapping needs the operator role.") : "",
    h("div.split.left",
      h("div.col",
        h("div.card", h("h3", "New map"),
          h("p.muted", "Start, then drive slowly through the whole station (walls and features in view, "
            + "back past the start to close the loop). Stop saves the map as a new map, makes it the active "
            + "one and opens it in the editor, where you add stations and zones."),
          h("label.col", "name", name),
          h("div.row", { style: { marginTop: "8px", gap: "8px" } }, startBtn, stopBtn, cancelBtn), err),
        h("div.card", h("h3", "Progress"), progress),
        h("div.card", h("h3", "Drive (hold)"), drive.el)),
      h("div.card", { style: { padding: 0 } }, mapBox)));

  const view = new MapView(mapBox);
  let map = null;
  const showActive = () => ctx.activeMap(true).then((m) => { map = m; view.setGrid(m.grid); }).catch(() => {});
  showActive();
  view.overlays.push(liveOverlay(view, () => ctx.live.state, () => map));
  const offGrid = followMappingGrid(ctx, view, { onStart: () => { map = null; }, onEnd: showActive });

  async function stop() {
    const body = name.value.trim() ? { name: name.value.trim() } : {};
    const r = await post("/api/mapping/stop", body);
    toast(`Saved ${r.map} version ${r.version} (${r.note}); it is the active map now`, "ok");
    ctx.invalidateMaps();
    location.hash = `#/editor?map=${encodeURIComponent(r.map)}`;
  }

  const offState = ctx.live.on((s) => {
    view.redraw();
    const m = s?.mapping;
    const on = !!m?.active;
    chip.textContent = on ? "mapping" : "not mapping";
    chip.className = `chip ${on ? "info" : ""}`;
    startBtn.disabled = !canMap || on;
    stopBtn.disabled = !canMap || !on;
    cancelBtn.disabled = !canMap || !on;
    const row = (k, v) => [h("dt", k), h("dd", v)];
    clear(progress,
      row("scans", m ? String(m.scans) : "—"),
      row("map nodes", m ? String(m.nodes) : "—"),
      row("loop closures", m ? String(m.loop_closures) : "—"),
      row("area mapped", m ? `${fmt.num(m.free_area_m2, 1)} m²` : "—"),
      row("pose", s?.pose ? `${fmt.num(s.pose.x)}, ${fmt.num(s.pose.y)}, ${fmt.deg(s.pose.yaw)}` : "—"));
  });
  get("/api/mapping").catch(() => {}); // warms the route; the live state carries the progress

  cleanup = () => { drive.destroy(); offGrid(); offState(); view.destroy(); };
}

export function unmount() { if (cleanup) cleanup(); cleanup = null; }
