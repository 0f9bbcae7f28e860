// The map being built while the robot maps (GET /api/mapping/grid): fetched whenever the live state
// says a newer one exists (state.mapping.grid_version, about once a second), so every map view can
// show it growing instead of the active map.
import { get } from "./api.js";
import { decodeGrid } from "./mapview.js";

/** Keep ``view`` on the growing map while mapping; ``onStart()`` when mapping is first seen,
 *  ``onEnd()`` once it is over (put the active map back). Returns the unsubscribe function. */
export function followMappingGrid(ctx, view, { onStart = () => {}, onEnd = () => {} } = {}) {
  let shown = 0;
  let busy = false;
  let mapping = false;
  return ctx.live.on(async (s) => {
    const m = s?.mapping;
    if (m?.active) {
      if (!mapping) { mapping = true; shown = 0; onStart(); }
      if (m.grid_version > shown && !busy) {
        busy = true;
        try {
          const g = decodeGrid(await get("/api/mapping/grid"));
          if (mapping && g.grid_version > shown) { shown = g.grid_version; view.setGrid(g); }
        } catch { /* none published yet, or mapping just ended */ }
        busy = false;
      }
    } else if (mapping) {
      mapping = false;
      onEnd();
    }
  });
}
