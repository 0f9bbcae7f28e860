"""The console's Station page: real headless Chromium (Playwright) against a real ``forklift serve``
with the simulated forklift on the service-station map (its seeded batteries in the racks and
shelves). What the page shows is compared with what the server answers (GET /api/inventory,
/api/swaps, /api/batteries/{id}/soc); what the operator does is checked on the server.

One server for the module; each test signs in its own browser page, uses its own bay and plate,
and so runs alone as well as with the others (bay_1: the swap, bay_2: the viewer, bay_3: the
refused van)."""

from __future__ import annotations

import re
import time
from pathlib import Path

import pytest
from console_support import CHROMIUM, CHROMIUM_ARGS, running_server, shot, wait_for

playwright_api = pytest.importorskip("playwright.sync_api")
pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian's chromium is not installed"),
]

SIM_SPEED = 20.0


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("console_station"), sim_speed=SIM_SPEED, viser=False) as srv:
        yield srv


@pytest.fixture(scope="module")
def browser():
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


def token(server, role: str) -> str:
    r = server.http.post("/api/tokens", json={"name": f"station-{role}", "role": role})
    assert r.status_code in (200, 201), r.text
    return r.json()["token"]


class Session:
    """A browser context signed in with one role (the token kept in the tab's sessionStorage)."""

    def __init__(self, browser, server, role: str):
        self.server = server
        self.ctx = browser.new_context(viewport={"width": 1440, "height": 1000})
        self.page = pg = self.ctx.new_page()
        self.errors: list[str] = []
        pg.on("pageerror", lambda e: self.errors.append(f"exception: {e}"))
        pg.goto(server.url + "/")
        pg.fill("#signin-token", token(server, role))
        pg.click("#signin-submit")
        pg.wait_for_selector("#shell:not([hidden])")
        assert pg.text_content("#user-role") == role

    def station(self) -> Session:
        """A freshly loaded Station page (no state left from an earlier test)."""
        self.errors.clear()
        self.page.goto(f"{self.server.url}/#/station")
        self.page.reload()
        self.page.wait_for_selector("#view[data-view='station'] #slots .slot", timeout=10000)
        return self


@pytest.fixture(scope="module")
def sessions(browser, server):
    """One signed-in context per role for the module (signing in costs more than a reload)."""
    opened: dict[str, Session] = {}
    yield opened
    for s in opened.values():
        s.ctx.close()


@pytest.fixture
def session(browser, server, sessions):
    def open_(role: str) -> Session:
        if role not in sessions:
            sessions[role] = Session(browser, server, role)
        return sessions[role].station()

    return open_


def inventory(server) -> dict:
    r = server.http.get("/api/inventory")
    assert r.status_code == 200, r.text
    return r.json()


def present_van(server, bay: str) -> dict | None:
    return next((v for v in inventory(server)["vans"] if v["bay"] == bay and not v["departed_at"]), None)


def test_station_page_shows_the_seeded_inventory(session, server):
    s = session("viewer")
    pg = s.page
    inv = inventory(server)
    assert inv["slots"] and inv["bays"] and inv["batteries"], inv
    shown_slots = pg.eval_on_selector_all(
        "#slots .slot", "els => els.map(e => [e.dataset.slot, e.dataset.battery])"
    )
    assert shown_slots == [[x["name"], x["battery_id"] or ""] for x in inv["slots"]]
    shown_bays = pg.eval_on_selector_all("#bays .bay", "els => els.map(e => e.dataset.bay)")
    assert shown_bays == [b["name"] for b in inv["bays"]]
    # every battery with its SOC as the server has it (charging moves it on: within 1 %)
    rows = pg.eval_on_selector_all(
        "#batteries tr[data-battery]",
        "els => els.map(e => [e.dataset.battery, e.querySelector('.soc-value').textContent])",
    )
    assert [r[0] for r in rows] == [b["id"] for b in inv["batteries"]]
    by_id = {b["id"]: b for b in inventory(server)["batteries"]}
    for bid, text in rows:
        assert abs(float(text.rstrip(" %")) - by_id[bid]["soc"]) <= 1.0, (bid, text, by_id[bid]["soc"])
    # a slot's pack shows its SOC bar; the forks hold nothing and sense no load
    first = next(x for x in inv["slots"] if x["battery_id"])
    bar = pg.locator(f"#slots .slot[data-slot='{first['name']}'] .socbar .track > i")
    width = float(bar.evaluate("e => parseFloat(e.style.width)"))
    assert abs(width - by_id[first["battery_id"]]["soc"]) <= 1.0
    forks = pg.locator("#forks [data-load]")
    assert forks.get_attribute("data-load") == str(inv["forks"]["load_detected"]).lower()
    assert (forks.get_attribute("data-battery") or None) == inv["forks"]["battery_id"]
    shot(pg, "30_station_inventory")
    assert not s.errors, s.errors


