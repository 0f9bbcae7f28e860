"""Live mapping with the station's rules: start, progress, stop (save as a new map), cancel.

The robot builds the map (``robot.runtime.mapping_mode``); the station decides when it may and
what becomes of the result:

* Start (operator): refused while a mission is queued or running, while the e-stop is pressed
  (latched or reported), and while mapping already runs; the robot's own refusals come back with
  its reason.
* Progress: the robot's ``MappingStatus`` (scans, nodes, loop closures, free area) and the latest
  growing grid, which comes in one state per refresh and is kept here for the console and the
  3-D view.
* Stop: the map name is checked first (a new map: it must not exist yet); the robot writes the map
  into ``<data_dir>/mapping/<name>/`` all-or-nothing and runs localized on it; the files are then
  imported through ``MapStore.import_file``, validated as any upload, as version 1 with the note
  "mapped on <date>", and activated by the ordinary activation rules (``map_service.activate``),
  so the server's active map follows. Too few scans: 422 and nothing written, mapping goes on. If
  the import or the activation fails the robot is given the active map back.
* Cancel: the map is dropped and the robot goes back to the active map.
"""

from __future__ import annotations

import threading
import time
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any

from robot.mapfile import MapFileError
from robot.runtime.interface import (
    MAPPING_WARMING_UP,
    MappingStatus,
    RobotState,
    StartMapping,
    StopMapping,
)
from robot.slam.live import MIN_NODES
from server import map_service
from server.maps import MapNotFound, check_name

if TYPE_CHECKING:
    from robot.grid import OccupancyGrid
    from server.auth import Principal
    from server.station import Station

ANSWER_TIMEOUT_S = 10.0  # a start or a cancel is answered within a control cycle or two
SAVE_TIMEOUT_S = 60.0  # a stop solves the graph and writes the files before it answers
WARM_UP_WAIT_S = 60.0  # a start right after the robot process (re)started waits for its warm-up


class MappingConflict(Exception):
    """Mapping cannot start or stop now (409); ``str(exc)`` says why."""


class MappingRejected(Exception):
    """The request cannot be carried out as asked (422): too few scans, a bad or taken name."""


class MappingUnanswered(Exception):
    """The robot did not answer in time (504)."""


def status_dict(st: MappingStatus | None) -> dict[str, Any] | None:
    if st is None:
        return None
    return {"active": st.active, "scans": st.scans, "nodes": st.nodes, "loop_closures": st.loop_closures,
            "free_area_m2": st.free_area_m2, "grid_version": st.grid_version}


