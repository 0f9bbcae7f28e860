"""Hostile map uploads and map activation, through the REST API against a real SQLite file and a
real robot *process* (the test-only fake, which loads maps with the real loader).

What is protected: an upload can never write outside the data directory (the image name is never
a path, links are never written through), oversized maps are refused before they are inflated
or decoded (413 with the setting's name), and a map the robot refuses is not activated and never
becomes the map a restarted robot is given.
"""

from __future__ import annotations

import base64
import io
import json
import os
import signal
import stat
import zipfile
from pathlib import Path

import pytest
from PIL import Image
from server_support import (
    ADMIN,
    FAKE_TARGET,
    SyncASGIClient,
    fake_station,
    fake_station_settings,
    make_map,
    wait_until,
)

from robot.geometry import Pose2D
from robot.grid import OccupancyGrid
from robot.mapfile import MapBundle, load_map_bytes, save_map
from server.app import create_app
from server.maps import BUNDLE_CACHE_SIZE, MapStore
from server.settings import Settings
from server.station import Station

pytestmark = pytest.mark.integration

EVIL = "evil.pth"


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("uploads")


@pytest.fixture(scope="module")
def station(root):
    with fake_station(**fake_station_settings(root)) as st:
        yield st


@pytest.fixture(scope="module")
def admin(station):
    c = SyncASGIClient(create_app(station, manage_station=False), ADMIN)
    yield c
    c.close()


@pytest.fixture(scope="module")
def files(root) -> dict[str, bytes]:
    """The test map's files as an upload carries them: YAML, PGM image, stations file."""
    folder = root / "src"
    folder.mkdir()
    yaml_path = make_map(folder, "src_map")
    return {
        "yaml": yaml_path.read_bytes(),
        "image": (folder / "src_map.pgm").read_bytes(),
        "stations": (folder / "src_map.stations.yaml").read_bytes(),
    }


def with_image(yaml: bytes, image: str) -> str:
    """The map YAML with its ``image:`` replaced (JSON quoting is valid YAML and escapes NUL)."""
    lines = yaml.decode().splitlines()
    rest = [ln for ln in lines if not ln.startswith("image:")]
    return "\n".join([f"image: {json.dumps(image)}", *rest]) + "\n"


def outside_snapshot(root: Path) -> dict[str, int]:
    """Every file under the test's folder except the data directory, with its size."""
    out = {}
    for p in root.rglob("*"):
        if (root / "data") in p.parents or p == root / "data":
            continue
        if p.is_file() or p.is_symlink():
            out[str(p)] = p.lstat().st_size
    return out


def json_upload(admin, name: str, yaml: str | bytes, image: bytes, stations: bytes | None = None):
    body = {"name": name, "yaml": yaml if isinstance(yaml, str) else yaml.decode(),
            "image_base64": base64.b64encode(image).decode()}
    if stations is not None:
        body["stations"] = stations.decode()
    return admin.post("/api/maps", json=body)


def zip_of(members: dict[str, bytes], links: dict[str, str] | None = None) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
        for name, target in (links or {}).items():
            info = zipfile.ZipInfo(name)
            info.external_attr = (stat.S_IFLNK | 0o777) << 16
            zf.writestr(info, target)
    return buf.getvalue()


def zip_upload(admin, name: str, data: bytes):
    return admin.post(f"/api/maps/{name}/zip", content=data, headers={"Content-Type": "application/zip"})


def map_count(station) -> int:
    return station.store.query("select count(*) as n from map_versions")[0]["n"]


# --- finding 2: the image name is never a path ------------------------------------------------------
PATH_NAMES = [
    f"../../../{EVIL}",
    "../../../../../../../../tmp/" + EVIL,
    "/tmp/forklift-" + EVIL,
    "sub/" + EVIL,
    "..",
    "a\0b.pgm",
    "..\\..\\" + EVIL,
    "C:\\" + EVIL,
]


@pytest.mark.parametrize("image", PATH_NAMES, ids=[repr(n) for n in PATH_NAMES])
def test_upload_refuses_an_image_name_that_is_a_path_and_writes_nothing_outside(station, admin, files, root,
                                                                                image):
    before, versions = outside_snapshot(root), map_count(station)
    yaml = with_image(files["yaml"], image)
    r = json_upload(admin, "evil_json", yaml, files["image"], files["stations"])
    assert r.status_code == 422, r.text
    assert "'image'" in r.json()["detail"]
    # the same as a zip whose member carries that very name
    r = zip_upload(admin, "evil_zip", zip_of({"m.yaml": yaml.encode(), image: files["image"]}))
    assert r.status_code == 422, r.text
    assert map_count(station) == versions
    assert outside_snapshot(root) == before
    assert not Path("/tmp/forklift-" + EVIL).exists() and not Path("/tmp/" + EVIL).exists()


