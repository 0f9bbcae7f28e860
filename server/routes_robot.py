"""REST: the robot (state, initial pose, e-stop/reset, teleop, goal), stations, health."""

from __future__ import annotations

import time

import numpy as np
from fastapi import APIRouter, HTTPException, Request, Response

from robot.geometry import Pose2D
from robot.params import DEFAULT_PARAMS
from robot.runtime.interface import GlobalLocalization, Teleop
from server import robot_service
from server.deps import Anyone, Operator, StationDep, Viewer
from server.models import ERROR_RESPONSES, ErrorsClearIn, GoalIn, InitialPoseIn, TeleopIn
from server.robot_service import OutsideMap, RobotCommandRefused, require_in_map
from server.station import Station
from server.supervisor import STATE_STALE_S

router = APIRouter(prefix="/api", responses=ERROR_RESPONSES)
TELEOP_AUDIT_GAP_S = 10.0  # teleop arrives at 10+ Hz: audit the start of a driving session, not each command
_teleop_audited: dict[int, float] = {}


def refused(exc: RobotCommandRefused) -> HTTPException:
    """The HTTP answer to a refused robot command: 422 for a pose off the map, else 409."""
    return HTTPException(422 if isinstance(exc, OutsideMap) else 409, str(exc))


def check_in_map(station: Station, x: float, y: float, what: str) -> None:
    """``robot_service.require_in_map`` for the routes: 422 off the map, 409 without an active map."""
    try:
        require_in_map(station, x, y, what)
    except RobotCommandRefused as exc:
        raise refused(exc) from exc


@router.get(
    "/health",
    tags=["station"],
    responses={503: {"description": "starting: the robot process has not sent its first state yet"}},
)
async def health(*, station: StationDep, response: Response) -> dict:
    """``ok`` when the robot process runs and reports; ``starting`` (HTTP 503, so a container
    health check or a load balancer waits) until the running process has sent its first state,
    e.g. after a restart; ``degraded`` while it is down or has been silent for 5 s."""
    sup = station.supervisor
    age = sup.state_age_s()
    if not sup.alive:
        status = "degraded"
    elif not sup.has_current_state:
        status = "starting"
        response.status_code = 503
    else:
        status = "ok" if age < STATE_STALE_S else "degraded"
    return {
        "status": status,
        "robot_alive": sup.alive,
        "restarts": sup.restarts,
        "state_age_s": None if age == float("inf") else round(age, 3),
        "sim": station.settings.sim,
        "sim_speed": station.settings.sim_speed,
        "viser_port": station.settings.viser_port or None,
    }


@router.get("/robot/state", tags=["robot"], response_class=Response,
            responses={200: {"content": {"application/json": {"schema": {"type": "object"}}}}})
async def robot_state(*, full: bool = False, station: StationDep, _: Viewer) -> Response:
    """Pose and covariance, localization, velocity, drives, navigation, mission, errors, e-stop;
    ``sim_truth`` in simulation; with ``full=true`` also scan, paths and particles.

    Serialised by the station (arrays once per snapshot), not by FastAPI's encoder, which walks
    every number of a full state in Python: the console polls this at 10 Hz per client."""
    return Response(station.state_json(full=full), media_type="application/json")


@router.post("/robot/initial-pose", tags=["robot"])
def initial_pose(*, body: InitialPoseIn, station: StationDep, who: Operator) -> dict:
    try:
        robot_service.set_initial_pose(station, who, Pose2D(body.x, body.y, body.yaw), body.covariance)
    except RobotCommandRefused as exc:
        raise refused(exc) from exc
    return {"ok": True}


@router.post("/robot/global-localization", tags=["robot"])
def global_localization(*, station: StationDep, who: Operator) -> dict:
    """Relocalize from scratch: particles over the whole free map (the robot reports when it knows)."""
    if station.missions.active_id is not None:
        raise HTTPException(409, f"mission {station.missions.active_id} is running: pause or cancel it first")
    station.supervisor.send(GlobalLocalization())
    station.store.audit(who.name, who.role, "global_localization", "robot")
    return {"ok": True}


@router.post("/robot/estop", tags=["robot"])
def estop(*, station: StationDep, who: Anyone) -> dict:
    """Emergency stop: allowed for every role. Latched by the station even while the robot process
    is down (``delivered`` false): a restarted process is e-stopped before anything else."""
    delivered = robot_service.press_estop(station, who)
    return {"ok": True, "delivered": delivered}


@router.post("/robot/reset", tags=["robot"])
def reset(*, station: StationDep, who: Operator) -> dict:
    """Release the e-stop and clear drive faults; starts nothing (resume the queue explicitly)."""
    robot_service.release_estop(station, who)
    return {"ok": True}


@router.post("/robot/errors/clear", tags=["robot"])
def clear_errors(*, body: ErrorsClearIn | None = None, station: StationDep, who: Operator) -> dict:
    """Acknowledge listed errors (all, or the given codes) without releasing the e-stop: acknowledged
    warnings leave ``errors`` for ``acknowledged_errors``; fatal ones stay listed, flagged. The same
    error appearing again later is listed anew."""
    codes = None if body is None else body.codes
    done = station.errors.acknowledge(codes)
    station.store.audit(who.name, who.role, "errors_clear", "robot", {"codes": done})
    return {"ok": True, "acknowledged": done}


