"""REST: every forklift on the VDA 5050 broker, and pause/resume/cancel per forklift."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, HTTPException

from server.deps import Operator, StationDep, Viewer
from server.fleet_service import FleetUnavailable, UnknownForklift
from server.models import ERROR_RESPONSES

router = APIRouter(prefix="/api", responses=ERROR_RESPONSES, tags=["fleet"])


@router.get("/fleet")
def fleet(*, station: StationDep, _: Viewer) -> dict:
    """Every forklift heard on the broker: ``forklifts`` by serial number (``own_serial``: the
    station's own robot, the console's), each with its connection
    state (VDA 5050 ``connection``), pose and velocity, a summary of its last ``state`` (order,
    driving, paused, errors, ...), its footprint from the factsheet and its colour on the map.
    ``vda5050`` is false (and ``forklifts`` empty) when the station has no broker. With the master
    control running (several forklifts), ``traffic``: its task, node, route, released base and
    reserved nodes and edges, and why it waits (as ``/api/fleet/traffic``)."""
    svc = station.fleet_service
    if svc is None:
        return {"vda5050": False, "broker_connected": False, "forklifts": {}}
    forklifts = svc.snapshot()
    if station.fleet_master is not None:  # the master control's view: task, route, reservations
        traffic = station.fleet_master.snapshot()["vehicles"]
        for serial, f in forklifts.items():
            t = traffic.get(serial)
            if t is not None:
                keys = ("task", "node", "route", "released_to", "reserved", "waiting")
                f["traffic"] = {k: t[k] for k in keys}
    return {"vda5050": True, "broker_connected": svc.connected.is_set(), "own_serial": station.own_serial(),
            "forklifts": forklifts}


@router.post("/fleet/{serial}/{action}", status_code=202)
def fleet_action(*, serial: str, action: Literal["pause", "resume", "cancel"], station: StationDep,
                 who: Operator) -> dict:
    """Pause (``startPause``), resume (``stopPause``) or cancel the order (``cancelOrder``) of one
    forklift, as a VDA 5050 instant action; the forklift's state reports the outcome (202)."""
    svc = station.fleet_service
    if svc is None:
        raise HTTPException(409, "VDA 5050 is off (no MQTT broker): no fleet to command")
    try:
        action_id = svc.instant(serial, action)
    except UnknownForklift as exc:
        raise HTTPException(404, str(exc)) from exc
    except FleetUnavailable as exc:
        raise HTTPException(409, str(exc)) from exc
    station.store.audit(who.name, who.role, f"fleet_{action}", serial, {"action_id": action_id})
    return {"ok": True, "serial": serial, "action": action, "action_id": action_id}
