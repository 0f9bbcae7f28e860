"""REST: live mapping (start, progress, the growing grid, stop = save as a new map, cancel)."""

from __future__ import annotations

import base64

import numpy as np
from fastapi import APIRouter, HTTPException

from server.deps import Operator, StationDep, Viewer
from server.map_service import ActivationRefused, RobotDidNotAnswer, RobotRefusedMap
from server.mapping_service import MappingConflict, MappingRejected, MappingUnanswered
from server.models import ERROR_RESPONSES, ErrorOut, MappingStartIn, MappingStopIn

router = APIRouter(prefix="/api/mapping", tags=["mapping"], responses={
    **ERROR_RESPONSES, 504: {"model": ErrorOut, "description": "the robot did not answer in time"}})


def _http(exc: Exception) -> HTTPException:
    if isinstance(exc, MappingConflict | ActivationRefused):
        return HTTPException(409, str(exc))
    if isinstance(exc, MappingRejected | RobotRefusedMap):
        return HTTPException(422, str(exc))
    return HTTPException(504, str(exc))


ERRORS = (MappingConflict, MappingRejected, MappingUnanswered, ActivationRefused, RobotRefusedMap,
          RobotDidNotAnswer)


@router.get("")
def progress(*, station: StationDep, _: Viewer) -> dict:
    """Whether mapping runs, and its progress: scans, nodes, loop closures, free area (m^2)."""
    return station.mapping.progress()


@router.post("/start")
def start(*, body: MappingStartIn | None = None, station: StationDep, who: Operator) -> dict:
    """Start mapping: the robot drops its map and localizes by the map it builds as it is driven
    (teleop). 409 while a mission is queued or running, during an e-stop, or when already mapping."""
    try:
        return station.mapping.start(who, body.resolution if body else 0.05)
    except ERRORS as exc:
        raise _http(exc) from exc


@router.get("/grid")
def grid(*, station: StationDep, _: Viewer) -> dict:
    """The growing map as ``GET /api/maps/{name}/grid`` gives a stored one (``data``: base64 of int8
    cells, row 0 at the origin), with its ``grid_version``; 404 while not mapping or before the first."""
    live = station.mapping.live_grid()
    if live is None:
        raise HTTPException(404, "no map is being built (start mapping first) or none has been published yet")
    version, g = live
    return {"grid_version": version, "width": g.width, "height": g.height, "resolution": g.resolution,
            "origin": {"x": g.origin.x, "y": g.origin.y, "yaw": g.origin.yaw}, "stations": {}, "zones": [],
            "data": base64.b64encode(np.ascontiguousarray(g.data, dtype=np.int8).tobytes()).decode()}


@router.post("/stop", status_code=201)
def stop(*, body: MappingStopIn | None = None, station: StationDep, who: Operator) -> dict:
    """Save the map as a new map (version 1, note "mapped on ...") and make it the active map; the
    robot localizes on it without a restart. 409 when not mapping; 422 with too few scans (nothing
    saved, mapping goes on) or a name that is taken."""
    try:
        return station.mapping.stop(who, body.name if body else None)
    except ERRORS as exc:
        raise _http(exc) from exc


@router.post("/cancel")
def cancel(*, station: StationDep, who: Operator) -> dict:
    """Drop the map being built; the robot goes back to the active map. 409 when not mapping."""
    try:
        return station.mapping.cancel(who)
    except ERRORS as exc:
        raise _http(exc) from exc
