"""The HTTP surface against hostile input: body limits before reading, authentication before the
body, throttled and audited failed sign-ins, tokens kept out of the logs, the bootstrap token after a
revocation, bounded ids and values, exact JSON errors, and an OpenAPI document that matches.

Real uvicorn on loopback (tests/server_support.py), real SQLite, the test-only fake robot process.
"""

from __future__ import annotations

import json
import logging
import math
import socket
import threading
from contextlib import contextmanager

import httpx
import pytest
from server_support import (
    ADMIN,
    FAKE_TARGET,
    SyncASGIClient,
    auth,
    fake_station_settings,
    free_port,
    wait_until,
)
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from server.app import create_app
from server.auth import AuthFailures
from server.db import Store
from server.settings import Settings
from server.station import Station

pytestmark = pytest.mark.integration

MiB = 1024 * 1024
UPLOAD_LIMIT = 4 * MiB


class CountingApp:
    """Outermost ASGI wrapper: counts the request-body bytes uvicorn handed to the application."""

    def __init__(self, app) -> None:
        self.app = app
        self.body_bytes = 0

    async def __call__(self, scope, receive, send):
        async def counting_receive():
            msg = await receive()
            if msg["type"] == "http.request":
                self.body_bytes += len(msg.get("body", b""))
            return msg

        await self.app(scope, counting_receive, send)


@contextmanager
def live_server(settings_kw: dict, log_level: str = "warning"):
    """uvicorn on loopback around the station's app wrapped in ``CountingApp``."""
    import uvicorn

    port = free_port()
    station = Station(Settings(port=port, **settings_kw), robot_target=FAKE_TARGET)
    app = CountingApp(create_app(station))
    config = uvicorn.Config(app, host="127.0.0.1", port=port, log_level=log_level, access_log=True)
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        wait_until(lambda: server.started, timeout=30, what="uvicorn started")
        station.supervisor.wait_for_state(timeout=60)
        yield station, port, app
    finally:
        server.should_exit = True
        thread.join(30)


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    kw = fake_station_settings(tmp_path_factory.mktemp("hardening"))
    with live_server({**kw, "map_max_upload_bytes": UPLOAD_LIMIT}) as (station, port, app):
        yield station, port, app


@pytest.fixture(scope="module")
def client(srv):
    _, port, _ = srv
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=auth(), timeout=60) as c:
        yield c


def rss_kib() -> int:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))


class PeakRSS:
    """Samples this process's resident memory every 5 ms (the server runs in this process)."""

    def __enter__(self):
        self.start = self.peak = rss_kib()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()
        return self

    def _run(self):
        while not self._stop.wait(0.005):
            self.peak = max(self.peak, rss_kib())

    def __exit__(self, *exc):
        self._stop.set()
        self._t.join()
        self.peak = max(self.peak, rss_kib())

    @property
    def growth_mb(self) -> float:
        return (self.peak - self.start) / 1024


def stream_json(total: int, sent: list[int]):
    """A JSON document of ``total`` bytes, yielded in 64 KiB pieces; ``sent[0]`` counts them."""
    chunk = b" " * (64 * 1024)
    yield b'{"x": 1, "pad": "'
    while sent[0] < total:
        sent[0] += len(chunk)
        yield chunk
    yield b'"}'


def post_stream(port: int, path: str, total: int, headers: dict) -> tuple[httpx.Response, int]:
    sent = [0]
    with httpx.Client(timeout=60) as c:
        r = c.post(
            f"http://127.0.0.1:{port}{path}",
            content=stream_json(total, sent),
            headers={"Content-Type": "application/json", **headers},
        )
    return r, sent[0]


