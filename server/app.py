"""The FastAPI application: REST under ``/api``, live state over ``/api/ws``, the console at ``/``.

``create_app(station)`` wires the routers to a ``Station``; errors from the layers below become
4xx/5xx answers with a ``detail`` message: bad map files and values 422, unknown things 404,
wrong mission status 409, robot process down 503. The request guard (``server.guard``) answers
401/413/429 before a body is read; tokens are redacted from the server's logs.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request, WebSocket, WebSocketDisconnect
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException
from swagger_ui_bundle import swagger_ui_path

from robot.mapfile import MapFileError, MapTooLarge
from server import (
    routes_admin,
    routes_fleet,
    routes_mapping,
    routes_maps,
    routes_missions,
    routes_robot,
    routes_station,
    routes_traffic,
)
from server.auth import AuthFailures, Principal, install_log_redaction
from server.guard import BODY_LIMIT_SCOPE_KEY, RequestGuard, client_address, too_large
from server.inventory import StationConflict, StationNotFound
from server.maps import MapNotFound
from server.mission_service import InvalidMission, describe_location
from server.missions import MissionError, MissionNotFound
from server.station import Station
from server.supervisor import RobotUnavailable

log = logging.getLogger("forklift.app")
WS_PERIOD_S = 0.1
WS_PROTOCOL = "forklift.v1"  # the subprotocol the console offers, next to "bearer.<token>"
WS_TOKEN_PREFIX = "bearer."
WS_AUTH_TIMEOUT_S = 5.0  # how long an accepted socket may take to send {"type": "auth", ...}


def _json_error_message(error: dict, body: object) -> str:
    """'invalid JSON at line L column C: <what the parser expected>' for a json_invalid error."""
    loc = error.get("loc", ())
    pos = loc[1] if len(loc) > 1 and isinstance(loc[1], int) else None
    what = (error.get("ctx") or {}).get("error") or "not valid JSON"
    if pos is None or not isinstance(body, str):
        return f"invalid JSON: {what}"
    line = body.count("\n", 0, pos) + 1
    column = pos - body.rfind("\n", 0, pos)
    return f"invalid JSON at line {line} column {column}: {what}"


def _validation_errors(exc: RequestValidationError) -> list[dict]:
    out = []
    for e in exc.errors():
        msg = _json_error_message(e, exc.body) if e.get("type") == "json_invalid" else e.get("msg")
        out.append({"loc": list(e.get("loc", ())), "msg": msg, "type": e.get("type")})
    return out


def _validation_message(errors: list[dict]) -> str:
    parts = []
    for e in errors:
        if e["type"] == "json_invalid":
            parts.append(f"body: {e['msg']}")
            continue
        loc = describe_location(e["loc"])  # mission steps named 1-based, as the console
        parts.append(f"{loc or 'body'}: {e['msg']}")
    return "; ".join(parts) or "invalid request"


def _json_errors_in_openapi(app: FastAPI) -> None:
    """Error answers are JSON on every route, also where the success is binary (FastAPI documents
    a route's extra responses with the route's media type, e.g. image/png)."""
    build = app.openapi

    def openapi() -> dict:
        schema = build()
        for operations in schema.get("paths", {}).values():
            for op in operations.values():
                for code, resp in op.get("responses", {}).items():
                    content = resp.get("content")
                    if code[0] in "45" and content and "application/json" not in content:
                        resp["content"] = {"application/json": next(iter(content.values()))}
        return schema

    app.openapi = openapi  # type: ignore[method-assign]


def create_app(station: Station, manage_station: bool = True) -> FastAPI:
    """The app for ``station``; with ``manage_station`` the app's lifespan starts and stops it."""

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        install_log_redaction()  # again: the server may have configured logging since create_app
        if manage_station:
            station.start()
        try:
            yield
        finally:
            if manage_station:
                station.stop()

    app = FastAPI(
        title="forklift-station",
        version="0.1.0",
        lifespan=lifespan,
        docs_url=None,  # served below from local files: a station has no internet for a CDN
        description="Battery-exchange forklift station: robot, missions, maps, history.",
    )
    app.state.station = station
    install_log_redaction()
    settings = station.settings
    failures = AuthFailures(
        station.store, settings.auth_fail_limit, settings.auth_fail_window_s, settings.auth_block_s
    )
    app.state.auth_failures = failures
    app.add_middleware(
        RequestGuard,
        tokens=station.tokens,
        failures=failures,
        max_body_bytes=settings.max_body_bytes,
        max_upload_bytes=settings.map_max_upload_bytes,
    )

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = _validation_errors(exc)
        return JSONResponse({"detail": _validation_message(errors), "errors": errors}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        limit = request.scope.get(BODY_LIMIT_SCOPE_KEY)
        if exc.status_code == 413 and exc.detail == "Content Too Large" and limit is not None:
            return too_large(*limit)  # Starlette's body limiter (set up by the guard) stopped a stream
        return await http_exception_handler(request, exc)

    def handler(status: int):
        async def h(request: Request, exc: Exception) -> JSONResponse:
            return JSONResponse({"detail": str(exc)}, status_code=status)

        return h

    app.add_exception_handler(MissionNotFound, handler(404))
    app.add_exception_handler(MapNotFound, handler(404))
    app.add_exception_handler(StationNotFound, handler(404))
    app.add_exception_handler(StationConflict, handler(409))
    app.add_exception_handler(MissionError, handler(409))
    app.add_exception_handler(InvalidMission, handler(422))
    app.add_exception_handler(MapFileError, handler(422))
    app.add_exception_handler(MapTooLarge, handler(413))
    app.add_exception_handler(RobotUnavailable, handler(503))
    app.add_exception_handler(ValueError, handler(422))

    for r in (routes_robot.router, routes_missions.router, routes_maps.router, routes_admin.router,
              routes_station.router, routes_mapping.router, routes_fleet.router, routes_traffic.router):
        app.include_router(r)
    _json_errors_in_openapi(app)

    def _missions(ids: list[int] | None) -> list[dict]:
        """The missions ``ids`` as the REST API gives them (None: the 50 newest)."""
        if ids is None:
            return station.missions.list(limit=50)
        out = []
        for mid in ids:
            with contextlib.suppress(MissionNotFound):
                out.append(station.missions.get(mid))
        return out

    async def ws_principal(websocket: WebSocket, query_token: str) -> tuple[str, Principal] | None:
        """Authenticate a WebSocket; returns (token, principal) on an accepted socket, else None
        (the socket closed with 4401, or 4429 while the address is blocked).

        The token comes from the subprotocol ``bearer.<token>`` (offered with ``forklift.v1``), or
        else from a first message ``{"type": "auth", "token": ...}`` within 5 s; ``?token=`` still
        works for old clients (redacted from the logs) but puts the secret in the URL."""
        offered = websocket.scope.get("subprotocols") or []
        token = next((p[len(WS_TOKEN_PREFIX):] for p in offered if p.startswith(WS_TOKEN_PREFIX)), "")
        token = token or query_token
        subprotocol = WS_PROTOCOL if WS_PROTOCOL in offered else None
        client = client_address(websocket.scope)
        who = station.tokens.authenticate(token) if token else None
        if token and who is None:  # refused at the handshake (the client sees HTTP 403)
            if failures.retry_after(client) is None:
                failures.failed(client, "/api/ws", "unknown or revoked token")
            await websocket.close(code=4401, reason="unknown or revoked token")
            return None
        await websocket.accept(subprotocol=subprotocol)
        if who is None:
            try:
                msg = await asyncio.wait_for(websocket.receive_json(), WS_AUTH_TIMEOUT_S)
            except (TimeoutError, WebSocketDisconnect, ValueError, KeyError, RuntimeError):
                msg = None
            token = msg.get("token") if isinstance(msg, dict) and msg.get("type") == "auth" else None
            token = token if isinstance(token, str) else ""
            who = station.tokens.authenticate(token) if token else None
        if who is None:
            wait = failures.retry_after(client)
            if wait is not None:
                await websocket.close(code=4429, reason=f"too many failed authentications: wait {wait:.0f} s")
                return None
            if token:
                failures.failed(client, "/api/ws", "unknown or revoked token")
            with contextlib.suppress(RuntimeError):
                await websocket.close(
                    code=4401, reason='unknown or missing token: send {"type": "auth", "token": ...}'
                )
            return None
        return token, who

    @app.websocket("/api/ws")
    async def ws(websocket: WebSocket, token: str = "", full: bool = True) -> None:
        """Live robot state (as ``GET /api/robot/state?full=true``) at 10 Hz, and a ``missions``
        message (the changed missions, as ``GET /api/missions/{id}``) whenever a mission's status or
        step changes. Authenticate with the subprotocols ``["forklift.v1", "bearer.<token>"]`` or
        a first message ``{"type": "auth", "token": "<token>"}``; a token revoked meanwhile closes
        the socket (code 4401) within one cycle."""
        auth = await ws_principal(websocket, token)
        if auth is None:
            return
        token = auth[0]
        seq = station.mission_seq

        async def reader() -> None:  # notices the client going away
            with contextlib.suppress(WebSocketDisconnect, RuntimeError):
                while True:
                    await websocket.receive_text()

        reader_task = asyncio.create_task(reader())
        try:
            while not reader_task.done():
                if station.tokens.authenticate(token) is None:  # revoking clears the token cache
                    await websocket.close(code=4401, reason="the token was revoked")
                    break
                seq, changed = station.missions_changed_since(seq)
                if changed is None or changed:
                    missions = await asyncio.to_thread(_missions, changed)
                    await websocket.send_json({"type": "missions", "missions": missions})
                await websocket.send_text(f'{{"type":"state","state":{station.state_json(full=full)}}}')
                await asyncio.sleep(WS_PERIOD_S)
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            reader_task.cancel()

    app.mount("/docs-assets", StaticFiles(directory=swagger_ui_path), name="docs-assets")

    @app.get("/docs", include_in_schema=False)
    async def docs() -> HTMLResponse:
        """Swagger UI for the OpenAPI document, with its scripts served by this server."""
        return get_swagger_ui_html(
            openapi_url=app.openapi_url or "/openapi.json",
            title="forklift-station API",
            swagger_js_url="/docs-assets/swagger-ui-bundle.js",
            swagger_css_url="/docs-assets/swagger-ui.css",
            swagger_favicon_url="/docs-assets/favicon-32x32.png",
        )

    web_dir = station.settings.web_dir
    if web_dir.is_dir():
        app.mount("/", StaticFiles(directory=str(web_dir), html=True), name="console")
    return app