def jobs_of(server, plate: str) -> list[dict]:
    return server.http.get("/api/swaps", params={"van": plate}).json()


def audited(server, action: str, target: str) -> list[dict]:
    rows = server.http.get("/api/audit").json()
    return [a for a in rows if a["action"] == action and a["target"] == target]


def register_on_page(pg, plate: str, bay: str) -> None:
    pg.fill("#van-plate", plate)
    pg.select_option("#van-bay", bay)
    pg.click("#btn-van-arrived")


def test_operator_registers_a_van_and_sees_the_swap_phase_change(session, server):
    """Van A at bay_1 (its swap runs), van B at bay_2 (its swap queues behind and is canceled from
    the page while queued or just started); the page follows A's job from phase to phase."""
    s = session("operator")
    pg = s.page
    a, b = "G-ST 101", "G-ST 102"
    assert present_van(server, "bay_1") is None and present_van(server, "bay_2") is None, "bays must be free"
    register_on_page(pg, a, "bay_1")
    van = wait_for(lambda: present_van(server, "bay_1"), 10, "van A registered on the server")
    assert van["plate"] == a
    job_a = wait_for(lambda: jobs_of(server, a), 10, "the swap job of van A")
    assert len(job_a) == 1 and job_a[0]["bay"] == "bay_1", job_a
    ja = job_a[0]["id"]
    pg.wait_for_function("document.getElementById('van-plate').value === ''")  # the form is ready again
    register_on_page(pg, b, "bay_2")
    jb = wait_for(lambda: jobs_of(server, b), 10, "the swap job of van B")[0]["id"]

    # B's cancel from the page: accepted, audited under the operator, the job ends canceled
    pg.click(f"#jobs tr.job[data-id='{jb}'] button[data-action='cancel']")
    wait_for(lambda: audited(server, "swap_cancel", f"swap/{jb}"), 10, "the cancel in the audit log")
    assert audited(server, "swap_cancel", f"swap/{jb}")[0]["who"] == "station-operator"
    def canceled():
        j = server.http.get(f"/api/swaps/{jb}").json()
        return j["status"] == "canceled" and j

    done = wait_for(canceled, 20, "job B canceled")
    assert "canceled by the operator" in done["reason"]
    pg.wait_for_selector(f"#jobs tr.job[data-id='{jb}'][data-status='canceled']", timeout=5000)

    # A's job on the page: record each phase it shows until it has shown two
    row = f"#jobs tr.job[data-id='{ja}']"
    seen: list[str] = []
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and len(seen) < 2:
        phase = pg.get_attribute(row, "data-phase") or ""
        if phase and (not seen or seen[-1] != phase):
            seen.append(phase)
        time.sleep(0.1)
    job = server.http.get(f"/api/swaps/{ja}").json()
    assert len(seen) >= 2, (seen, job)
    names = [p["name"] for p in job["phases"]]
    assert names.index(seen[1]) > names.index(seen[0]), (seen, names)  # in the job's order
    started = {p["name"] for p in job["phases"] if p["started_at"]}
    assert set(seen) <= started, (seen, job["phases"])
    # the bay card names the van and follows the job too
    bay = pg.locator("#bays .bay[data-bay='bay_1']")
    assert bay.get_attribute("data-van") == a
    assert bay.get_attribute("data-phase") in names
    shot(pg, "31_station_swap_running")

    # the van's history lists its job
    pg.select_option("#van-select", a)
    pg.wait_for_selector(f"#van-history tr[data-id='{ja}']", timeout=5000)
    assert pg.locator("#van-history tr[data-id]").count() == 1
    # and the van's pack's history lists it too (the job chose it as the depleted pack)
    pack = job["depleted_battery_id"]
    assert pack, job
    pg.select_option("#battery-select", pack)
    pg.wait_for_selector(f"#battery-history tr[data-id='{ja}']", timeout=5000)
    assert "taken out of the van" in pg.text_content(f"#battery-history tr[data-id='{ja}']")
    assert not s.errors, s.errors


def job(server, jid: int) -> dict:
    return server.http.get(f"/api/swaps/{jid}").json()


