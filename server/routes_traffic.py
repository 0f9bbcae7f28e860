"""REST: the route graph of a map version, and the master control's traffic and tasks (issue 15)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, HTTPException
from pydantic import BaseModel, Field

from server.deps import Admin, Operator, StationDep, VersionQuery, Viewer
from server.fleet.graph import GraphError, RouteGraph
from server.fleet.master import Leg, MasterControl, drop, pick
from server.fleet.traffic import TrafficError
from server.models import ERROR_RESPONSES

router = APIRouter(tags=["fleet"], responses=ERROR_RESPONSES)


def _graph_out(name: str, row: dict, graph: RouteGraph) -> dict[str, Any]:
    return {"map": name, "version": row["version"], "version_id": row["id"], "derived": graph.derived,
            "graph": graph.to_json()}


@router.get("/api/maps/{name}/route-graph")
def get_route_graph(*, name: str, version: VersionQuery = None, station: StationDep, _: Viewer) -> dict:
    """The version's route graph (derived from its stations and free space unless edited)."""
    row, graph = station.route_graphs.get(name, version)
    return _graph_out(name, row, graph)


@router.put("/api/maps/{name}/route-graph")
def put_route_graph(*, name: str, version: VersionQuery = None,
                    body: Annotated[dict[str, Any], Body(description="nodes and edges, as GET's 'graph'")],
                    station: StationDep, who: Admin) -> dict:
    """Replace the version's route graph whole; 422 naming the field when it is not a graph."""
    try:
        row, graph = station.route_graphs.put(name, version, body, who.name)
    except GraphError as exc:
        raise HTTPException(422, str(exc)) from exc
    station.store.audit(who.name, who.role, "route_graph_edit", f"map/{name}/{row['version']}",
                        {"nodes": len(graph.nodes), "edges": len(graph.edges)})
    return _graph_out(name, row, graph)


@router.delete("/api/maps/{name}/route-graph")
def reset_route_graph(*, name: str, version: VersionQuery = None, station: StationDep, who: Admin) -> dict:
    """Drop the edit: the version's graph is derived from the map again."""
    row, graph = station.route_graphs.reset(name, version)
    station.store.audit(who.name, who.role, "route_graph_reset", f"map/{name}/{row['version']}")
    return _graph_out(name, row, graph)


def _master(station) -> MasterControl:
    m = station.fleet_master
    if m is None:
        raise HTTPException(409, "no master control runs (it runs with several forklifts: --robots N)")
    return m


@router.get("/api/fleet/traffic")
def traffic(*, station: StationDep, _: Viewer) -> dict:
    """Per forklift: connection, node, task, order, route, released base, reserved nodes and edges, and
    why it waits; the task queue with assignments; deadlocks found and unresolved; recent events."""
    return _master(station).snapshot()


class LegIn(BaseModel):
    goal: str = Field(min_length=1, max_length=64, description="a node of the route graph")
    action: Literal["pick", "drop"] | None = Field(None, description="a node action at the goal")


class TaskIn(BaseModel):
    legs: list[LegIn] = Field(min_length=1, max_length=32)
    vehicle: str | None = Field(None, max_length=64, description="a serial; default: the nearest idle one")


@router.post("/api/fleet/tasks", status_code=201)
def create_task(*, body: TaskIn, station: StationDep, who: Operator) -> dict:
    """Queue a transport task (legs driven one after the other, each one VDA 5050 order)."""
    m = _master(station)
    legs = [Leg(leg.goal, [pick("p") if leg.action == "pick" else drop("d")] if leg.action else [])
            for leg in body.legs]
    try:
        t = m.submit(legs, vehicle=body.vehicle)
    except TrafficError as exc:
        raise HTTPException(422, str(exc)) from exc
    station.store.audit(who.name, who.role, "fleet_task", t.id, t.as_dict())
    return t.as_dict()


@router.post("/api/fleet/tasks/{task_id}/cancel")
def cancel_task(*, task_id: str, station: StationDep, who: Operator) -> dict:
    m = _master(station)
    if task_id not in m.tasks:
        raise HTTPException(404, f"no fleet task {task_id!r}")
    t = m.cancel_task(task_id)
    station.store.audit(who.name, who.role, "fleet_task_cancel", task_id)
    return t.as_dict()