def test_zip_member_named_out_of_the_archive_refuses_the_zip(station, admin, files):
    versions = map_count(station)
    members = {"m.yaml": files["yaml"], "src_map.pgm": files["image"], f"../../{EVIL}": b"import os\n"}
    r = zip_upload(admin, "evil_zip", zip_of(members))
    assert r.status_code == 422 and "outside the archive" in r.json()["detail"]
    assert map_count(station) == versions


def test_zip_member_that_is_a_symlink_refuses_the_zip(station, admin, files):
    versions = map_count(station)
    r = zip_upload(admin, "evil_zip", zip_of({"m.yaml": files["yaml"]}, links={"src_map.pgm": "/etc/passwd"}))
    assert r.status_code == 422 and "symbolic link" in r.json()["detail"]
    assert map_count(station) == versions


def test_zip_image_must_be_the_member_the_yaml_names(station, admin, files):
    r = zip_upload(admin, "evil_zip", zip_of({"m.yaml": files["yaml"], "other.pgm": files["image"]}))
    assert r.status_code == 422 and "no image 'src_map.pgm'" in r.json()["detail"]


def test_activation_replaces_planted_links_instead_of_writing_through_them(station, admin, files, root):
    """A link planted in the map files folder (or as the folder) is replaced, its target untouched."""
    assert json_upload(admin, "linked", files["yaml"], files["image"], files["stations"]).status_code == 201
    version = admin.get("/api/maps/linked").json()["version"]
    target_dir = root / "victim"
    target_dir.mkdir()
    victim = target_dir / "victim.txt"
    victim.write_text("precious")
    folder = station.maps.files_dir / f"linked-v{version}"
    folder.mkdir(parents=True)
    for fname in ("linked.yaml", "linked.pgm", "linked.stations.yaml"):
        os.symlink(victim, folder / fname)
    r = admin.post("/api/maps/linked/activate", json={})
    assert r.status_code == 200, r.text
    assert victim.read_text() == "precious"
    for fname in ("linked.yaml", "linked.pgm", "linked.stations.yaml"):
        assert not (folder / fname).is_symlink() and (folder / fname).is_file()
    # the folder itself a link to elsewhere: replaced by a folder of the data dir
    assert json_upload(admin, "linked2", files["yaml"], files["image"], files["stations"]).status_code == 201
    os.symlink(target_dir, station.maps.files_dir / "linked2-v1")
    r = admin.post("/api/maps/linked2/activate", json={})
    assert r.status_code == 200, r.text
    assert sorted(p.name for p in target_dir.iterdir()) == ["victim.txt"]
    assert Path(r.json()["path"]).resolve().parent.parent == station.maps.files_dir.resolve()
    assert admin.post("/api/maps/test_station/activate", json={}).status_code == 200


def test_a_stored_path_image_name_from_before_the_fix_is_never_used_as_a_path(station, admin, files, root):
    """A version stored by the old code with ``image: ../../../evil.pth`` is written, downloaded and
    activated under the server's own names."""
    before = outside_snapshot(root)
    yaml = with_image(files["yaml"], f"../../../{EVIL}")
    bundle = load_map_bytes(yaml, files["image"], files["stations"], name="legacy")
    station.maps._add_version("legacy", yaml, f"../../../{EVIL}", files["image"], bundle, "old-code",
                              "legacy", create=True)
    r = admin.post("/api/maps/legacy/activate", json={})
    assert r.status_code == 200, r.text
    written = sorted(p.name for p in Path(r.json()["path"]).parent.iterdir())
    assert written == ["legacy.img", "legacy.stations.yaml", "legacy.yaml"]  # .pth is no image suffix
    assert "image: legacy.img" in Path(r.json()["path"]).read_text()
    names = zipfile.ZipFile(io.BytesIO(admin.get("/api/maps/legacy/download").content)).namelist()
    assert all("/" not in n and ".." not in n for n in names)
    assert outside_snapshot(root) == before
    assert admin.post("/api/maps/test_station/activate", json={}).status_code == 200


# --- finding 7: bounded sizes ----------------------------------------------------------------------
def test_pgm_header_claiming_20000_squared_pixels_is_413_not_500(station, admin, files):
    bomb = b"P5\n20000 20000\n255\n" + b"\0" * 8  # 27 bytes
    assert len(bomb) == 27
    r = json_upload(admin, "bomb", with_image(files["yaml"], "bomb.pgm"), bomb)
    assert r.status_code == 413, r.text
    assert "pixels" in r.json()["detail"]