def estop_and_release(server, jid: int) -> dict:
    """E-stop, wait until the job is no longer running, release: the job as the e-stop left it."""
    assert server.http.post("/api/robot/estop").status_code == 200
    try:
        j = wait_for(lambda: (j := job(server, jid))["status"] != "running" and j, 10, f"job {jid} stopped")
    except AssertionError as e:
        st = server.state()
        j = job(server, jid)
        raise AssertionError(
            f"{e}: job {j['status']} {j['phase']} {j['reason']!r}; robot estop {st['estop']} "
            f"mission {st.get('mission')} nav {st['navigation']}"
        ) from None
    assert server.http.post("/api/robot/reset").status_code == 200
    wait_for(lambda: not server.state()["estop"], 10, "the e-stop released on the robot")
    return j


def interrupt_by_estop(server, pg, jid: int) -> None:
    """The running job is interrupted by an e-stop; the release (reset) starts nothing by itself."""
    j = estop_and_release(server, jid)
    assert j["status"] == "interrupted" and "e-stop" in j["reason"], j
    pg.wait_for_selector(f"#jobs tr.job[data-id='{jid}'][data-status='interrupted']", timeout=5000)


def running_job(server) -> int:
    """The running swap; if none, a new one for the van at bay_1 (registered if need be)."""
    running = server.http.get("/api/swaps", params={"status": "running"}).json()
    if running:
        jid = running[0]["id"]
        wait_for(lambda: moving(server, jid) or job(server, jid)["status"] != "running", 10, "its mission")
        if moving(server, jid):
            return jid
    van = present_van(server, "bay_1")
    if van is None:
        r = server.http.post("/api/vans", json={"plate": "G-ST 111", "bay": "bay_1"})
        assert r.status_code == 201, r.text
        van = present_van(server, "bay_1")
    r = server.http.post("/api/swaps", json={"bay": "bay_1", "van": van["plate"]})
    assert r.status_code == 201, r.text
    jid = r.json()["id"]
    wait_for(lambda: moving(server, jid), 10, "the swap's mission running")
    return jid


def moving(server, jid: int) -> bool:
    """The job runs and so does its phase's mission on the robot (a job whose mission has not
    started yet is not interrupted by an e-stop: the mission is held in the queue)."""
    j = job(server, jid)
    m = server.state().get("mission") or {}
    current = [p for p in j["phases"] if p["status"] == "running"]
    return j["status"] == "running" and bool(current) and m.get("id") == current[0]["mission_id"] \
        and m.get("status") == "running"


def interrupted_job(server) -> int:
    """A swap interrupted by an e-stop (released again): the running one or, when that one ends by
    itself as the e-stop lands (a pick that senses no load fails its job), a new one."""
    for _ in range(3):
        jid = running_job(server)
        j = estop_and_release(server, jid)
        if j["status"] == "interrupted":
            assert "e-stop" in j["reason"], j
            return jid
        server.http.post("/api/missions/resume-queue")  # the operator's start after the release
    raise AssertionError(f"no swap was interrupted by the e-stop (last {j})")


def test_operator_resumes_and_aborts_an_interrupted_swap(session, server):
    """A running swap is interrupted by an e-stop twice: the operator resumes it from the page the
    first time and aborts it to a safe state the second."""
    jid = interrupted_job(server)
    s = session("operator")
    pg = s.page
    row = f"#jobs tr.job[data-id='{jid}']"
    pg.wait_for_selector(f"{row}[data-status='interrupted']", timeout=5000)
    assert pg.locator(f"{row} button[data-action='abort']").is_visible()
    assert pg.locator(f"{row} button[data-action='cancel']").count() == 0
    reason = job(server, jid)["reason"]
    assert reason in pg.text_content(f"#jobs tr.job-detail[data-for='{jid}']")
    shot(pg, "35_station_interrupted")
    n_phases = len(job(server, jid)["phases"])
    pg.wait_for_selector("#estop-banner", state="hidden", timeout=5000)
    pg.click(f"{row} button[data-action='resume']")
    wait_for(lambda: audited(server, "swap_resume", f"swap/{jid}"), 10, "the resume in the audit log")
    resumed = job(server, jid)
    assert resumed["status"] == "running" and len(resumed["phases"]) > n_phases, (
        resumed["reason"], resumed["phases"][n_phases - 2:])
    pg.wait_for_selector(f"{row}[data-status='running']", timeout=5000)

    interrupt_by_estop(server, pg, jid)
    pg.wait_for_selector("#estop-banner", state="hidden", timeout=5000)
    pg.click(f"{row} button[data-action='abort']")
    wait_for(lambda: audited(server, "swap_abort", f"swap/{jid}"), 10, "the abort in the audit log")
    aborted = job(server, jid)
    # to the safe state: the abort's phases run (a pack on the forks is set down in a slot), then canceled
    assert aborted["mode"] == "abort" and aborted["status"] in ("running", "canceled"), aborted
    assert "aborted by the operator" in aborted["reason"], aborted
    detail = f"#jobs tr.job-detail[data-for='{jid}']"
    wait_for(lambda: "aborted by the operator" in pg.text_content(detail), 5, "the reason on the page")
    assert not s.errors, s.errors