@router.post("/robot/teleop", tags=["robot"])
def teleop(*, body: TeleopIn, station: StationDep, who: Operator) -> dict:
    """Drive by hand; the command expires after the deadman time, so keep sending it."""
    if station.missions.busy():
        raise HTTPException(409, "teleop is refused while a mission is queued or running")
    s = station.supervisor.latest()
    if s is not None and s.estop:
        raise HTTPException(409, "the e-stop is active: reset it first")
    station.supervisor.send(Teleop(body.v, body.w, deadman_s=station.settings.teleop_deadman_s))
    now = time.monotonic()
    if now - _teleop_audited.get(who.token_id, -1e9) > TELEOP_AUDIT_GAP_S:  # once per driving session
        _teleop_audited[who.token_id] = now
        station.store.audit(who.name, who.role, "teleop", "robot", body.model_dump())
    return {"ok": True, "deadman_s": station.settings.teleop_deadman_s}


@router.post("/robot/goal", tags=["robot"], status_code=201)
def goal(*, body: GoalIn, station: StationDep, who: Operator) -> dict:
    """Send the robot to a station or pose: queued as a one-step navigate mission (so it is recorded)."""
    from server.mission_service import submit_steps

    step = {"type": "navigate"}
    if body.station is not None:
        step["station"] = body.station
    else:
        step["pose"] = body.pose.model_dump()
    return submit_steps(station, who, [step], name="goal")


@router.get("/stations", tags=["maps"])
def stations(*, station: StationDep, _: Viewer) -> list[dict]:
    return [{"name": k, "x": p.x, "y": p.y, "yaw": p.yaw} for k, p in sorted(station.stations().items())]


@router.get("/robot/timing", tags=["robot"])
def timing(*, window_s: float = 10.0, station: StationDep, _: Viewer) -> dict:
    """Diagnostics: how regularly robot states arrive at the server (wall intervals vs. the
    expected control period), plus frames drawn by the 3-D view."""
    if not 0.5 <= window_s <= 60.0:
        raise HTTPException(422, "window_s must lie in 0.5..60")
    cfg = station.supervisor.config
    out = station.supervisor.timing(window_s)
    speed = getattr(cfg, "sim_speed", None)
    period = getattr(cfg, "control_period_s", None)
    out["expected_wall_period_s"] = (period / speed) if (period and speed) else None
    out["view3d_frames"] = station.view3d.frames_drawn if station.view3d is not None else None
    return out


@router.get("/robot/info", tags=["robot"])
def info(*, request: Request, station: StationDep, _: Viewer) -> dict:
    """What the console needs to draw the robot and link the 3-D view: footprint polygons (base_link),
    key dimensions, the 3-D view's URL, simulation flags, the active map, the VDA 5050 topics."""
    from robot.footprint import footprint_parts

    params = getattr(station.supervisor.config, "params", DEFAULT_PARAMS)
    chassis, *tines = (np.round(p, 6).tolist() for p in footprint_parts(params))
    vport = station.settings.viser_port
    host = request.url.hostname or station.settings.host
    active = station.maps.active()
    return {
        "footprint": {"chassis": chassis, "tines": tines},
        "wheelbase_m": params.wheelbase_m,
        "wheel_radius_m": params.wheel_radius_m,
        "lift_stroke_m": list(params.lift_stroke_m),
        "laser_x_m": params.laser_x_m,
        "max_speed_mps": params.max_speed_mps,
        "viser_port": vport or None,
        "viser_url": f"http://{host}:{vport}/" if vport else None,
        "sim": station.settings.sim,
        "sim_speed": station.settings.sim_speed,
        "map": {"name": active[0]["name"], "version": active[0]["version"]} if active else None,
        "vda5050": _vda_info(getattr(station.supervisor.config, "vda5050", None)),
    }


def _vda_info(vda) -> dict | None:
    """Where the robot is reachable as a VDA 5050 vehicle (None: off); the broker's password hidden."""
    if vda is None:
        return None
    from server.settings import redact_url

    return {"version": vda.version, "manufacturer": vda.manufacturer, "serial_number": vda.serial_number,
            "topic_prefix": vda.topic_prefix, "broker": redact_url(vda.mqtt_url)}


@router.post("/view3d/link", tags=["robot"])
def view3d_link(*, request: Request, station: StationDep, who: Viewer) -> dict:
    """A link that opens the live 3-D view signed in as the caller: valid once, for
    ``expires_in_s`` seconds. Operators can set poses and goals there (audited under their name),
    viewers watch; the bearer token itself never reaches the 3-D view."""
    from server.view3d_auth import link_url

    view = station.view3d
    if view is None or view.server is None:
        raise HTTPException(409, "the 3-D view is off on this server (viser_port 0)")
    ticket = view.tickets.issue(who)
    host = request.url.hostname or station.settings.host
    return {
        "url": link_url(request.url.scheme, host, view.server.get_port(), ticket),
        "expires_in_s": view.tickets.ttl_s,
    }