# --- finding 8: bodies bounded while reading, authentication before the body ----------------------
def test_unauthenticated_100_mib_body_is_refused_before_it_is_read(srv):
    _, port, app = srv
    app.body_bytes = 0
    with PeakRSS() as mem:
        r, sent = post_stream(port, "/api/robot/initial-pose", 100 * MiB, {})
    assert r.status_code == 401 and "bearer" in r.json()["detail"]
    assert app.body_bytes == 0, "the body was read although the request had no token"
    assert sent < 100 * MiB
    assert mem.growth_mb < 20, f"server memory grew by {mem.growth_mb:.1f} MB"
    r, _ = post_stream(port, "/api/missions", 100 * MiB, {"Authorization": "Bearer wrong-token-0123456789"})
    assert r.status_code == 401 and app.body_bytes == 0


def test_authenticated_100_mib_json_body_stops_at_the_limit(srv):
    _, port, app = srv
    app.body_bytes = 0
    with PeakRSS() as mem:
        r, sent = post_stream(port, "/api/robot/initial-pose", 100 * MiB, auth())
    assert r.status_code == 413, r.text
    assert r.json()["detail"] == f"request body larger than {MiB} bytes (setting max_body_bytes)"
    assert app.body_bytes <= MiB + 256 * 1024, f"the server read {app.body_bytes} bytes"
    assert sent < 100 * MiB
    assert mem.growth_mb < 20, f"server memory grew by {mem.growth_mb:.1f} MB"


def test_declared_oversized_body_is_refused_without_reading_it(srv):
    """Content-Length over the limit: 413 at once, while the client has sent only the headers."""
    _, port, app = srv
    app.body_bytes = 0
    with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
        s.sendall(
            f"POST /api/missions HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {ADMIN}\r\n"
            f"Content-Type: application/json\r\nContent-Length: {100 * MiB}\r\n\r\n".encode()
        )
        answer = s.recv(65536).decode()
    assert answer.startswith("HTTP/1.1 413"), answer
    assert "connection: close" in answer.lower()
    assert app.body_bytes == 0


def test_map_uploads_get_the_upload_limit_and_no_more(srv, client):
    _, port, app = srv
    blob = b"\0" * (2 * MiB)  # over the JSON limit, under the upload limit: reaches the zip check
    r = client.post("/api/maps/junk/zip", content=blob, headers={"Content-Type": "application/zip"})
    assert r.status_code == 422, r.text
    app.body_bytes = 0
    sent = [0]

    def zip_stream():
        while sent[0] < 100 * MiB:
            sent[0] += 64 * 1024
            yield b"\0" * (64 * 1024)

    r = httpx.post(
        f"http://127.0.0.1:{port}/api/maps/junk/zip", content=zip_stream(), headers=auth(), timeout=60
    )
    assert r.status_code == 413 and str(UPLOAD_LIMIT) in r.json()["detail"]
    assert app.body_bytes <= UPLOAD_LIMIT + 256 * 1024
    # the JSON limit still holds on the other map routes
    r = client.post(
        "/api/maps/test_station/edits",
        content=b"[" + b" " * (2 * MiB) + b"]",
        headers={"Content-Type": "application/json"},
    )
    assert r.status_code == 413


# --- finding 9: a revoked bootstrap token stays revoked ---------------------------------------------
def test_revoked_bootstrap_token_is_ignored_at_the_next_start(tmp_path, caplog):
    settings = Settings(**fake_station_settings(tmp_path))
    first = Station(settings)
    other_id, other = first.tokens.create("second admin", "admin", "test")
    boot_id = first.tokens.authenticate(ADMIN).token_id
    assert first.tokens.revoke(boot_id)
    first.stop()  # the server lock too: a second Station on a live one is refused
    with caplog.at_level(logging.WARNING, logger="forklift.auth"):
        again = Station(settings)  # FORKLIFT_ADMIN_TOKEN still configured: used to refuse to start
    try:
        assert again.tokens.authenticate(ADMIN) is None, "the revoked token was resurrected"
        assert again.tokens.authenticate(other).token_id == other_id
        assert again.generated_admin_token is None
        assert "revoked" in caplog.text and ADMIN not in caplog.text
        rows = again.store.query("select id, revoked_at from tokens order by id")
        assert [r["id"] for r in rows] == [boot_id, other_id] and rows[0]["revoked_at"]
    finally:
        again.stop()


