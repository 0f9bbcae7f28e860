"""The station model without a robot: CC/CV charging, the schema's one-location rule, seeding,
conservation, a failed write leaving the database as it was, and the API's refusals (each with its
message and the inventory unchanged)."""

from __future__ import annotations

import sqlite3

import pytest
from server_support import ADMIN, SyncASGIClient

from robot.geometry import Pose2D
from robot.payload import pack_pose_for_dock
from server.app import create_app
from server.charging import ChargerModel
from server.missions import drop_refusal
from server.settings import REPO_ROOT, Settings
from server.station import Station

pytestmark = pytest.mark.integration

MAP = REPO_ROOT / "maps" / "service_station.yaml"


# --- charging ---------------------------------------------------------------------------------
def test_cc_phase_is_linear_at_the_charger_power():
    c = ChargerModel(power_kw=40.0)
    # 40 kW into 40 kWh: 100 %/h, so 20 % -> 50 % in 0.3 h
    assert c.advance(20.0, 0.3 * 3600, 40.0) == pytest.approx(50.0)
    assert c.time_to(20.0, 50.0, 40.0) == pytest.approx(0.3 * 3600)


def test_cv_phase_tapers_and_reaches_full_in_finite_time():
    c = ChargerModel(power_kw=40.0)
    cc = c.time_to(20.0, 80.0, 40.0)
    cv = c.time_to(80.0, 90.0, 40.0)
    assert cv > c.time_to(20.0, 30.0, 40.0) * 1.3  # the last 20 % charge slower than the first
    full = c.time_to(20.0, 100.0, 40.0)
    assert cc < full < 10 * 3600
    assert c.advance(20.0, full, 40.0) == pytest.approx(100.0, abs=1e-6)
    assert c.advance(99.99, 1e6, 40.0) == 100.0


def test_advance_in_steps_equals_one_step_and_time_to_inverts_it():
    c = ChargerModel(power_kw=50.0)
    soc = 15.0
    for _ in range(720):
        soc = c.advance(soc, 5.0, 40.0)
    assert soc == pytest.approx(c.advance(15.0, 3600.0, 40.0), abs=1e-6)
    for target in (50.0, 80.0, 93.0, 99.5):
        assert c.advance(15.0, c.time_to(15.0, target, 40.0), 40.0) == pytest.approx(target, abs=1e-6)


def test_charger_figures_are_checked():
    with pytest.raises(ValueError, match="power"):
        ChargerModel(power_kw=0.0)


# --- the drop's place check ------------------------------------------------------------------------
class _S:
    def __init__(self, pose):
        self.pose = pose


def test_drop_is_refused_outside_the_tolerance_and_allowed_inside():
    dock = Pose2D(4.5, 1.55, -1.570796)
    step = {"type": "drop", "loadId": "PK-1", "stationName": "rack_1", "xy_tolerance": 0.03,
            "yaw_tolerance": 0.035, "pack_goal": pack_pose_for_dock(dock).as_dict()}
    assert drop_refusal(step, _S(Pose2D(4.51, 1.55, -1.570796))) == ""
    why = drop_refusal(step, _S(Pose2D(4.55, 1.55, -1.570796)))
    assert "refused" in why and "5.0 cm" in why and "stays on the forks" in why
    assert "refused" in drop_refusal(step, _S(Pose2D(4.5, 1.55, -1.570796 + 0.08)))


# --- the persisted model, without a robot process --------------------------------------------------
@pytest.fixture
def station(tmp_path):
    st = Station(Settings(data_dir=tmp_path / "data", map=MAP, viser_port=0, admin_token=ADMIN,
                          station_seed_packs=5))
    yield st
    st.stop()


def locations(st: Station) -> list[tuple]:
    return [tuple(r.values()) for r in st.store.query(
        "select id, slot, van_id, on_forks, soc from batteries order by id")]


def test_first_start_seeds_packs_into_slots_and_leaves_free_ones(station):
    slots = station.inventory.slots()
    names = ["rack_1", "rack_2", "rack_3", "rack_4", "shelf_1", "shelf_2", "shelf_3"]
    assert [s["name"] for s in slots] == names
    # the slot nearest a bay (rack_3, 5.67 m from bay_2) and a farthest one (shelf_1) stay free
    free = [s["name"] for s in slots if s["battery_id"] is None]
    assert free == ["rack_3", "shelf_1"]
    assert station.inventory.bays() == ["bay_1", "bay_2", "bay_3"]
    assert station.inventory.conserved()


def test_a_restart_does_not_seed_again(tmp_path):
    s = Settings(data_dir=tmp_path / "d", map=MAP, viser_port=0, admin_token=ADMIN, station_seed_packs=3)
    st = Station(s)
    before = locations(st)
    st.stop()
    st = Station(s.model_copy(update={"station_seed_packs": 6}))
    try:
        assert locations(st) == before and len(before) == 3
    finally:
        st.stop()


def test_the_schema_allows_exactly_one_location(station):
    db = station.store.db
    with pytest.raises(sqlite3.IntegrityError):  # a slot and the forks at once
        db.execute("update batteries set on_forks = 1 where id = 'PK-0001'")
    with pytest.raises(sqlite3.IntegrityError):  # nowhere
        db.execute("update batteries set slot = NULL where id = 'PK-0001'")
    first = station.inventory.battery("PK-0001")["slot"]
    with pytest.raises(sqlite3.IntegrityError):  # two packs in one slot
        db.execute("update batteries set slot = ? where id = 'PK-0002'", [first])
    db.execute("update batteries set slot = NULL, on_forks = 1 where id = 'PK-0001'")
    with pytest.raises(sqlite3.IntegrityError):  # two packs on the forks
        db.execute("update batteries set slot = NULL, on_forks = 1 where id = 'PK-0002'")
    with pytest.raises(sqlite3.IntegrityError):  # a slot the map does not have
        db.execute("update batteries set on_forks = NULL, slot = 'rack_99' where id = 'PK-0001'")


