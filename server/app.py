"""The FastAPI application: REST under ``/api``, live state over ``/api/ws``, the console at ``/``.

``create_app(station)`` wires the routers to a ``Station``; errors from the layers below become
4xx/5xx answers with a ``detail`` message: bad map files and values 422, unknown things 404,
wrong mission status 409, robot process down 503.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from swagger_ui_bundle import swagger_ui_path

from robot.mapfile import MapFileError, MapTooLarge
from server import routes_admin, routes_maps, routes_missions, routes_robot
from server.maps import MapNotFound
from server.mission_service import InvalidMission, describe_location
from server.missions import MissionError, MissionNotFound
from server.station import Station
from server.supervisor import RobotUnavailable

log = logging.getLogger("forklift.app")
WS_PERIOD_S = 0.1


def _validation_message(exc: RequestValidationError) -> str:
    parts = []
    for e in exc.errors():
        loc = describe_location(e.get("loc", ()))  # mission steps named 1-based, as the console
        parts.append(f"{loc or 'body'}: {e.get('msg')}")
    return "; ".join(parts) or "invalid request"


def create_app(station: Station, manage_station: bool = True) -> FastAPI:
    """The app for ``station``; with ``manage_station`` the app's lifespan starts and stops it."""

    @asynccontextmanager
    async def lifespan(app: FastAPI):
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

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [
            {"loc": list(e.get("loc", ())), "msg": e.get("msg"), "type": e.get("type")} for e in exc.errors()
        ]
        return JSONResponse({"detail": _validation_message(exc), "errors": errors}, status_code=422)

    def handler(status: int):
        async def h(request: Request, exc: Exception) -> JSONResponse:
            return JSONResponse({"detail": str(exc)}, status_code=status)

        return h

    app.add_exception_handler(MissionNotFound, handler(404))
    app.add_exception_handler(MapNotFound, handler(404))
    app.add_exception_handler(MissionError, handler(409))
    app.add_exception_handler(InvalidMission, handler(422))
    app.add_exception_handler(MapFileError, handler(422))
    app.add_exception_handler(MapTooLarge, handler(413))
    app.add_exception_handler(RobotUnavailable, handler(503))
    app.add_exception_handler(ValueError, handler(422))

    for r in (routes_robot.router, routes_missions.router, routes_maps.router, routes_admin.router):
        app.include_router(r)

    def _missions(ids: list[int] | None) -> list[dict]:
        """The missions ``ids`` as the REST API gives them (None: the 50 newest)."""
        if ids is None:
            return station.missions.list(limit=50)
        out = []
        for mid in ids:
            with contextlib.suppress(MissionNotFound):
                out.append(station.missions.get(mid))
        return out

    @app.websocket("/api/ws")
    async def ws(websocket: WebSocket, token: str = "", full: bool = True) -> None:
        """Live robot state (as ``GET /api/robot/state?full=true``) at 10 Hz, and a ``missions``
        message (the changed missions, as ``GET /api/missions/{id}``) whenever a mission's status or
        step changes; ``?token=`` authenticates, and a token revoked meanwhile closes the socket
        (code 4401) within one cycle."""
        who = station.tokens.authenticate(token)
        if who is None:
            await websocket.close(code=4401, reason="unknown or missing token (?token=...)")
            return
        await websocket.accept()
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
                await websocket.send_json({"type": "state", "state": station.state_dict(full=full)})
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