def test_viewer_sees_no_action_buttons(session, server):
    plate = "G-ST 202"
    if present_van(server, "bay_2") is None:
        r = server.http.post("/api/vans", json={"plate": plate, "bay": "bay_2"})
        assert r.status_code == 201, r.text
    # the same state shows an operator the buttons (so their absence for a viewer means something)
    op = session("operator")
    op.page.wait_for_selector("#bays .bay[data-bay='bay_2'] button[data-action='start-swap']", timeout=5000)
    assert op.page.is_visible("#van-form")
    viewer = session("viewer")
    pg = viewer.page
    pg.wait_for_selector("#bays .bay[data-bay='bay_2'][data-van]:not([data-van=''])", timeout=5000)
    assert pg.locator("#view button").count() == 0
    assert pg.locator("#view [data-action]").count() == 0
    assert pg.locator("#van-form").count() == 0
    assert "operator role" in pg.text_content("#view .locked-note")
    shot(pg, "32_station_viewer")
    assert not viewer.errors and not op.errors, (viewer.errors, op.errors)


def test_an_api_refusal_is_shown_and_changes_nothing(session, server):
    if present_van(server, "bay_3") is None:
        r = server.http.post("/api/vans", json={"plate": "G-ST 303", "bay": "bay_3"})
        assert r.status_code == 201, r.text
    before = inventory(server)
    # what the server says to a second van at that bay (the page must show exactly that)
    refused = server.http.post("/api/vans", json={"plate": "G-ST 304", "bay": "bay_3"})
    assert refused.status_code == 409, refused.text
    detail = refused.json()["detail"]
    s = session("operator")
    pg = s.page
    pg.fill("#van-plate", "G-ST 304")
    pg.select_option("#van-bay", "bay_3")
    pg.click("#btn-van-arrived")
    pg.wait_for_selector("#station-problem:not([hidden])", timeout=5000)
    assert detail in pg.text_content("#station-problem")
    assert pg.locator(".toast.bad", has_text=detail).count() >= 1
    after = inventory(server)
    assert [v["plate"] for v in after["vans"]] == [v["plate"] for v in before["vans"]]
    assert not server.http.get("/api/swaps", params={"van": "G-ST 304"}).json()
    shot(pg, "33_station_refused")
    assert not s.errors, s.errors


def test_soc_plot_draws_the_battery_samples(session, server):
    inv = inventory(server)
    bat = next(b for b in inv["batteries"] if b["location"]["kind"] == "slot")
    wait_for(
        lambda: len(server.http.get(f"/api/batteries/{bat['id']}/soc").json()["points"]) >= 2,
        15,
        "two SOC samples",
    )
    s = session("viewer")
    pg = s.page
    pg.click(f"#slots .slot[data-battery='{bat['id']}']")
    pg.wait_for_selector(f"#soc-plot[data-battery='{bat['id']}'] .soc-points circle", timeout=10000)
    drawn = pg.eval_on_selector_all(
        "#soc-plot .soc-points circle title", "els => els.map(e => e.textContent)"
    )
    n = int(pg.get_attribute("#soc-plot", "data-points"))
    assert n >= 2 and len(drawn) == n
    points = server.http.get(f"/api/batteries/{bat['id']}/soc").json()["points"]
    assert len(points) >= n
    # each marker is one of the server's samples, in order (the first n: samples only get added)
    shown = [float(re.search(r": ([-0-9.]+) %", t).group(1)) for t in drawn]
    assert all(abs(a - p[1]) <= 0.051 for a, p in zip(shown, points[:n], strict=True)), (shown, points[:n])
    # and the markers sit where the SOC says: a higher SOC is drawn higher up (SVG y grows down)
    ys = pg.eval_on_selector_all(
        "#soc-plot .soc-points circle", "els => els.map(e => Number(e.getAttribute('cy')))"
    )
    lo, hi = min(range(n), key=lambda i: points[i][1]), max(range(n), key=lambda i: points[i][1])
    if points[hi][1] - points[lo][1] > 0.5:
        assert ys[hi] < ys[lo], (ys, points[:n])
    assert pg.locator("#soc-plot .soc-line").count() == 1
    shot(pg, "34_station_soc_plot")
    assert not s.errors, s.errors
