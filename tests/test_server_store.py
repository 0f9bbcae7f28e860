"""Settings, the SQLite store and its migrations, tokens, and the map store (no robot needed)."""

from __future__ import annotations

import io
import sqlite3

import numpy as np
import pytest
from PIL import Image
from server_support import make_map

from robot.mapfile import MapFileError
from server.auth import TokenStore, hash_token
from server.db import Store, build_migrations
from server.maps import MapStore
from server.missions import MissionExecutor
from server.runs import RunRecorder
from server.settings import Settings, load_settings


# --- settings ----------------------------------------------------------------------------------
def test_settings_precedence_flags_over_env_over_file(tmp_path, monkeypatch):
    f = tmp_path / "station.yaml"
    f.write_text("port: 9000\nsim_speed: 3.0\ncan_interface: socketcan\ncan_channel: can0\n")
    monkeypatch.setenv("FORKLIFT_PORT", "9100")
    s = load_settings(str(f))
    assert (s.port, s.sim_speed, s.can_interface, s.can_channel) == (9100, 3.0, "socketcan", "can0")
    s = load_settings(str(f), port=9200, sim_speed=None)
    assert (s.port, s.sim_speed) == (9200, 3.0)


def test_bad_settings_are_refused(tmp_path, monkeypatch):
    monkeypatch.setenv("FORKLIFT_SIM_SPEED", "-2")
    with pytest.raises(ValueError, match="sim_speed"):
        Settings()
    monkeypatch.delenv("FORKLIFT_SIM_SPEED")
    with pytest.raises(ValueError, match="not a file"):
        load_settings(str(tmp_path / "missing.yaml"))
    (tmp_path / "typo.yaml").write_text("prot: 1\n")
    with pytest.raises(ValueError, match="prot"):
        load_settings(str(tmp_path / "typo.yaml"))
    assert "admin_token" not in Settings(admin_token="secret-secret-secret").public_dict()


# --- database ------------------------------------------------------------------------------------
def test_migrations_apply_once_in_wal_mode(tmp_path):
    path = tmp_path / "s.sqlite"
    store = Store(path)
    assert store.applied_migrations() == [m.name for m in build_migrations()._migrations]
    assert store.db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    for table in (
        "maps",
        "map_versions",
        "missions",
        "mission_steps",
        "runs",
        "run_events",
        "trajectory",
        "tokens",
        "audit",
    ):
        assert store.db[table].exists(), table
    store.insert(
        "audit", {"at": "t", "who": "a", "role": "admin", "action": "x", "target": "", "detail_json": "{}"}
    )
    store.close()
    again = Store(path)  # reopening applies nothing twice and keeps the data
    assert len(again.applied_migrations()) == len(build_migrations()._migrations)
    assert again.query("select count(*) as n from audit")[0]["n"] == 1
    again.close()


def test_writes_are_committed_at_once(tmp_path):
    """Another connection sees an appended trajectory sample immediately (what a crash would keep)."""
    store = Store(tmp_path / "s.sqlite")
    rid = store.insert("runs", {"started_at": "t", "reason": ""})
    store.insert("trajectory", {"run_id": rid, "t": 1.0, "x": 1.0, "y": 2.0, "yaw": 0.0})
    other = sqlite3.connect(tmp_path / "s.sqlite")
    assert other.execute("select x, y from trajectory").fetchall() == [(1.0, 2.0)]
    other.close()
    store.close()


# --- tokens -------------------------------------------------------------------------------------
def test_admin_token_bootstrap(tmp_path):
    store = Store(tmp_path / "s.sqlite")
    tokens = TokenStore(store)
    generated = tokens.bootstrap_admin("")
    assert generated and tokens.authenticate(generated).role == "admin"
    assert tokens.bootstrap_admin("") is None  # generated once only
    configured = "configured-admin-token-123"
    assert tokens.bootstrap_admin(configured) is None
    assert tokens.authenticate(configured).role == "admin"
    hashes = [r["token_hash"] for r in store.query("select token_hash from tokens")]
    assert hash_token(configured) in hashes and configured not in hashes
    with pytest.raises(ValueError, match="role"):
        tokens.create("x", "superuser", "test")
    with pytest.raises(ValueError, match="16"):
        tokens.create("x", "viewer", "test", token="short")
    store.close()


