"""The composition root: database, tokens, maps, robot supervisor, missions, run recorder, 3-D view.

``Station`` is built from ``Settings`` and owns the long-lived parts; the FastAPI app and the viser
view only talk to it. Tests build one with a different robot process target (the test-only fake)
or the real one, and a temporary data directory.
"""

from __future__ import annotations

import collections
import contextlib
import json
import logging
import math
import threading
from pathlib import Path
from typing import Any

import numpy as np

from robot.calibration import apply_calibration
from robot.can.bus import CanBusConfig
from robot.geometry import Pose2D
from robot.navstate import ACTIVE
from robot.params import DEFAULT_PARAMS, RobotParams
from robot.runtime.config import RuntimeConfig
from robot.runtime.interface import EStop, RobotState, SimRemovePack, SimSpawnPack
from robot.vda5050.protocol import VdaConfig
from server.auth import TokenStore
from server.charging import ChargerModel
from server.db import Store
from server.errors import ErrorBook
from server.fleet.graph_store import RouteGraphStore
from server.fleet.master import MasterControl
from server.inventory import Inventory, StationFigures
from server.mapping_service import MappingService, status_dict
from server.maps import MapStore
from server.missions import MissionExecutor
from server.pidlock import ROBOT_LOCK, ROBOT_LOCK_GRACE_S, SERVER_LOCK, PidLock, check_free
from server.runs import RunRecorder
from server.settings import Settings
from server.supervisor import DEFAULT_TARGET, RobotSupervisor, RobotUnavailable
from server.swap_jobs import SwapCoordinator

log = logging.getLogger("forklift.station")
# as Starlette's JSONResponse: compact, UTF-8, NaN refused (JSON has none)
JSON_OPTIONS: dict[str, Any] = {"ensure_ascii": False, "allow_nan": False, "separators": (",", ":")}
ROBOT_MAP_KEY = "robot_map_yaml"  # the map file the robot last said it runs on (its start fallback)


def _pose(p: Pose2D | None) -> dict[str, float] | None:
    return None if p is None else {"x": float(p.x), "y": float(p.y), "yaw": float(p.yaw)}


def _arr(a: np.ndarray | None, decimals: int = 3) -> list | None:
    return None if a is None else np.round(np.asarray(a, dtype=float), decimals).tolist()


def stack_choices(settings: Settings) -> dict[str, str]:
    """The robot stack options set in the settings (empty ones keep the runtime's defaults)."""
    keys = ("backend", "planner", "controller", "sensor")
    return {k: getattr(settings, k) for k in keys if getattr(settings, k)}


def robot_figures(settings: Settings) -> dict[str, RobotParams]:
    """The robot's figures: nominal, with the calibrated wheel radius when a calibration exists.

    In simulation the simulated forklift keeps the nominal (true) figures: the calibration
    changes what the robot believes, not the world it drives in. A calibration file that is not
    one refuses the start (a wrong wheel radius is a wrong odometry everywhere).
    """
    path = settings.calibration_path
    params = DEFAULT_PARAMS
    if path is not None:
        params = apply_calibration(DEFAULT_PARAMS, str(path))
        log.info("calibration %s applied: wheel radius %.5f m", path, params.wheel_radius_m)
    return {"params": params, "sim_params": DEFAULT_PARAMS} if settings.sim else {"params": params}


def vda_config(settings: Settings, mqtt_url: str = "") -> VdaConfig | None:
    """The robot process' VDA 5050 vehicle side: on the broker ``mqtt_url`` (the embedded one that
    ``forklift serve`` started) or ``settings.mqtt_url``; None (off) when neither is set."""
    url = mqtt_url or settings.mqtt_url
    if not url:
        return None
    return VdaConfig(mqtt_url=url, serial_number=settings.robot_serial,
                     manufacturer=settings.vda5050_manufacturer, version=settings.vda5050_version,
                     interface_name=settings.vda5050_interface, tls_ca_file=settings.mqtt_tls_ca_file,
                     tls_insecure=settings.mqtt_tls_insecure)
