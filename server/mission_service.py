"""Mission submission, shared by the REST API and the 3-D view: validate, resolve, queue, audit.

Every step is checked against the active map when the mission is submitted, not when its step is
reached: stations must exist, and every goal (a pose, or a station's pose) must lie inside the map,
outside keep-out zones and with the robot's footprint clear of occupied and unmapped cells
(``server.goal_check``, the navigator's own footprint test). A refused mission stores nothing.
Step numbers in messages start at 1, as the console shows them.

Errors are domain exceptions, mapped to HTTP answers by ``server.app``: ``InvalidMission`` (422)
for steps that can never run, ``MissionError`` (409) for a station that cannot take one now.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from pydantic import TypeAdapter, ValidationError

from robot.params import DEFAULT_PARAMS
from server.auth import Principal
from server.goal_check import checker_for
from server.missions import MissionError
from server.models import Step
from server.station import Station

_steps = TypeAdapter(list[Step])


class InvalidMission(ValueError):
    """Steps that can never run on the active map (unknown station, unreachable goal); 422."""


def step_label(number: int, step: dict[str, Any]) -> str:
    """'step 2 (navigate to bay_9)': ``number`` is 1-based; the target is a station or a pose."""
    kind = step.get("type", "?")
    if step.get("station") is not None:
        return f"step {number} ({kind} to {step['station']})"
    pose = step.get("pose") or step.get("goal")
    if isinstance(pose, dict) and "x" in pose and "y" in pose:
        return f"step {number} ({kind} to pose ({float(pose['x']):.2f}, {float(pose['y']):.2f}))"
    return f"step {number} ({kind})"


def describe_location(loc: Sequence[Any]) -> str:
    """A pydantic error location with mission steps named 1-based: ('body', 'steps', 0, 'lift',
    'height') -> 'step 1 (lift): height'. Other locations are joined with dots, as before."""
    parts = [str(x) for x in loc if x != "body"]
    for i in range(len(parts) - 1):
        if parts[i] == "steps" and parts[i + 1].isdigit():
            head = parts[:i]
            n = int(parts[i + 1]) + 1
            rest = parts[i + 2 :]
            kind = rest.pop(0) if rest and rest[0] in ("navigate", "dock", "lift", "wait") else None
            label = f"step {n}" + (f" ({kind})" if kind else "")
            return ".".join([*head, label]) + (f": {'.'.join(rest)}" if rest else "")
    return ".".join(parts)


def _validation_text(exc: ValidationError) -> str:
    return "; ".join(f"{describe_location(('steps', *e['loc']))}: {e['msg']}" for e in exc.errors())


def resolve_steps(station: Station, steps: Sequence[Any]) -> list[dict[str, Any]]:
    """Validated steps with stations turned into goal poses of the active map; every goal is
    checked on that map (``InvalidMission`` naming the first bad step and why)."""
    active = station.maps.active()
    if active is None:
        raise MissionError("no active map")
    _, bundle = active
    params = getattr(station.supervisor.config, "params", DEFAULT_PARAMS)
    checker = checker_for(bundle, params)
    known = bundle.stations
    out: list[dict[str, Any]] = []
    for i, s in enumerate(steps):
        d = s.model_dump(exclude_none=True)
        label = step_label(i + 1, d)
        if s.type in ("navigate", "dock"):
            if getattr(s, "station", None) is not None:
                if s.station not in known:
                    raise InvalidMission(
                        f"{label}: the active map has no station {s.station!r}; it has {sorted(known)}"
                    )
                p = known[s.station]
                d["goal"] = {"x": p.x, "y": p.y, "yaw": p.yaw}
            else:
                d["goal"] = dict(d.pop("pose"))
            g = d["goal"]
            why = checker.problem(float(g["x"]), float(g["y"]), float(g["yaw"]))
            if why:
                raise InvalidMission(f"{label}: {why}")
        out.append(d)
    return out


def hold_note(station: Station) -> dict[str, Any]:
    """What the queue does with a mission submitted now: ``queue_held`` (why it waits, or None)
    and ``queue_resume_required`` (an operator must resume the queue after an e-stop)."""
    ex = station.missions
    reason = ex.hold_for(station.supervisor.latest())
    return {"queue_held": reason or None, "queue_resume_required": ex.resume_required}


def queue_mission(station: Station, who: Principal, steps: Sequence[Any], name: str, detail: Any) -> dict:
    """Validate and queue ``steps`` (pydantic step models) for ``who``; the mission as the API shows
    it, plus the queue's hold state (a mission submitted during an e-stop is held, not refused)."""
    if station.mapping.active:
        raise MissionError("mapping is active: stop or cancel it before submitting missions")
    resolved = resolve_steps(station, steps)
    job = station.swaps.active()
    if job is not None:
        raise MissionError(f"swap job {job['id']} is {job['status']}: finish, cancel or abort it first")
    s = station.supervisor.latest()
    if s is not None and not s.localized:
        raise MissionError("the robot is not localized: set the initial pose first")
    mid = station.missions.submit(resolved, who=who.name, name=name)
    station.store.audit(who.name, who.role, "mission_create", f"mission/{mid}", detail)
    return {**station.missions.get(mid), **hold_note(station)}


def submit_steps(station: Station, who: Principal, raw_steps: list[dict[str, Any]], name: str = "") -> dict:
    """Queue steps given as plain dicts (the goal shortcut, the 3-D view)."""
    try:
        steps = _steps.validate_python(raw_steps)
    except ValidationError as exc:
        raise InvalidMission(_validation_text(exc)) from exc
    return queue_mission(station, who, steps, name, {"steps": raw_steps})