# --- finding 10: no token in any log line -----------------------------------------------------------
def test_websocket_tokens_never_reach_the_logs(tmp_path):
    lines: list[str] = []

    class Keep(logging.Handler):
        def emit(self, record):
            lines.append(self.format(record))

    keep = Keep()
    keep.setFormatter(logging.Formatter("%(name)s %(message)s"))
    with live_server(fake_station_settings(tmp_path), log_level="info") as (station, port, _):
        loggers = [logging.getLogger(n) for n in ("uvicorn.access", "uvicorn.error")]
        for lg in loggers:
            lg.addHandler(keep)
        try:
            operator_token = station.tokens.create("op", "operator", "test")[1]
            base = f"ws://127.0.0.1:{port}/api/ws"
            with connect(f"{base}?token={ADMIN}&full=false", open_timeout=10) as ws:  # old clients
                assert json.loads(ws.recv(timeout=10))["type"] in ("state", "missions")
            with connect(
                base, subprotocols=["forklift.v1", f"bearer.{operator_token}"], open_timeout=10
            ) as ws:
                assert ws.subprotocol == "forklift.v1"
                assert json.loads(ws.recv(timeout=10))["type"] in ("state", "missions")
            with connect(base, open_timeout=10) as ws:
                ws.send(json.dumps({"type": "auth", "token": operator_token}))
                assert json.loads(ws.recv(timeout=10))["type"] in ("state", "missions")
            with (
                pytest.raises(InvalidStatus, match="403"),
                connect(f"{base}?token=wrong-{ADMIN}", open_timeout=10),
            ):
                pass
            httpx.get(f"http://127.0.0.1:{port}/api/health?token={operator_token}", timeout=10)
            wait_until(
                lambda: sum("/api/ws" in x for x in lines) >= 4, timeout=10, what="WebSocket log lines"
            )
        finally:
            for lg in loggers:
                lg.removeHandler(keep)
    text = "\n".join(lines)
    assert "/api/health?token=<redacted>" in text  # the access log was captured, redacted
    assert ADMIN not in text and operator_token not in text, text


def test_websocket_without_a_valid_first_message_is_closed_4401(srv):
    _, port, _ = srv
    for first in ({"type": "auth", "token": "wrong-token-0123456789"}, {"type": "hello"}, "not json"):
        with connect(f"ws://127.0.0.1:{port}/api/ws", open_timeout=10) as ws:
            ws.send(first if isinstance(first, str) else json.dumps(first))
            with pytest.raises(ConnectionClosed) as closed:
                ws.recv(timeout=10)
        assert closed.value.rcvd.code == 4401, first


# --- finding 14: where the JSON broke ----------------------------------------------------------------
def test_invalid_json_error_names_line_column_and_what_was_expected(client):
    r = client.post(
        "/api/robot/initial-pose", content=b'{"x": 1 "y": 2}', headers={"Content-Type": "application/json"}
    )
    assert r.status_code == 422
    assert r.json()["detail"] == "body: invalid JSON at line 1 column 9: Expecting ',' delimiter"
    body = b'{\n  "steps": [\n    {"type": "wait", "seconds": 1,}\n  ]\n}'
    r = client.post("/api/missions", content=body, headers={"Content-Type": "application/json"})
    assert r.status_code == 422
    assert r.json()["detail"] == (
        "body: invalid JSON at line 3 column 35: Expecting property name enclosed in double quotes"
    )
    assert r.json()["errors"][0]["type"] == "json_invalid"


# --- finding 11: 64-bit overflow and absurd values ---------------------------------------------------
BIG = 2**63


