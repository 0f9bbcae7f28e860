// History: runs with outcome, duration and accuracy; a run's trajectory (estimate and, in
// simulation, ground truth) drawn on the map version it ran on; its events.
import { download, get } from "../api.js";
import { MapView } from "../mapview.js";
import { act, badge, clear, fmt, h, toast } from "../ui.js";

let view = null;
let timer = 0;
let selected = null;

/** The map version a run ran on (the run names it), decoded for drawing. */
async function mapOfRun(ctx, run) {
  if (!run.map) return null;
  return { name: run.map.name, version: run.map.version, grid: await ctx.grid(run.map.name, run.map.version) };
}

export function mount(el, ctx) {
  const table = h("table.list#runs-table");
  const detail = h("div.col#run-detail");
  const mapBox = h("div.mapbox", { style: { height: "420px" } });
  el.append(
    h("div.page-head", h("h2", "History"), h("span.spacer"), h("span.muted", "Every mission is recorded as a run.")),
    h("div.split.left", { style: { gridTemplateColumns: "540px minmax(0, 1fr)" } },
      h("div.card", { style: { overflow: "auto" } }, table),
      h("div.col", h("div.card", { style: { padding: 0 } }, mapBox), detail)));
  view = new MapView(mapBox);
  const mv = view;
  let run = null;
  let runMap = null;
  mv.overlays.push((c) => {
    if (!run) return;
    if (runMap) { mv.zones(c, runMap.grid.zones); mv.stations(c, runMap.grid.stations); }
    const tr = run.trajectory;
    const first = tr.truth[0] || tr.estimate[0];
    const last = tr.truth[tr.truth.length - 1] || tr.estimate[tr.estimate.length - 1];
    if (first) mv.robot(c, { x: first[0], y: first[1], yaw: first[2] }, { ghost: true, stroke: "#5c677d" });
    if (last) mv.robot(c, { x: last[0], y: last[1], yaw: last[2] }, { alpha: 0.55 });
    // the paths on top of the footprints, so the end of the run stays visible
    if (tr.truth.length) mv.polyline(c, tr.truth, "#1a9a5a", 4.5);
    mv.polyline(c, tr.estimate, "#1f6feb", 1.5, [6, 4]);
  });
  mapBox.append(h("div.map-legend",
    h("span", h("i", { style: { background: "#1a9a5a" } }), "ground truth (simulation)"),
    h("span", h("i", { style: { background: "#1f6feb" } }), "estimate (AMCL)")));

  async function select(id) {
    selected = id;
    for (const tr of table.querySelectorAll("tr[data-id]")) tr.classList.toggle("sel", Number(tr.dataset.id) === id);
    try {
      run = await get(`/api/runs/${id}`);
    } catch (e) { toast(e.message, "bad"); return; }
    const map = await mapOfRun(ctx, run).catch(() => null);
    if (map) mv.setGrid(map.grid);
    runMap = map;
    const pts = [...run.trajectory.estimate, ...run.trajectory.truth];
    if (pts.length) {
      const xs = pts.map((p) => p[0]), ys = pts.map((p) => p[1]);
      mv.fitBox(Math.min(...xs), Math.min(...ys), Math.max(...xs), Math.max(...ys), 2.5);
    }
    mv.redraw();
    let mission = null;
    if (run.mission_id) mission = await get(`/api/missions/${run.mission_id}`).catch(() => null);
    clear(detail,
      h("div.card",
        h("div.row", h("h3", { style: { margin: 0, flex: 1 } }, `Run #${run.id}`), badge(run.outcome || "running")),
        h("dl.kv", { style: { marginTop: "10px" } },
          h("dt", "mission"), h("dd", mission ? `#${mission.id} ${mission.name || ""} (${mission.steps.length} steps)` : run.mission_id ?? "—"),
          h("dt", "map"), h("dd", map ? `${map.name} v${map.version}` : "—"),
          h("dt", "started"), h("dd", fmt.time(run.started_at)),
          h("dt", "duration"), h("dd", `${fmt.s(run.duration_s)} (robot clock)`),
          h("dt", "distance"), h("dd", fmt.m(run.distance_m)),
          h("dt", "final error"), h("dd", run.final_error_m === null ? "n/a (no ground truth)" : fmt.cm(run.final_error_m)),
          h("dt", "max error"), h("dd", run.max_error_m === null ? "n/a" : fmt.cm(run.max_error_m)),
          run.reason ? [h("dt", "reason"), h("dd", run.reason)] : null),
        run.recording ? h("div.row", { style: { marginTop: "8px" } }, h("button.btn#btn-run-recording", {
          type: "button", title: "laser scans, odometry, estimate, frames, plan (and truth in simulation); opens in Foxglove Studio",
          onclick: (ev) => act(ev.currentTarget, () => download(run.recording, `run-${run.id}.mcap`)),
        }, "⇩ Recording (MCAP)")) : null),
      h("div.card", h("h3", "Events"),
        h("table.list#run-events",
          h("tr", h("th", "robot t"), h("th", "kind"), h("th", "message")),
          run.events.map((e) => h("tr", h("td.mono", e.robot_t === null ? "—" : `${e.robot_t.toFixed(1)} s`), h("td", badge(e.kind, "info")), h("td", e.message))))));
  }

  async function refresh() {
    let runs;
    try { runs = await get("/api/runs?limit=50"); } catch (e) { clear(table, h("tr", h("td", e.message))); return; }
    clear(table,
      h("tr", h("th", "run"), h("th", "outcome"), h("th", "started"), h("th", "duration"), h("th", "distance"), h("th", "final error"), h("th", "max error")),
      runs.length ? runs.map((r) => h("tr.click", {
        class: `click${r.id === selected ? " sel" : ""}`, dataset: { id: r.id, outcome: r.outcome || "running" }, onclick: () => select(r.id),
      },
      h("td", `#${r.id}`), h("td", badge(r.outcome || "running")), h("td", fmt.short(r.started_at)),
      h("td", fmt.s(r.duration_s)), h("td", fmt.m(r.distance_m)), h("td", fmt.cm(r.final_error_m)), h("td", fmt.cm(r.max_error_m))))
        : h("tr", h("td.empty", { colSpan: 7 }, "No runs yet.")));
    if (selected === null && runs.length) select(runs[0].id);
  }
  selected = null;
  refresh();
  timer = setInterval(refresh, 3000);
}

export function unmount() {
  clearInterval(timer);
  if (view) view.destroy();
  view = null;
}
