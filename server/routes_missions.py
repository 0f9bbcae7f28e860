"""REST: missions (queue, pause, resume, cancel) and runs (history with trajectories)."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse

from server.deps import IdPath, LimitQuery, OffsetQuery, Operator, StationDep, Viewer
from server.mission_service import hold_note, queue_mission
from server.missions import ACTIVE, TERMINAL
from server.models import ERROR_RESPONSES, MissionIn
from server.runs import get_run, list_runs, recording_of

router = APIRouter(prefix="/api", responses=ERROR_RESPONSES)
STATUSES = ("queued", *ACTIVE, *TERMINAL)
_BINARY = {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}}


@router.post("/missions", tags=["missions"], status_code=201)
def create_mission(*, body: MissionIn, station: StationDep, who: Operator) -> dict:
    """Queue a mission of ordered steps (navigate, dock, lift, wait); it runs after those before it."""
    return queue_mission(station, who, body.steps, body.name, body.model_dump())


@router.post("/missions/resume-queue", tags=["missions"])
def resume_queue(*, station: StationDep, who: Operator) -> dict:
    """Let queued missions start again after an e-stop (409 while the e-stop is still pressed).

    Releasing the e-stop never starts motion by itself: the queue stays held until an operator
    resumes it here. Answers whether the queue was held and its state now."""
    was_held = station.missions.resume_queue()
    station.store.audit(who.name, who.role, "queue_resume", "missions", {"was_held": was_held})
    return {"resumed": was_held, **hold_note(station)}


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
    try:
        has = recording_of(station.recorder, run_id) is not None
    except RuntimeError:
        has = False
    r["recording"] = f"/api/runs/{run_id}/recording.mcap" if has else None
    return r


@router.get(
    "/runs/{run_id}/recording.mcap",
    tags=["runs"],
    response_class=FileResponse,
    responses={200: {"description": "the run as MCAP (Foxglove schemas, JSON)", "content": _BINARY},
               409: {"description": "the run is still being recorded"}},
)
def run_recording(*, run_id: IdPath, station: StationDep, _: Viewer) -> FileResponse:
    """The run's recording (laser scans, odometry, pose estimate, frames, plan; in simulation the
    ground truth) as an MCAP file that Foxglove Studio opens; 404 when the run was not recorded."""
    if get_run(station.store, run_id) is None:
        raise HTTPException(404, f"run {run_id} does not exist")
    try:
        path = recording_of(station.recorder, run_id)
    except RuntimeError as exc:
        raise HTTPException(409, str(exc)) from exc
    if path is None:
        raise HTTPException(404, f"run {run_id} has no recording (recording off, or made before it was on)")
    return FileResponse(path, media_type="application/octet-stream", filename=f"run-{run_id}.mcap")