@pytest.mark.parametrize(
    ("method", "path"),
    [
        ("GET", f"/api/missions/{BIG}"),
        ("POST", f"/api/missions/{BIG}/cancel"),
        ("GET", f"/api/runs/{BIG}"),
        ("GET", f"/api/runs?offset={BIG}"),
        ("GET", f"/api/missions?limit={BIG}"),
        ("GET", f"/api/audit?limit={BIG}"),
        ("DELETE", f"/api/tokens/{BIG}"),
        ("GET", f"/api/maps/test_station?version={BIG}"),
        ("GET", f"/api/maps/test_station/grid?version={BIG}"),
        ("GET", f"/api/maps/test_station/download?version={BIG}"),
        ("POST", f"/api/maps/test_station/versions/{BIG}/restore"),
    ],
)
def test_ids_beyond_64_bits_are_422_not_500(client, method, path):
    r = client.request(method, path)
    assert r.status_code == 422, (r.status_code, r.text)
    assert "less than or equal to" in r.json()["detail"], r.text


def test_largest_64_bit_id_is_a_plain_404(client):
    for path in (
        f"/api/missions/{BIG - 1}",
        f"/api/runs/{BIG - 1}",
        f"/api/maps/test_station?version={BIG - 1}",
    ):
        assert client.get(path).status_code == 404, path
    assert client.post("/api/maps/test_station/activate", json={"version": BIG}).status_code == 422


ABSURD = [
    ("/api/robot/initial-pose", {"x": 1.0, "y": 1.0, "yaw": 1e308}),
    ("/api/robot/initial-pose", {"x": 1e300, "y": 1.0}),
    ("/api/robot/initial-pose", {"x": 1.0, "y": 1.0, "covariance": [[1e300, 0, 0], [0, 1, 0], [0, 0, 1]]}),
    ("/api/robot/initial-pose", {"x": 1.0, "y": 1.0, "covariance": [[1, 0, 0], [0, 1, 0], [0, 0, 1e4]]}),
    ("/api/robot/goal", {"pose": {"x": 3.0, "y": 3.0, "yaw": 1e308}}),
    ("/api/missions", {"steps": [{"type": "navigate", "pose": {"x": 3.0, "y": 3.0, "yaw": -1e308}}]}),
    (
        "/api/maps/test_station/edits",
        {"ops": [{"op": "set_station", "name": "s", "pose": {"x": 1e300, "y": 0}}]},
    ),
    ("/api/maps/test_station/edits", {"ops": [{"op": "cells", "cells": [[BIG, 0]], "value": "free"}]}),
    (
        "/api/maps/test_station/edits",
        {"ops": [{"op": "polygon", "value": "free", "polygon": [[0, 0], [1e300, 0], [0, 1]]}]},
    ),
]


@pytest.mark.parametrize(("path", "body"), ABSURD)
def test_absurd_values_are_422_and_change_nothing(srv, client, path, body):
    station, _, _ = srv
    before = station.store.query("select count(*) as n from audit where action != 'auth_failed'")[0]["n"]
    r = client.post(path, json=body)
    assert r.status_code == 422, (r.status_code, r.text)
    assert r.json()["errors"], r.text
    assert (
        station.store.query("select count(*) as n from audit where action != 'auth_failed'")[0]["n"] == before
    )


def test_sensible_pose_with_covariance_is_still_accepted(client):
    r = client.post(
        "/api/robot/initial-pose",
        json={"x": 2.0, "y": 2.0, "yaw": -math.pi, "covariance": [[0.04, 0, 0], [0, 0.04, 0], [0, 0, 0.1]]},
    )
    assert r.status_code == 200, r.text


# --- finding 11: failed authentication throttled and audited ----------------------------------------
def asgi_client(app, token: str | None, address: str) -> SyncASGIClient:
    return SyncASGIClient(app, token, client=(address, 4000))