def test_png_of_8000_squared_pixels_is_refused_from_its_header(station, admin, files):
    buf = io.BytesIO()
    Image.new("L", (8000, 8000), 254).save(buf, format="PNG")
    assert len(buf.getvalue()) < 200_000  # small on disk, 64 M pixels decoded
    versions = map_count(station)
    r = json_upload(admin, "big_png", with_image(files["yaml"], "big.png"), buf.getvalue())
    assert r.status_code == 413, r.text
    assert "64000000 pixels" in r.json()["detail"] and "16000000" in r.json()["detail"]
    assert map_count(station) == versions


def test_zip_bomb_is_refused_by_its_inflated_size(station, admin, files):
    limit = station.settings.map_max_upload_bytes
    zeros = bytes(limit + 1)
    data = zip_of({"m.yaml": files["yaml"], "src_map.pgm": zeros})
    assert len(data) < limit // 100  # compresses to almost nothing
    versions = map_count(station)
    r = zip_upload(admin, "zip_bomb", data)
    assert r.status_code == 413, r.text
    assert "map_max_upload_bytes" in r.json()["detail"]
    # a member lying about its size (declared 1000 bytes) is not believed either
    lying = bytearray(data)
    info = zipfile.ZipFile(io.BytesIO(data)).getinfo("src_map.pgm")
    central = data.rfind(b"PK\x01\x02")  # the image is the last member: the last central record
    for at in (info.header_offset + 22, central + 24):  # uncompressed size: local header, central record
        lying[at:at + 4] = (1000).to_bytes(4, "little")
    r = zip_upload(admin, "zip_bomb", bytes(lying))
    assert r.status_code in (413, 422), r.text
    assert map_count(station) == versions