def station_figures(settings: Settings) -> StationFigures:
    """The station model's figures from the settings (all *assumed*)."""
    return StationFigures(
        seed_packs=settings.station_seed_packs,
        seed_soc=settings.station_seed_soc,
        pack_kwh=settings.station_pack_kwh,
        van_soc_min=settings.station_van_soc_min,
        van_soc_max=settings.station_van_soc_max,
        min_swap_soc=settings.station_min_swap_soc,
        drop_tolerance_m=settings.station_drop_tolerance_m,
        drop_tolerance_rad=settings.station_drop_tolerance_rad,
        seed=settings.station_seed,
    )


class Station:
    def __init__(
        self,
        settings: Settings,
        robot_target: Any = DEFAULT_TARGET,
        runtime_overrides: dict[str, Any] | None = None,
        mqtt_url: str = "",
    ) -> None:
        self.settings = settings
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        # One server and one robot process per data directory, before anything is read or
        # written (a second server would fail the first one's running missions): LockHeld, a
        # ValueError, names the live holder's PID.
        self._server_lock = PidLock(settings.data_dir / SERVER_LOCK, "a station server is").acquire()
        try:
            check_free(settings.data_dir / ROBOT_LOCK, "a robot process is", wait_s=ROBOT_LOCK_GRACE_S)
        except Exception:
            self._server_lock.release()
            raise
        self.store = Store(settings.db_path)
        self.tokens = TokenStore(self.store)
        self.generated_admin_token = self.tokens.bootstrap_admin(settings.admin_token)
        self.maps = MapStore(self.store, settings.data_dir / "maps", max_pixels=settings.map_max_pixels,
                             max_upload_bytes=settings.map_max_upload_bytes)
        self.route_graphs = RouteGraphStore(self.store, self.maps)  # issue 15: traffic graph per map version
        self.fleet_master: MasterControl | None = None  # VDA 5050 master control, when fleet dispatch runs
        self._ensure_map()
        active = self.maps.active()
        assert active is not None
        row, _ = active
        yaml_path = self.maps.write_files(row["name"], row["version"])
        last = self.store.kv_get(ROBOT_MAP_KEY) or ""
        self._robot_map = last
        config = RuntimeConfig(
            map_yaml=str(yaml_path),
            fallback_map_yaml=last if last != str(yaml_path) and Path(last).is_file() else "",
            sim=settings.sim,
            **robot_figures(settings),
            can=CanBusConfig(settings.can_interface, settings.can_channel, settings.can_bitrate),
            vda5050=vda_config(settings, mqtt_url),
            publish_scans=settings.record_runs,  # the run recorder's raw scans
            # the server's executor is part of the stack: simulated time does not outrun it
            lockstep_s=(settings.sim_lockstep_s or None) if settings.sim else None,
            **{"sim_speed": settings.sim_speed, **stack_choices(settings), **(runtime_overrides or {})},
        )
        # every forklift on the VDA 5050 broker (server.fleet_service); None while VDA 5050 is off
        self.fleet_service = None
        if config.vda5050 is not None:
            from server.fleet_service import FleetService

            self.fleet_service = FleetService(config.vda5050)
        self.fleet = None  # several forklifts in one world (server.fleet_world); None: one
        if settings.robots > 1:
            self.fleet = self._fleet(config, robot_target, active[1].stations)
            self.supervisor = self.fleet.supervisors[0]
        else:
            self.supervisor = RobotSupervisor(
                config, robot_target, restart_delay_s=settings.restart_delay_s, lock_dir=settings.data_dir
            )
        self.recorder = RunRecorder(
            self.store, settings.trajectory_period_s,
            recordings_dir=settings.data_dir / "recordings" if settings.record_runs else None,
            recording_max_bytes=settings.recording_max_bytes,
            recordings_max_total_bytes=settings.recordings_max_total_bytes,
            map_grid=self._active_grid,
        )
        self.missions = MissionExecutor(
            self.store, self.supervisor.send, self.recorder, map_version=self.maps.active_version_id
        )
        self.errors = ErrorBook()
        self.supervisor.state_listeners.append(self._observe_errors)
        self.supervisor.state_listeners.append(self.missions.on_state)
        charger = ChargerModel(settings.station_charger_kw)
        self.inventory = Inventory(self.store, station_figures(settings), charger)
        self.inventory.sync_from_map(self.stations())
        self.inventory.seed(self.stations())
        self.swaps = SwapCoordinator(
            self.store, self.inventory, self.missions, self.stations, self._send_robot,
            sim=settings.sim, robot_pid=lambda: self.supervisor.pid, estop_latched=lambda: self.estop_latched,
        )
        self.supervisor.state_listeners.append(self.swaps.on_state)
        self.mapping = MappingService(self)
        self._populated: dict[int, int | None] = {}  # extra fleet process -> the pid populated
        for sup in (self.fleet.supervisors[1:] if self.fleet is not None else []):
            sup.state_listeners.append(lambda st, sup=sup: self._populate_fleet_world(sup, st))
        self.missions.listeners.append(self._on_mission_change)
        self.mission_seq = 0  # counts mission changes; WebSocket clients push the ones they missed
        self._mission_changes: collections.deque[tuple[int, int]] = collections.deque(maxlen=200)
        self.supervisor.event_listeners.append(self._on_robot_event)
        self.robot_events: list[dict[str, Any]] = []
        self.estop_latched = False  # pressed and not reset: re-applied to a restarted robot process
        self.view3d = None
        self._started = False
        self._arrays_cache: tuple[RobotState, dict[str, Any], str] | None = None
        self._lock = threading.Lock()

    def _fleet(self, config: RuntimeConfig, robot_target: Any, stations: dict[str, Pose2D]) -> Any:
        """N robot processes in one simulated world: FL-1 is this station's robot, the others are
        VDA 5050 vehicles on the same broker (``server.fleet_world``)."""
        from server.fleet_world import FleetWorld, fleet_configs, fleet_serials, fleet_starts

        s = self.settings
        if not s.sim:
            raise ValueError("robots > 1 runs simulated forklifts only (sim is off)")
        serials = fleet_serials(s.robots, s.fleet_serial_prefix)
        starts = fleet_starts(s.robots, stations, s.fleet_starts)
        if config.vda5050 is None:
            raise ValueError("robots > 1 needs an MQTT broker (mqtt_port > 0 or mqtt_url)")
        configs = fleet_configs(config, serials, starts, config.vda5050.mqtt_url, config.vda5050,
                                tls_ca_file=s.mqtt_tls_ca_file, tls_insecure=s.mqtt_tls_insecure)
        # only FL-1's states feed the run recorder
        configs = configs[:1] + [c.with_(publish_scans=False) for c in configs[1:]]
        return FleetWorld(configs, robot_target, restart_delay_s=s.restart_delay_s, lock_dir=s.data_dir)

    def _master_control(self) -> MasterControl:
        """The VDA 5050 master control for the fleet, on the active map's route graph and the
        vehicles' broker and topic levels (server.fleet.master)."""
        from server.fleet.master import MasterConfig

        active = self.maps.active()
        assert active is not None and self.fleet is not None
        row, bundle = active
        vda = self.fleet.configs[0].vda5050
        cfg = MasterConfig(mqtt_url=vda.mqtt_url, map_id=bundle.name, version=vda.version,
                           interface_name=vda.interface_name, manufacturer=vda.manufacturer)
        return MasterControl(self.route_graphs.of_version(row["id"]), cfg)

    def _send_robot(self, command: Any) -> None:
        """To the station's robot; with several forklifts in one world a pack put into or taken out
        of the simulated world goes to every process (each simulates the packs of its world; the
        packs they move follow through ``robot.sim.bodies.PackMirror``)."""
        self.supervisor.send(command)
        if self.fleet is None or not isinstance(command, SimSpawnPack | SimRemovePack):
            return
        for sup in self.fleet.supervisors[1:]:
            st = sup.latest()
            there = {p.pack_id for p in (st.sim_packs or [])} if st is not None else set()
            if (command.pack_id in there) == isinstance(command, SimSpawnPack):
                continue  # already as asked
            with contextlib.suppress(RobotUnavailable):
                sup.send(command)

    def _populate_fleet_world(self, sup: Any, state: RobotState) -> None:
        """A new process of a further forklift: the packs on the station's slots and in its vans
        put into its world (the station's own robot's world is the swap coordinator's)."""
        if self._populated.get(id(sup)) == sup.pid or state.sim_packs is None:
            return
        self._populated[id(sup)] = sup.pid
        there = {p.pack_id for p in state.sim_packs}
        for b in self.inventory.in_station():
            loc = self.inventory.location(b)
            pose = None
            if loc["kind"] == "slot":
                pose = self.swaps._pack_pose("slot", loc["name"])
            elif loc["kind"] == "van" and b.get("van_id") is not None:
                van = self.store.get("vans", b["van_id"])
                pose = self.swaps._pack_pose("van", van["bay"]) if van else None
            if pose is not None and b["id"] not in there:
                with contextlib.suppress(RobotUnavailable):
                    sup.send(SimSpawnPack(b["id"], pose))

    def own_serial(self) -> str:
        """The VDA 5050 serial number of this station's own robot process ('' : VDA 5050 off)."""
        cfg = getattr(self.supervisor, "config", None)
        vda = getattr(cfg, "vda5050", None)
        return vda.serial_number if vda is not None else ""

    def _active_grid(self) -> Any:
        """The active map's occupancy grid (what the robot localizes on), or None."""
        active = self.maps.active()
        return active[1].grid if active else None

    def _ensure_map(self) -> None:
        if self.maps.active() is not None:
            return
        existing = self.maps.list()
        if existing:
            self.maps.set_active(existing[0]["head_version_id"])
            return
        path = Path(self.settings.map)
        if not path.is_file():
            raise ValueError(f"the default map {path} does not exist (set FORKLIFT_MAP)")
        info = self.maps.import_file(path.stem, path, who="bootstrap")
        self.maps.set_active(info["version_id"])

    # --- lifecycle ------------------------------------------------------------------------
    def start(self) -> None:
        with self._lock:
            if self._started:
                return
            self._started = True
        self.supervisor.start()
        if self.fleet is not None:
            self.fleet.start(first=False)
            self.fleet_master = self._master_control()
            self.fleet_master.start()
        if self.fleet_service is not None:
            self.fleet_service.start()
        if self.settings.viser_port:
            from server.view3d import View3D

            self.view3d = View3D(
                self,
                host=self.settings.host,
                port=self.settings.viser_port,
                rate_hz=self.settings.viser_rate_hz,
            )
            self.view3d.start()

    def stop(self) -> None:
        if self.view3d is not None:
            self.view3d.stop()
        if self.fleet_master is not None:
            self.fleet_master.stop()
        if self.fleet_service is not None:
            self.fleet_service.stop()
        if self.fleet is not None:
            self.fleet.stop(first=False)
        self.supervisor.stop()
        self.store.close()
        self._server_lock.release()

    def _observe_errors(self, s: RobotState) -> None:
        self.errors.observe("robot", [e.code for e in s.errors], s.stamp)
        if s.map_yaml and s.map_yaml != self._robot_map:  # remembered for the next start's fallback
            self._robot_map = s.map_yaml
            self.store.kv_set(ROBOT_MAP_KEY, s.map_yaml)

    def _on_mission_change(self, mission_id: int) -> None:
        with self._lock:
            self.mission_seq += 1
            self._mission_changes.append((self.mission_seq, mission_id))

    def missions_changed_since(self, seq: int) -> tuple[int, list[int] | None]:
        """(current sequence number, ids of missions changed after ``seq`` in order of their last
        change); the ids are None when more changes happened than are remembered (re-read all)."""
        with self._lock:
            cur = self.mission_seq
            if cur == seq:
                return cur, []
            changes = [c for c in self._mission_changes if c[0] > seq]
            if len(changes) < cur - seq:
                return cur, None
        ids = list(dict.fromkeys(mid for _, mid in reversed(changes)))[::-1]
        return cur, ids

    def _server_errors(self, errors: list[dict[str, Any]]) -> tuple[list[dict], list[dict]]:
        self.errors.observe("server", [e["code"] for e in errors])
        return self.errors.annotate("server", errors)

    def _on_robot_event(self, kind: str, message: str) -> None:
        self.robot_events.append({"kind": kind, "message": message})
        del self.robot_events[:-50]
        if kind == "died":
            self.missions.robot_died(message)
            self.swaps.robot_died(message)
            self.store.audit("robot", "system", "robot_process_died", "robot", {"reason": message})
        elif kind == "restarted":
            if self.estop_latched:  # a crash never releases an e-stop
                with contextlib.suppress(RobotUnavailable):
                    self.supervisor.send(EStop())
            self.store.audit("robot", "system", "robot_process_restarted", "robot", {"message": message})

    # --- state as JSON ----------------------------------------------------------------------
    def state_dict(self, full: bool = False) -> dict[str, Any]:
        """The robot state in VDA 5050 terms (pose, localization, velocity, drives, errors, ...).

        A snapshot that does not describe the present (its process died, the restarted one has
        not reported yet, or the live one has been silent for STATE_STALE_S) is still shown, as
        the last thing known, but marked ``stale`` with its age and ``available: false``.
        With ``full`` also the snapshot's arrays (scan, paths, particles).
        """
        d, s = self._state_base()
        if full and s is not None:
            d.update(self._arrays(s)[0])
        return d

    def state_json(self, full: bool = False) -> str:
        """``state_dict`` as JSON text, for the API and the WebSocket. The arrays are serialised once
        per snapshot however many clients ask (they are most of a full state's bytes and of its
        encoding time); the small rest (ages, mission, errors) per call."""
        d, s = self._state_base()
        text = json.dumps(d, **JSON_OPTIONS)
        if full and s is not None:
            arrays = self._arrays(s)[1]
            text = f"{text[:-1]},{arrays[1:]}" if len(arrays) > 2 else text
        return text

    def _arrays(self, s: RobotState) -> tuple[dict[str, Any], str]:
        """The arrays of snapshot ``s`` as lists and as JSON text, built once per snapshot."""
        cached = self._arrays_cache
        if cached is None or cached[0] is not s:
            arrays = {
                "scan_points": _arr(s.scan_points),
                # a finished navigation's path is history, not a plan: shown only while navigating
                "global_path": _arr(s.global_path) if s.nav_state in ACTIVE else None,
                "local_path": _arr(s.local_path),
                "particles": _arr(s.particles),
            }
            cached = (s, arrays, json.dumps(arrays, **JSON_OPTIONS))
            self._arrays_cache = cached
        return cached[1], cached[2]

    def _state_base(self) -> tuple[dict[str, Any], RobotState | None]:
        """The state without the arrays, and the snapshot it was built from (None: none yet)."""
        s: RobotState | None = self.supervisor.latest()
        sup = self.supervisor
        stale = sup.latest_is_stale()
        process = {
            "alive": sup.alive,
            "pid": sup.pid,
            "restarts": sup.restarts,
            "state_age_s": None if math.isinf(sup.state_age_s()) else round(sup.state_age_s(), 3),
            "last_death": sup.deaths[-1]["reason"] if sup.deaths else None,
        }
        mission = self.missions.active_summary()
        if s is None:
            errors, acked = self._server_errors(
                [{"code": "no_state", "message": "no state from the robot yet", "level": "warning"}]
            )
            return {
                "available": False,
                "process": process,
                "mission": mission,
                "queue_held": self.missions.hold_for(None) or None,
                "queue_resume_required": self.missions.resume_required,
                "localized": False,
                "localization_level": "lost",
                "localization_reason": "no state from the robot yet",
                "errors": errors,
                "acknowledged_errors": acked,
                "battery_state": {"battery_charge": None, "charging": False},
            }, None
        errors, acked = self.errors.annotate(
            "robot", [{"code": e.code, "message": e.message, "level": e.level} for e in s.errors]
        )
        d: dict[str, Any] = {
            "available": not stale,
            "stale": stale,
            "stale_age_s": process["state_age_s"] if stale else None,
            "stamp": s.stamp,
            "pose": _pose(s.pose),
            "covariance": _arr(s.covariance, 6),
            "localized": bool(s.localized),
            "localization_score": float(s.localization_score),
            # the navigator's own judgement (robot.nav.localization); a robot that does not report
            # a level is judged by its flag alone
            "localization_level": s.localization_level or ("localized" if s.localized else "lost"),
            "localization_reason": s.localization_reason,
            "velocity": {"v": float(s.v), "w": float(s.w)},
            "steering_rad": float(s.steering_rad),
            "lift_height_m": float(s.lift_height_m),
            "drives_ok": bool(s.drives_ok),
            "homed": bool(s.homed),
            "estop": bool(s.estop),
            # warming_up: the (re)started robot still prepares its navigator; a goal waits for it
            "navigation": {"state": s.nav_state, "reason": s.nav_reason, "goal": _pose(s.goal),
                           "warming_up": bool(getattr(s, "warming_up", False))},
            "mission": mission,
            "queue_held": self.missions.hold_reason or None,
            "queue_resume_required": self.missions.resume_required,
            "errors": errors,
            "acknowledged_errors": acked,
            "battery_state": {
                "battery_charge": None if s.battery_charge is None else round(float(s.battery_charge), 2),
                "charging": bool(s.charging),
            },
            "collision": bool(s.collision),
            # the load as the robot senses it (lift drive current 0x6078), VDA 5050's load handling
            "load": {"lift_current_a": round(float(s.lift_current_a), 3),
                     "load_detected": bool(s.load_detected), "loaded": bool(s.loaded)},
            "map_yaml": s.map_yaml or None,  # the map file the robot says it runs on
            "mapping": status_dict(s.mapping),  # live mapping's progress (None: never started)
            "sim_speedup": {"max": s.sim_speedup_max, "actual": s.sim_speedup_actual},
            "process": process,
        }
        down = [] if sup.alive else [
            {
                "code": "robot_process_down",
                "level": "fatal",
                "message": process["last_death"] or "robot process is not running",
            }
        ]
        if sup.alive and stale:
            age = process["state_age_s"]
            down.append({
                "code": "robot_state_stale",
                "level": "warning",
                "message": f"no state from the running robot process (pid {sup.pid}) for {age:.1f} s"
                if sup.has_current_state
                else f"the last state ({age:.1f} s old) is from a robot process that died; "
                "waiting for the restarted one",
            })
        server_errors, server_acked = self._server_errors(down)
        d["errors"] += server_errors
        d["acknowledged_errors"] += server_acked
        if s.sim_truth is not None:
            d["sim_truth"] = _pose(s.sim_truth)
        if s.sim_packs is not None:  # simulation only: every pack's true pose
            d["sim_packs"] = [{"id": p.pack_id, **(_pose(p.pose) or {}), "on_forks": bool(p.on_forks)}
                              for p in s.sim_packs]
        return d, s

    def stations(self) -> dict[str, Pose2D]:
        active = self.maps.active()
        return dict(active[1].stations) if active else {}
