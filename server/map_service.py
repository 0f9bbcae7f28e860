"""Map activation with the station's rules, for every way in (the activate route, a mapping stop).

Activation gives the robot a stored version and makes it the active map only once the robot has
accepted it: the files are written under the data directory, ``SetMap`` is sent and its answer
awaited; a refusal or no answer leaves the active map as it was. Refusals are domain exceptions
the routes turn into HTTP answers.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from server.supervisor import MapRefused

if TYPE_CHECKING:
    from server.auth import Principal
    from server.station import Station

ACTIVATE_TIMEOUT_S = 10.0  # how long activation waits for the robot to accept or refuse the map


class ActivationRefused(Exception):
    """The station will not change the map now (409); ``str(exc)`` says why."""


class RobotRefusedMap(Exception):
    """The robot refused the map (422); the active map is unchanged."""


class RobotDidNotAnswer(Exception):
    """No answer from the robot in time (504); the active map is unchanged."""


def activate(station: Station, who: Principal, name: str, version: int | None = None) -> dict[str, Any]:
    """Give the robot ``name`` at ``version`` (default: newest) and, once it accepted, make it the
    active map and its stations the station list; audited."""
    if station.missions.busy():
        raise ActivationRefused("a mission is queued or running: finish or cancel it before changing the map")
    if station.mapping.active:
        raise ActivationRefused("mapping is active: stop or cancel it before changing the map")
    row = station.maps.version_row(name, version)
    path = station.maps.write_files(name, row["version"])
    try:
        station.supervisor.set_map(str(path), timeout=ACTIVATE_TIMEOUT_S)
    except MapRefused as exc:
        raise RobotRefusedMap(f"the robot refused map {name!r} version {row['version']}: {exc}; "
                              "the active map is unchanged") from exc
    except TimeoutError as exc:
        raise RobotDidNotAnswer(f"the robot did not answer within {ACTIVATE_TIMEOUT_S:g} s; the active "
                                "map is unchanged (see /api/robot/state for the map it runs on)") from exc
    station.maps.set_active(row["id"])
    station.inventory.sync_from_map(station.stations())  # its bays and slots join the station
    info = {"map": name, "version": row["version"], "version_id": row["id"], "path": str(path)}
    station.store.audit(who.name, who.role, "map_activate", f"map/{name}", info)
    return info
