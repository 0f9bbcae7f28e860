"""Console details an operator hits (issue 11, findings 13 and 16), in real headless Chromium against a
real ``forklift serve`` with the simulated forklift (its real AMCL and navigator):

* the localization chip shows the robot's own judgement (the navigator's): a confident pose 16 m
  off reads lost, red, not green at a low score;
* navigate and dock steps carry goal tolerances the operator can loosen;
* station and zone labels on the map never overlap (the default map's shelf_3_entry / shelf_3);
* a zone just drawn in the editor is selected and visible in its (scrolled) list.

What the robot and server did is read from the server; the page is read only for what it shows.
Screenshots go to artifacts/screenshots/.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from console_support import ADMIN, CHROMIUM, CHROMIUM_ARGS, running_server, shot, wait_for

playwright_api = pytest.importorskip("playwright.sync_api")
pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian's chromium is not installed"),
]

TRUTH = (3.0, 7.5, 0.0)  # the service-station map's start station: where the simulated robot stands
OFF_16M = (19.0, 7.5, 0.0)  # free floor 16 m east, by the shelves
CONFIDENT = [[0.05**2, 0, 0], [0, 0.05**2, 0], [0, 0, 0.05**2]]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("console_details"), sim_speed=6.0, viser=False) as srv:
        yield srv


@pytest.fixture(scope="module")
def page(server):
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        ctx = b.new_context(viewport={"width": 1440, "height": 900})
        pg = ctx.new_page()
        pg.errors = []
        pg.on("pageerror", lambda e: pg.errors.append(str(e)))
        pg.goto(server.url + "/")
        pg.fill("#signin-token", ADMIN)
        pg.click("#signin-submit")
        pg.wait_for_selector("#shell:not([hidden])")
        yield pg
        assert not pg.errors, pg.errors
        ctx.close()
        b.close()


def goto(page, server, view: str) -> None:
    page.goto(f"{server.url}/#/{view}")
    page.wait_for_selector(f"#view[data-view='{view}']")


def set_pose(server, pose: tuple[float, float, float]) -> None:
    r = server.http.post("/api/robot/initial-pose",
                         json={"x": pose[0], "y": pose[1], "yaw": pose[2], "covariance": CONFIDENT})
    assert r.status_code == 200, r.text


def chip_class(page) -> str:
    return page.get_attribute("#chip-loc", "class") or ""


# --- finding 13: the chip is the navigator's judgement -----------------------------------------
def test_localization_chip_is_red_for_a_confident_prior_16_m_off(page, server):
    goto(page, server, "dashboard")
    page.wait_for_function("document.getElementById('chip-loc').classList.contains('ok')", timeout=20000)
    set_pose(server, OFF_16M)
    page.wait_for_function("document.getElementById('chip-loc').classList.contains('bad')", timeout=20000)
    s = server.state()
    assert s["localized"] is False and s["localization_level"] == "lost", s["localization_score"]
    assert s["localization_score"] < 0.4, s["localization_score"]
    assert "not localized" in page.text_content("#chip-loc")
    # the scan matching of the initial pose finds no place near it that fits, and says so
    assert "cannot localize" in page.get_attribute("#chip-loc", "title")
    assert "Lost" in page.text_content("#kpi-loc .value")
    shot(page, "details_01_chip_lost")

    truth = server.state()["sim_truth"]
    set_pose(server, (truth["x"], truth["y"], truth["yaw"]))
    wait_for(lambda: server.state()["localization_level"] == "localized", 20, "localized on the truth")
    page.wait_for_function("document.getElementById('chip-loc').classList.contains('ok')", timeout=10000)
    assert server.state()["localized"] is True
    shot(page, "details_02_chip_localized")


# --- finding 16a: goal tolerances in the mission editor ----------------------------------------
def test_navigate_and_dock_steps_carry_the_operators_tolerances(page, server):
    goto(page, server, "missions")
    page.wait_for_selector("#add-navigate")
    page.fill("#mission-name", "loose heading")
    page.click("#add-navigate")
    row0 = ".step-row[data-index='0']"
    page.wait_for_selector(f"{row0} select.step-station option[value='bay_1']", state="attached")
    page.select_option(f"{row0} select.step-station", "bay_1")
    assert page.input_value(f"{row0} input.step-xy_tolerance") == "0.05"  # the API's defaults
    assert page.input_value(f"{row0} input.step-yaw_tolerance") == "2.0"
    page.fill(f"{row0} input.step-xy_tolerance", "0.15")
    page.fill(f"{row0} input.step-yaw_tolerance", "10")
    page.click("#add-dock")
    row1 = ".step-row[data-index='1']"
    page.select_option(f"{row1} select.step-station", "bay_1_dock")
    page.fill(f"{row1} input.step-xy_tolerance", "0.04")
    page.fill(f"{row1} input.step-yaw_tolerance", "3")
    shot(page, "details_03_mission_tolerances")
    page.click("#btn-queue")
    m = wait_for(lambda: (ms := server.http.get("/api/missions").json()) and ms[0]["name"] == "loose heading"
                 and ms[0], 10, "the mission")
    nav, dock = m["steps"]
    assert nav["station"] == "bay_1" and nav["xy_tolerance"] == pytest.approx(0.15)
    assert nav["yaw_tolerance"] == pytest.approx(math.radians(10), abs=1e-6)
    assert dock["station"] == "bay_1_dock" and dock["xy_tolerance"] == pytest.approx(0.04)
    assert dock["yaw_tolerance"] == pytest.approx(math.radians(3), abs=1e-6)
    # the robot runs it (the executor hands each step's tolerances to the navigator)
    wait_for(lambda: server.http.get(f"/api/missions/{m['id']}").json()["steps"][0]["status"] == "succeeded",
             120, "the navigate step to succeed")
    assert server.http.post(f"/api/missions/{m['id']}/cancel").status_code == 200


def test_a_bad_tolerance_is_refused_in_the_editor_naming_the_step(page, server):
    goto(page, server, "missions")
    page.click("#add-navigate")
    row = ".step-row[data-index='0']"
    page.select_option(f"{row} select.step-station", "bay_2")
    page.fill(f"{row} input.step-yaw_tolerance", "")
    before = len(server.http.get("/api/missions").json())
    page.click("#btn-queue")
    page.wait_for_selector(".toast.bad:has-text('step 1: tolerances must be positive')")
    assert len(server.http.get("/api/missions").json()) == before
    page.click("button:has-text('Clear')")


# --- finding 16b: labels do not overlap --------------------------------------------------------
# Every fillText on the map canvas is recorded per frame with its box in device pixels (text width
# plus the 4 px padding of a label's background, font size plus 2 px), whoever draws it.
RECORD_LABELS = """(sel) => {
  const v = document.querySelector(sel).mapView;
  const ctx = v.ctx;
  if (!v.__recording) {
    v.__recording = true;
    const fillText = ctx.fillText.bind(ctx);
    ctx.fillText = (t, x, y, ...rest) => {
      const m = ctx.getTransform();
      const w = ctx.measureText(t).width * m.a, size = parseFloat(/([\\d.]+)px/.exec(ctx.font)[1]) * m.d;
      const cx = m.a * x + m.e, cy = m.d * y + m.f;
      const x0 = ctx.textAlign === "center" ? cx - w / 2 : ctx.textAlign === "right" ? cx - w : cx;
      const y0 = ctx.textBaseline === "middle" ? cy - size / 2 : cy - size;
      v.__frame.push({ t, x0: x0 - 4, x1: x0 + w + 4, y0: y0 - 2, y1: y0 + size + 2 });
      return fillText(t, x, y, ...rest);
    };
    const draw = v.draw.bind(v);
    v.draw = () => { v.__frame = []; draw(); v.__last = v.__frame; };
  }
}"""


def labels_at(page, sel: str, scale: float) -> list[dict]:
    page.evaluate(RECORD_LABELS, sel)
    page.evaluate("([sel, s]) => { const v = document.querySelector(sel).mapView; v.fit(); v.scale = s;"
                  " v.__last = null; v.redraw(); }", [sel, scale])
    page.wait_for_function(f"document.querySelector('{sel}').mapView.__last != null")
    boxes = page.evaluate(f"document.querySelector('{sel}').mapView.__last")
    return [b for b in boxes if not b["t"].endswith(" m")]  # the scale bar's "2 m" is no label


def overlaps(boxes: list[dict]) -> list[tuple[str, str]]:
    return [(a["t"], b["t"]) for i, a in enumerate(boxes) for b in boxes[i + 1:]
            if a["x0"] < b["x1"] and b["x0"] < a["x1"] and a["y0"] < b["y1"] and b["y0"] < a["y1"]]


@pytest.mark.parametrize("scale", [30, 36, 45, 60])
def test_station_and_zone_labels_never_overlap_on_the_default_map(page, server, scale):
    goto(page, server, "map")
    page.wait_for_function("document.querySelector('#live-map')?.mapView?.grid != null", timeout=15000)
    stations = {s["name"] for s in server.http.get("/api/stations").json()}
    assert {"shelf_3_entry", "shelf_3"} <= stations
    boxes = labels_at(page, "#live-map", scale)
    drawn = {b["t"] for b in boxes}
    assert not overlaps(boxes), overlaps(boxes)
    missing = stations - drawn
    print(f"\n[labels at {scale} px/m] {len(stations) - len(missing)}/{len(stations)} stations labelled, "
          f"{len(boxes)} labels, no overlap; left out: {sorted(missing)}")
    # on this map every station keeps its label (moved or shrunk where a neighbour is close)
    assert not missing, missing
    if scale == 30:
        shot(page, "details_04_labels_30px_per_m")


# --- finding 16c: a new zone is visible in the editor's list -----------------------------------
def test_a_new_zone_is_selected_and_scrolled_into_the_editors_list(page, server):
    goto(page, server, "editor")
    box = "#view .mapbox"
    page.wait_for_function(f"document.querySelector('{box}')?.mapView?.grid != null", timeout=15000)

    def to_page(x: float, y: float) -> tuple[float, float]:
        return tuple(page.evaluate(
            """([sel, x, y]) => { const v = document.querySelector(sel).mapView;
                 const r = v.canvas.getBoundingClientRect(); const [sx, sy] = v.toScreen(x, y);
                 return [r.left + sx, r.top + sy]; }""", [box, x, y]))

    def draw_zone(name: str, x: float) -> None:
        page.fill("#zone-name", name)
        for px, py in ((x, 12.0), (x + 0.6, 12.0), (x + 0.3, 12.8)):
            page.mouse.click(*to_page(px, py))
        page.keyboard.press("Enter")
        page.wait_for_selector(f"#zone-list tr[data-name='{name}']", state="attached")

    page.click("#tool-polygon")
    page.select_option("#poly-action", "keepout")
    overflowing = "(() => { const s = document.querySelector('#zone-list').closest('.scroll');" \
                  " return s.scrollHeight > s.clientHeight + 4; })()"
    n = 0
    while not page.evaluate(overflowing):  # enough zones that the list scrolls
        n += 1
        assert n < 12, "the zone list never overflowed"
        draw_zone(f"fill_{n}", 16.0 + 0.7 * n)
    draw_zone("ui_newest", 16.0)
    visible = page.evaluate("""() => {
        const row = document.querySelector("#zone-list tr[data-name='ui_newest']");
        const s = row.closest('.scroll');
        const r = row.getBoundingClientRect(), b = s.getBoundingClientRect();
        return { top: r.top >= b.top - 1, bottom: r.bottom <= b.bottom + 1,
                 sel: row.classList.contains('sel'), scrolled: s.scrollTop };
    }""")
    assert visible["top"] and visible["bottom"] and visible["sel"], visible
    assert visible["scrolled"] > 0  # it is the last row: the list had to scroll to show it
    shot(page, "details_05_new_zone_in_list")