def test_upload_body_over_the_limit_is_413(station, admin):
    limit = station.settings.map_max_upload_bytes
    r = zip_upload(admin, "too_big", b"PK" + bytes(limit))
    assert r.status_code == 413 and "map_max_upload_bytes" in r.json()["detail"]

    async def chunks():  # no Content-Length: counted while it streams
        for _ in range(limit // (1 << 20) + 2):
            yield bytes(1 << 20)

    r = admin.post("/api/maps/too_big/zip", content=chunks(), headers={"Content-Type": "application/zip"})
    assert r.status_code == 413 and "map_max_upload_bytes" in r.json()["detail"]


def test_zip_listing_thousands_of_members_is_refused(station, admin, files):
    members = {"m.yaml": files["yaml"], "src_map.pgm": files["image"]}
    members.update({f"pad/{i:05d}-{'x' * 20}": b"" for i in range(3000)})
    r = zip_upload(admin, "many", zip_of(members))
    assert r.status_code == 422 and "central directory" in r.json()["detail"]


def test_size_limits_are_settings(tmp_path, files):
    from server.db import Store

    small = MapStore(Store(tmp_path / "db.sqlite"), tmp_path / "maps", max_pixels=1000)
    with pytest.raises(Exception, match=r"exceeds the limit of 1000 pixels") as err:
        small.upload("m", files["yaml"], files["image"], files["stations"], "test")
    assert type(err.value).__name__ == "MapTooLarge"
    tight = MapStore(Store(tmp_path / "db2.sqlite"), tmp_path / "maps2", max_upload_bytes=1000)
    with pytest.raises(Exception, match=r"exceeds the limit of 1000 bytes \(map_max_upload_bytes\)"):
        tight.upload("m", files["yaml"], files["image"], files["stations"], "test")
    assert Settings(map_max_pixels=5, map_max_upload_bytes=7).map_max_pixels == 5


def test_every_committed_map_passes_the_default_limits(tmp_path):
    from server.db import Store

    store = MapStore(Store(tmp_path / "db.sqlite"), tmp_path / "maps")
    maps = Path(__file__).resolve().parents[1] / "maps"
    yamls = [p for p in sorted(maps.glob("*.yaml")) if not p.name.endswith(".stations.yaml")]
    assert len(yamls) >= 4
    for p in yamls:
        store.import_file(p.stem, p, "test")


def test_parsed_map_cache_is_bounded(tmp_path):
    from server.db import Store

    store = MapStore(Store(tmp_path / "db.sqlite"), tmp_path / "maps")
    grid = OccupancyGrid.empty(2.0, 2.0, 0.05)
    bundle = MapBundle(grid, {"start": Pose2D(1.0, 1.0, 0.0)}, name="tiny")
    path = save_map(bundle, tmp_path / "tiny.yaml")
    for _ in range(BUNDLE_CACHE_SIZE + 5):
        store.import_file("tiny", path, "test")
    for v in store.versions("tiny"):
        store.bundle("tiny", v["version"])
    assert len(store._cache) == BUNDLE_CACHE_SIZE


# --- finding 6: activation waits for the robot's answer ----------------------------------------------
def test_map_the_robot_refuses_is_422_stays_inactive_and_is_never_restarted_with(station, admin, root):
    """The fake robot refuses a map whose start lies in its walls; the server's checks pass it."""
    folder = root / "walled"
    folder.mkdir()
    grid = OccupancyGrid.empty(10.0, 8.0, 0.05)
    path = save_map(MapBundle(grid, {"start": Pose2D(0.2, 0.2, 0.0)}, name="walled"), folder / "walled.yaml")
    r = json_upload(admin, "walled", path.read_bytes(), (folder / "walled.pgm").read_bytes(),
                    (folder / "walled.stations.yaml").read_bytes())
    assert r.status_code == 201, r.text
    active_before = station.maps.active_version_id()
    map_before = station.supervisor.config.map_yaml
    r = admin.post("/api/maps/walled/activate", json={})
    assert r.status_code == 422, r.text
    assert "refused" in r.json()["detail"] and "lies in a wall" in r.json()["detail"]
    assert station.maps.active_version_id() == active_before
    assert not {m["name"]: m for m in admin.get("/api/maps").json()}["walled"]["active"]
    assert station.supervisor.config.map_yaml == map_before
    # a restart brings the robot back on the map it runs on, once (no crash loop)
    restarts, pid = station.supervisor.restarts, station.supervisor.pid
    os.kill(pid, signal.SIGKILL)
    wait_until(lambda: station.supervisor.restarts == restarts + 1 and station.supervisor.alive, timeout=30,
               what="robot restarted")
    s = station.supervisor.wait_for_state(lambda s: s.stamp > 0 and station.supervisor.pid != pid, timeout=30)
    assert s.map_yaml == map_before


def test_map_the_robot_accepts_is_active_once_the_robot_runs_on_it(station, admin, files):
    r = admin.post("/api/maps/test_station/activate", json={})
    assert r.status_code == 200, r.text
    first = r.json()["path"]
    state = station.supervisor.latest()
    assert state.map_yaml == first and not state.map_refused
    assert station.supervisor.config.map_yaml == first
    assert admin.get("/api/robot/state").json()["map_yaml"] == first
    # the map it ran on before is the restart's fallback
    assert json_upload(admin, "second", files["yaml"], files["image"], files["stations"]).status_code == 201
    r = admin.post("/api/maps/second/activate", json={})
    assert r.status_code == 200, r.text
    assert station.supervisor.config.map_yaml == r.json()["path"]
    assert station.supervisor.config.fallback_map_yaml == first
    assert admin.post("/api/maps/test_station/activate", json={}).status_code == 200


def test_next_start_names_the_map_the_robot_last_ran_on_as_fallback(tmp_path):
    """A database whose active map the robot never ran on (as the old code left it after a refused
    activation): the next start gives the robot the map it last ran on as its fallback."""
    kw = {"data_dir": tmp_path / "data", "map": make_map(tmp_path), "viser_port": 0, "admin_token": ADMIN,
          "sim_speed": 20.0, "restart_delay_s": 0.2}
    st = Station(Settings(**kw), robot_target=FAKE_TARGET)
    st.start()
    try:
        ran_on = st.supervisor.wait_for_state(lambda s: bool(s.map_yaml), timeout=60).map_yaml
        wait_until(lambda: st.store.kv_get("robot_map_yaml") == ran_on, timeout=10, what="map remembered")
        row, _ = st.maps.active()
        info = st.maps.restore(row["name"], row["version"], "test")  # a version the robot never loaded
        st.maps.set_active(info["version_id"])
    finally:
        st.stop()
    st2 = Station(Settings(**kw), robot_target=FAKE_TARGET)
    assert st2.supervisor.config.map_yaml != ran_on
    assert st2.supervisor.config.fallback_map_yaml == ran_on


def test_absurd_station_yaw_in_an_edit_is_refused(station, admin):
    versions = map_count(station)
    op = {"op": "set_station", "name": "spin", "pose": {"x": 5.0, "y": 5.0, "yaw": 1e308}}
    r = admin.post("/api/maps/test_station/edits", json={"ops": [op]})
    assert r.status_code == 422 and "yaw" in r.json()["detail"]  # the pose model or the map check
    assert map_count(station) == versions