def test_failed_authentications_are_throttled_per_address_and_audited(srv):
    station, _, _ = srv
    app = create_app(station, manage_station=False)
    bad = asgi_client(app, "guessed-token-0123456789", "10.9.8.7")
    good = asgi_client(app, ADMIN, "10.9.8.7")
    elsewhere = asgi_client(app, "guessed-token-0123456789", "10.9.8.8")
    try:
        codes = [bad.get("/api/robot/state").status_code for _ in range(10)]
        assert codes == [401] * 10
        r = bad.get("/api/robot/state")
        assert r.status_code == 429 and 0 < int(r.headers["Retry-After"]) <= 60
        assert "too many failed authentications" in r.json()["detail"]
        for _ in range(40):
            assert bad.post("/api/missions", json={}).status_code == 429
        assert good.get("/api/auth/me").status_code == 200  # a valid token is never throttled
        assert good.post("/api/robot/estop").status_code == 200
        assert good.post("/api/robot/reset").status_code == 200
        assert elsewhere.get("/api/robot/state").status_code == 401  # other addresses unaffected
    finally:
        for c in (bad, good, elsewhere):
            c.close()
    rows = station.store.query(
        "select * from audit where action like 'auth_%' and detail_json like '%10.9.8.7%'"
    )
    actions = [r["action"] for r in rows]
    assert actions.count("auth_failed") == 10 and actions.count("auth_blocked") == 1, actions
    assert all(r["target"] == "/api/robot/state" for r in rows)
    assert "guessed-token" not in json.dumps(rows)


def test_a_flood_of_failures_cannot_flood_the_audit_table(tmp_path):
    now = [0.0]
    store = Store(tmp_path / "s.sqlite")
    failures = AuthFailures(
        store, limit=10, window_s=60, block_s=60, audit_cap=100, max_clients=50, clock=lambda: now[0]
    )
    for i in range(1000):
        failures.failed(f"10.0.{i // 250}.{i % 250}", "/api/x", "unknown or revoked token")
    assert store.query("select count(*) as n from audit")[0]["n"] == 100
    assert len(failures._fails) <= 50  # bounded memory
    for _ in range(10):
        failures.failed("10.1.1.1", "/api/x", "unknown or revoked token")
    assert failures.retry_after("10.1.1.1") == 60
    now[0] = 61.0
    assert failures.retry_after("10.1.1.1") is None  # the block ends
    failures.failed("10.1.1.1", "/api/x", "unknown or revoked token")  # a new window audits again
    assert store.query("select count(*) as n from audit")[0]["n"] == 101
    store.close()


# --- finding 11: the OpenAPI document says what the server answers --------------------------------
def test_openapi_documents_error_bodies_and_binary_media_types(client):
    doc = client.get("/openapi.json").json()
    schemas = doc["components"]["schemas"]
    assert set(schemas["ValidationErrorOut"]["properties"]) == {"detail", "errors"}
    op = doc["paths"]["/api/robot/initial-pose"]["post"]
    for code in ("401", "403", "409", "413", "422", "429", "503"):
        assert code in op["responses"], code
    assert op["responses"]["422"]["content"]["application/json"]["schema"]["$ref"].endswith(
        "/ValidationErrorOut"
    )
    maps = doc["paths"]
    assert list(maps["/api/maps/{name}/image.png"]["get"]["responses"]["200"]["content"]) == ["image/png"]
    assert list(maps["/api/maps/{name}/download"]["get"]["responses"]["200"]["content"]) == [
        "application/zip"
    ]
    assert (
        "application/json"
        not in maps["/api/maps/{name}/files/{filename}"]["get"]["responses"]["200"]["content"]
    )
    assert list(maps["/api/maps/{name}/image.png"]["get"]["responses"]["404"]["content"]) == [
        "application/json"
    ]
    zip_body = maps["/api/maps/{name}/zip"]["post"]["requestBody"]["content"]
    assert list(zip_body) == ["application/zip"]
    # a real 422 has the documented shape
    r = client.post("/api/robot/teleop", json={"v": 9})
    assert r.status_code == 422 and set(r.json()) == {"detail", "errors"}
    assert {"loc", "msg", "type"} == set(r.json()["errors"][0])
