"""REST: missions (queue, pause, resume, cancel) and runs (history with trajectories)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException
from pydantic import TypeAdapter, ValidationError

from server.auth import Principal
from server.deps import IdPath, LimitQuery, OffsetQuery, Operator, StationDep, Viewer
from server.missions import ACTIVE, TERMINAL
from server.models import ERROR_RESPONSES, MissionIn, Step
from server.routes_robot import check_in_map
from server.runs import get_run, list_runs
from server.station import Station

router = APIRouter(prefix="/api", responses=ERROR_RESPONSES)
STATUSES = ("queued", *ACTIVE, *TERMINAL)
_steps = TypeAdapter(list[Step])


def resolve_steps(station: Station, steps: list[Any]) -> list[dict[str, Any]]:
    """Validated steps with stations turned into goal poses of the active map (422 if unknown)."""
    known = station.stations()
    out: list[dict[str, Any]] = []
    for i, s in enumerate(steps):
        d = s.model_dump(exclude_none=True)
        if s.type in ("navigate", "dock"):
            if getattr(s, "station", None) is not None:
                if s.station not in known:
                    raise HTTPException(
                        422, f"step {i}: the active map has no station {s.station!r}; it has {sorted(known)}"
                    )
                p = known[s.station]
                d["goal"] = {"x": p.x, "y": p.y, "yaw": p.yaw}
            else:
                d["goal"] = dict(d.pop("pose"))
                check_in_map(station, d["goal"]["x"], d["goal"]["y"], f"step {i}: goal")
        out.append(d)
    return out


def queue_mission(station: Station, who: Principal, steps: list[Any], name: str, detail: Any) -> dict:
    resolved = resolve_steps(station, steps)
    s = station.supervisor.latest()
    if s is not None and not s.localized:
        raise HTTPException(409, "the robot is not localized: set the initial pose first")
    mid = station.missions.submit(resolved, who=who.name, name=name)
    station.store.audit(who.name, who.role, "mission_create", f"mission/{mid}", detail)
    return station.missions.get(mid)


def submit_steps(station: Station, who: Principal, raw_steps: list[dict[str, Any]], name: str = "") -> dict:
    """Queue steps given as plain dicts (the goal shortcut, the 3-D view)."""
    try:
        steps = _steps.validate_python(raw_steps)
    except ValidationError as exc:
        raise HTTPException(422, str(exc)) from exc
    return queue_mission(station, who, steps, name, {"steps": raw_steps})


@router.post("/missions", tags=["missions"], status_code=201)
def create_mission(*, body: MissionIn, station: StationDep, who: Operator) -> dict:
    """Queue a mission of ordered steps (navigate, dock, lift, wait); it runs after those before it."""
    return queue_mission(station, who, body.steps, body.name, body.model_dump())


@router.get("/missions", tags=["missions"])
def missions(
    *, status: str | None = None, limit: LimitQuery = 100, station: StationDep, _: Viewer
) -> list[dict]:
    if status is not None and status not in STATUSES:
        raise HTTPException(422, f"status must be one of {STATUSES}, got {status!r}")
    if not 1 <= limit <= 1000:
        raise HTTPException(422, "limit must lie in 1..1000")
    return station.missions.list(status, limit)


@router.get("/missions/{mission_id}", tags=["missions"])
def mission(*, mission_id: IdPath, station: StationDep, _: Viewer) -> dict:
    return station.missions.get(mission_id)


def _action(action: str):
    def endpoint(*, mission_id: IdPath, station: StationDep, who: Operator) -> dict:
        getattr(station.missions, action)(mission_id)
        station.store.audit(who.name, who.role, f"mission_{action}", f"mission/{mission_id}")
        return station.missions.get(mission_id)

    endpoint.__name__ = f"{action}_mission"
    endpoint.__doc__ = f"{action.capitalize()} a mission (instant action)."
    return endpoint


for _name in ("pause", "resume", "cancel"):
    router.add_api_route(
        f"/missions/{{mission_id}}/{_name}", _action(_name), methods=["POST"], tags=["missions"]
    )


@router.get("/runs", tags=["runs"])
def runs(
    *, limit: LimitQuery = 100, offset: OffsetQuery = 0, station: StationDep, _: Viewer
) -> list[dict]:
    if not 1 <= limit <= 1000 or offset < 0:
        raise HTTPException(422, "limit must lie in 1..1000 and offset must not be negative")
    return list_runs(station.store, limit, offset)


@router.get("/runs/{run_id}", tags=["runs"])
def run(*, run_id: IdPath, station: StationDep, _: Viewer) -> dict:
    r = get_run(station.store, run_id)
    if r is None:
        raise HTTPException(404, f"run {run_id} does not exist")
    return r