# --- maps ------------------------------------------------------------------------------------------
def ros_files(negate: int = 0) -> tuple[str, bytes]:
    """A hand-written ROS map: 4 x 3 PGM, free except one occupied and one unknown pixel."""
    px = np.full((3, 4), 254, dtype=np.uint8)
    px[0, 0] = 0  # top-left: occupied (highest y, lowest x)
    px[2, 3] = 205  # bottom-right: unknown
    if negate:
        px = 255 - px
    header = b"P5\n4 3\n255\n"
    yaml = (
        f"image: tiny.pgm\nresolution: 0.5\norigin: [-1.0, -0.5, 0.0]\nnegate: {negate}\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    return yaml, header + px.tobytes()


@pytest.fixture
def maps(tmp_path):
    store = Store(tmp_path / "s.sqlite")
    yield MapStore(store, tmp_path / "files")
    store.close()


def test_upload_keeps_the_files_byte_for_byte(maps):
    yaml, pgm = ros_files(negate=1)
    info = maps.upload("tiny", yaml, pgm, None, "tester")
    assert info["version"] == 1
    files = maps.files("tiny")
    assert files["tiny.yaml"].decode() == yaml and files["tiny.pgm"] == pgm
    _, bundle = maps.bundle("tiny")
    assert bundle.grid.data[2, 0] == 100 and bundle.grid.data[0, 3] == -1 and bundle.grid.data[1, 1] == 0
    assert "start" in bundle.stations  # a ROS map without side file gets a default start


@pytest.mark.parametrize(
    ("yaml", "image", "message"),
    [
        (
            "image: tiny.pgm\nresolution: -1\norigin: [0, 0, 0]\nnegate: 0\n"
            "occupied_thresh: 0.65\nfree_thresh: 0.2\n",
            None,
            "resolution",
        ),
        (
            "image: tiny.pgm\nresolution: 0.5\norigin: [0, 0]\nnegate: 0\n"
            "occupied_thresh: 0.65\nfree_thresh: 0.2\n",
            None,
            "origin",
        ),
        (None, b"P5\n4 3\n255\n\x00", "image"),
        (None, b"not an image at all", "image"),
    ],
)
def test_invalid_upload_is_refused_whole(maps, yaml, image, message):
    good_yaml, good_pgm = ros_files()
    with pytest.raises(MapFileError, match=message):
        maps.upload("tiny", yaml or good_yaml, image or good_pgm, None, "tester")
    assert maps.store.query("select count(*) as n from map_versions")[0]["n"] == 0
    assert maps.store.query("select count(*) as n from maps")[0]["n"] == 0


def test_side_file_station_outside_the_map_is_refused(maps):
    yaml, pgm = ros_files()
    with pytest.raises(MapFileError, match="outside"):
        maps.upload("tiny", yaml, pgm, "stations:\n  start: {x: 50, y: 0, yaw: 0}\n", "tester")
    assert maps.list() == []


def test_edit_versions_and_restore(maps, tmp_path):
    path = make_map(tmp_path)
    maps.import_file("room", path, "tester")
    v2 = maps.edit(
        "room",
        [
            {"op": "cells", "cells": [[20, 20]], "value": "occupied"},
            {"op": "set_station", "name": "dock", "pose": {"x": 3, "y": 3, "yaw": 1}},
        ],
        "ed",
    )
    assert v2["version"] == 2
    with pytest.raises(MapFileError, match="edit 1"):
        maps.edit(
            "room",
            [{"op": "cells", "cells": [[21, 21]], "value": "free"}, {"op": "remove_station", "name": "nope"}],
            "ed",
        )
    assert [v["version"] for v in maps.versions("room")] == [1, 2]  # nothing stored by the bad edit
    _, b1 = maps.bundle("room", 1)
    _, b2 = maps.bundle("room", 2)
    assert b1.grid.data[20, 20] == 0 and b2.grid.data[20, 20] == 100 and "dock" in b2.stations
    v3 = maps.restore("room", 1, "ed")
    _, b3 = maps.bundle("room")
    assert v3["version"] == 3 and np.array_equal(b3.grid.data, b1.grid.data) and "dock" not in b3.stations
    # the edited version written to disk loads back with robot.mapfile (what the robot reads)
    from robot.mapfile import load_map

    loaded = load_map(maps.write_files("room", 2))
    assert loaded.grid.data[20, 20] == 100 and loaded.stations["dock"].yaw == pytest.approx(1.0)


def test_zip_upload_needs_one_yaml_and_its_image(maps):
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("a.yaml", ros_files()[0])
    with pytest.raises(MapFileError, match="no image"):
        maps.upload_zip("tiny", buf.getvalue(), "t")
    with pytest.raises(MapFileError, match="not a zip"):
        maps.upload_zip("tiny", b"PK-not-really", "t")
    png = io.BytesIO()
    Image.fromarray(np.full((3, 4), 254, np.uint8), mode="L").save(png, format="PNG")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("m/x.yaml", ros_files()[0].replace("tiny.pgm", "x.png"))
        z.writestr("m/x.png", png.getvalue())
    assert maps.upload_zip("tiny", buf.getvalue(), "t")["version"] == 1


# --- missions survive a server restart honestly -------------------------------------------------------
def test_missions_left_running_by_a_dead_server_are_failed(tmp_path):
    store = Store(tmp_path / "s.sqlite")
    ex = MissionExecutor(store, send=lambda c: None, recorder=RunRecorder(store))
    mid = ex.submit([{"type": "wait", "seconds": 1.0}], who="t")
    store.update("missions", mid, {"status": "running"})
    store.insert("runs", {"mission_id": mid, "started_at": "t", "reason": ""})
    ex2 = MissionExecutor(store, send=lambda c: None, recorder=RunRecorder(store))
    m = ex2.get(mid)
    assert m["status"] == "failed" and "server stopped while it ran" in m["reason"]
    assert store.query("select outcome from runs")[0]["outcome"] == "failed"
    store.close()


def test_missions_queued_before_a_server_stop_wait_for_an_operator_at_the_next_start(tmp_path):
    """A restart never starts motion by itself: the queue a stopped server left is held until resumed."""
    import dataclasses

    from robot.geometry import Pose2D
    from robot.runtime.interface import RobotState

    store = Store(tmp_path / "s.sqlite")
    MissionExecutor(store, send=lambda c: None, recorder=RunRecorder(store)).submit(
        [{"type": "wait", "seconds": 1.0}], who="t"
    )
    sent: list = []
    ex = MissionExecutor(store, send=sent.append, recorder=RunRecorder(store))
    ready = RobotState(0.0, Pose2D(1.0, 1.0, 0.0), np.eye(3) * 1e-4, True, 0.99, 0.0, 0.0, 0.0, 0.0,
                       True, True, False, "idle")
    for k in range(20):
        ex.on_state(dataclasses.replace(ready, stamp=0.1 * k))
    assert ex.resume_required and "server (re)started" in ex.hold_reason
    assert store.query("select status from missions")[0]["status"] == "queued"
    assert ex.resume_queue()
    ex.on_state(dataclasses.replace(ready, stamp=3.0))
    assert store.query("select status from missions")[0]["status"] == "running"
    empty = MissionExecutor(Store(tmp_path / "e.sqlite"), send=lambda c: None, recorder=RunRecorder(store))
    assert not empty.resume_required  # nothing was queued: nothing to hold
    store.close()