class MappingService:
    """One per station; listens to the robot's states for the growing grid."""

    def __init__(self, station: Station) -> None:
        self.station = station
        self._lock = threading.Lock()
        self._command_lock = threading.Lock()  # one start/stop/cancel at a time
        self._seq = 0
        self._grid: tuple[int, OccupancyGrid] | None = None
        self.started_by: str | None = None
        self.started_at: str | None = None
        station.supervisor.state_listeners.append(self._on_state)

    # --- robot state ------------------------------------------------------------------------
    def _on_state(self, s: RobotState) -> None:
        if s.mapping_grid is not None and s.mapping is not None:
            with self._lock:
                self._grid = (s.mapping.grid_version, s.mapping_grid)

    def _status(self) -> MappingStatus | None:
        s = self.station.supervisor.latest()
        return None if s is None or self.station.supervisor.latest_is_stale() else s.mapping

    @property
    def active(self) -> bool:
        st = self._status()
        return bool(st is not None and st.active)

    def live_grid(self) -> tuple[int, OccupancyGrid] | None:
        """(grid_version, grid) of the mapping in progress, None when not mapping or none yet."""
        if not self.active:
            return None
        with self._lock:
            return self._grid

    def progress(self) -> dict[str, Any]:
        """What ``GET /api/mapping`` answers."""
        st = self._status()
        d = status_dict(st) or {"active": False, "scans": 0, "nodes": 0, "loop_closures": 0,
                                "free_area_m2": 0.0, "grid_version": 0}
        d["started_by"] = self.started_by if d["active"] else None
        d["started_at"] = self.started_at if d["active"] else None
        d["min_nodes"] = MIN_NODES  # the robot's rule (robot.slam.live), shown to the console
        return d

    # --- commands -----------------------------------------------------------------------------
    def _command(self, make: Any, timeout: float) -> MappingStatus:
        """Send ``make(command_id)`` and wait for the robot's answer to it; refusals raise
        ``MappingConflict`` with the robot's reason."""
        with self._lock:
            self._seq += 1
            cid = self._seq
        self.station.supervisor.send(make(cid))
        try:
            s = self.station.supervisor.wait_for_state(
                lambda s: s.mapping is not None and s.mapping.command_id == cid, timeout)
        except TimeoutError as exc:
            raise MappingUnanswered(f"the robot did not answer within {timeout:g} s") from exc
        assert s.mapping is not None
        return s.mapping

    def _require_startable(self) -> None:
        st = self.station
        if st.missions.busy():
            raise MappingConflict("a mission is queued or running: finish or cancel it before mapping")
        # the station's latch (a reset clears it at once); a robot still e-stopped refuses by itself
        if st.estop_latched:
            raise MappingConflict("the e-stop is active: reset it before mapping")
        if self.active:
            raise MappingConflict("mapping is already active")
        if st.swaps.active() is not None:
            raise MappingConflict("a battery swap is in progress: finish, cancel or abort it first")

    def start(self, who: Principal, resolution: float = 0.05) -> dict[str, Any]:
        with self._command_lock:
            self._require_startable()
            with self._lock:
                self._grid = None
            deadline = time.monotonic() + WARM_UP_WAIT_S
            answer = self._command(lambda cid: StartMapping(cid, resolution), ANSWER_TIMEOUT_S)
            # a robot (re)started moments ago still loads its mapping kernels: wait for it
            while answer.refused == MAPPING_WARMING_UP and time.monotonic() < deadline:
                time.sleep(0.5)
                answer = self._command(lambda cid: StartMapping(cid, resolution), ANSWER_TIMEOUT_S)
            if answer.refused:
                raise MappingConflict(f"the robot refused to map: {answer.refused}")
            self.started_by = who.name
            self.started_at = _now_iso()
            self.station.store.audit(who.name, who.role, "mapping_start", "robot", {"resolution": resolution})
            return self.progress()

    def stop(self, who: Principal, name: str | None = None) -> dict[str, Any]:
        """Save the map as a new map (version 1) and make it the active one."""
        with self._command_lock:
            if not self.active:
                raise MappingConflict("mapping is not active: start it first (POST /api/mapping/start)")
            name = name or f"mapped_{datetime.now(UTC).strftime('%Y%m%d_%H%M%S')}"
            try:
                check_name(name)
            except MapFileError as exc:
                raise MappingRejected(str(exc)) from exc
            if _exists(self.station, name):
                raise MappingRejected(f"a map named {name!r} exists already: choose another name")
            out = self.station.settings.data_dir / "mapping" / name
            if out.exists():
                raise MappingRejected(f"{out} exists already (an earlier mapping of that name): choose "
                                      "another name")
            answer = self._command(lambda cid: StopMapping(cid, out_dir=str(out)), SAVE_TIMEOUT_S)
            if answer.refused:
                raise (MappingRejected if "too few scans" in answer.refused else MappingConflict)(
                    f"map not saved: {answer.refused}")
            stats = status_dict(answer)
            note = f"mapped on {_now_iso()[:16].replace('T', ' ')} UTC"
            try:
                info = self.station.maps.import_file(name, out / "map.yaml", who.name, note=note)
                self.station.store.audit(who.name, who.role, "map_upload", f"map/{name}",
                                         {**info, "mapped": stats})
                active = map_service.activate(self.station, who, name, info["version"])
            except Exception:
                self._back_to_active_map()
                raise
            detail = {"map": name, **(stats or {})}
            self.station.store.audit(who.name, who.role, "mapping_stop", "robot", detail)
            return {**info, **active, "note": note, "mapping": stats}

    def cancel(self, who: Principal) -> dict[str, Any]:
        with self._command_lock:
            if not self.active:
                raise MappingConflict("mapping is not active: nothing to cancel")
            answer = self._command(lambda cid: StopMapping(cid, discard=True), ANSWER_TIMEOUT_S)
            if answer.refused:
                raise MappingConflict(f"the robot refused to cancel mapping: {answer.refused}")
            self.station.store.audit(who.name, who.role, "mapping_cancel", "robot", status_dict(answer))
            return {"ok": True, "mapping": status_dict(answer)}

    def _back_to_active_map(self) -> None:
        """The saved map could not become the active one: the robot runs on the active map again."""
        active = self.station.maps.active()
        if active is None:
            return
        row, _ = active
        try:
            path = self.station.maps.write_files(row["name"], row["version"])
            self.station.supervisor.set_map(str(path), timeout=map_service.ACTIVATE_TIMEOUT_S)
        except Exception:  # the robot's state shows the map it runs on; nothing more to do here
            pass


def _exists(station: Station, name: str) -> bool:
    try:
        station.maps.map_row(name)
    except MapNotFound:
        return False
    return True


def _now_iso() -> str:
    return datetime.fromtimestamp(time.time(), UTC).isoformat(timespec="seconds")