def test_a_failing_write_in_a_move_leaves_the_database_as_it_was(station):
    before = locations(station)
    audits = station.store.query("select count(*) as n from audit")[0]["n"]
    with pytest.raises(sqlite3.IntegrityError), station.store.tx() as db:
        station.inventory.move(db, "PK-0001", "slot", name="rack_3")  # fine on its own
        db.execute("insert into audit (at, who, role, action) values ('x', 'y', 'z', 'battery_moved')")
        station.inventory.move(db, "PK-0002", "slot", name="rack_3")  # occupied now: fails
    assert locations(station) == before
    assert station.store.query("select count(*) as n from audit")[0]["n"] == audits


@pytest.fixture
def api(station):
    c = SyncASGIClient(create_app(station, manage_station=False))
    yield c
    c.close()


def test_van_arrival_refusals_change_nothing(api, station):
    before = locations(station)
    cases = [
        ({"plate": "G-AB 1", "bay": "bay_9"}, 404, "bay 'bay_9' does not exist"),
        ({"plate": "!!", "bay": "bay_1"}, 422, "not a licence plate"),
        ({"plate": "G-AB 1", "bay": "bay_1", "soc": 150}, 422, "soc"),
        ({"plate": "G-AB 1", "bay": "bay_1", "extra": 1}, 422, "extra"),
    ]
    for body, code, text in cases:
        r = api.post("/api/vans", json=body)
        assert r.status_code == code, (body, r.text)
        assert text in r.json()["detail"], r.text
    assert locations(station) == before
    r = api.post("/api/vans", json={"plate": "g-ab 1", "bay": "bay_1", "soc": 20})
    assert r.status_code == 201 and r.json()["plate"] == "G-AB 1"
    after = locations(station)
    r = api.post("/api/vans", json={"plate": "G-XY 2", "bay": "bay_1"})
    assert r.status_code == 409 and "occupied by van G-AB 1" in r.json()["detail"]
    r = api.post("/api/vans", json={"plate": "G-AB 1", "bay": "bay_2"})
    assert r.status_code == 409 and "already at bay_1" in r.json()["detail"]
    assert locations(station) == after and len(after) == len(before) + 1
    assert station.inventory.conserved()


def test_swap_refusals_change_nothing(api, station):
    assert api.post("/api/vans", json={"plate": "G-AB 1", "bay": "bay_1", "soc": 20}).status_code == 201
    before = locations(station)
    cases = [
        ({"bay": "bay_9", "van": "G-AB 1"}, 404, "bay 'bay_9' does not exist"),
        ({"bay": "bay_2", "van": "G-ZZ 9"}, 409, "no van is at bay_2"),
        ({"bay": "bay_1", "van": "G-ZZ 9"}, 404, "van G-ZZ 9 is not at the station"),
        ({"bay": "bay_2", "van": "G-AB 1"}, 422, "van G-AB 1 is at bay_1, not at bay_2"),
        ({"bay": "bay_1", "van": "??"}, 422, "not a licence plate"),
        ({"bay": "bay_1"}, 422, "van"),
    ]
    for body, code, text in cases:
        r = api.post("/api/swaps", json=body)
        assert r.status_code == code, (body, r.text)
        assert text in r.json()["detail"], r.text
    r = api.post("/api/swaps", json={"bay": "bay_1", "van": "G-AB 1"})
    assert r.status_code == 201 and r.json()["status"] == "queued"
    r = api.post("/api/swaps", json={"bay": "bay_1", "van": "G-AB 1"})
    assert r.status_code == 409 and "is not finished yet" in r.json()["detail"]
    r = api.post("/api/vans/G-AB%201/depart")
    assert r.status_code == 409 and "cancel it first" in r.json()["detail"]
    assert locations(station) == before
    assert len(api.get("/api/swaps?status=queued").json()) == 1
    assert api.get("/api/swaps?status=bogus").status_code == 422
    assert api.get("/api/swaps/999").status_code == 404
    assert api.get("/api/batteries/NOPE/soc").status_code == 404
    r = api.post(f"/api/swaps/{api.get('/api/swaps').json()[0]['id']}/resume")
    assert r.status_code == 409 and "only an interrupted job" in r.json()["detail"]


def test_no_free_slot_is_409(tmp_path):
    st = Station(Settings(data_dir=tmp_path / "d", map=MAP, viser_port=0, admin_token=ADMIN,
                          station_seed_packs=7))
    c = SyncASGIClient(create_app(st, manage_station=False))
    try:
        assert c.post("/api/vans", json={"plate": "G-AB 1", "bay": "bay_1", "soc": 20}).status_code == 201
        before = locations(st)
        r = c.post("/api/swaps", json={"bay": "bay_1", "van": "G-AB 1"})
        assert r.status_code == 409 and "no free slot" in r.json()["detail"]
        assert locations(st) == before and c.get("/api/swaps").json() == []
    finally:
        c.close()
        st.stop()


def test_settings_refuse_an_inverted_van_soc_range(tmp_path):
    with pytest.raises(ValueError, match="station_van_soc_min"):
        Settings(data_dir=tmp_path, station_van_soc_min=50, station_van_soc_max=20)
