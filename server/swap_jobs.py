"""Swap jobs: a van's depleted pack out, a charged one in, as missions on the existing executor.

A job runs its *phases* one after the other, each phase one mission of one step through
``server.missions.MissionExecutor``: approach the bay, dock under the van's pack, ``pick``, back
out, carry to the chosen free slot, dock, ``drop``, back out, then the charged pack the same way
and into the van. The inventory follows the world, never the plan: a battery moves only when a
``pick``/``drop`` step was confirmed by the load sensor, and that move, the phase's success and
the audit row are one SQLite transaction (``on_step_done``, inside the executor's transaction).

One job at a time (the forklift is one): later jobs queue; a job whose best charged pack is below
the minimum state of charge waits (``waiting_battery``) with the charging model's ETA. A phase that
fails for a pick that senses no load fails the job (the inventory was wrong; nothing moved); any
other failure (navigation, e-stop, robot process crash, a refused drop, a server stop) leaves the
job ``interrupted`` with its last confirmed phase: the operator resumes it (from the start of the
interrupted leg) or aborts it to a safe state (the pack on the forks set down in a free slot,
never on the floor). Cancel during a carry does the same abort. Statuses: queued, waiting_battery,
running, succeeded, failed, canceled, interrupted.

Time is the station clock (``server.inventory``); the coordinator runs on the supervisor's state
thread (``on_state``) after the mission executor, and from request threads for the instant actions.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
from typing import TYPE_CHECKING, Any

from robot.geometry import Pose2D
from robot.payload import CARRY_HEIGHT_M, pack_pose_for_dock
from robot.runtime.interface import RobotState, SimRemovePack, SimSpawnPack
from server.db import utcnow
from server.inventory import Inventory, StationConflict, StationNotFound, audit_in, check_plate
from server.missions import MissionError, MissionExecutor

if TYPE_CHECKING:
    from server.db import Store

log = logging.getLogger("forklift.swaps")

STATUSES = ("queued", "waiting_battery", "running", "succeeded", "failed", "canceled", "interrupted")
OPEN = ("queued", "waiting_battery", "running", "interrupted")
TERMINAL = ("succeeded", "failed", "canceled")
SWAP_PHASES = (
    "approach_bay",
    "dock_bay",
    "pick_depleted",
    "back_out_bay",
    "carry_to_slot",
    "dock_slot",
    "drop_depleted",
    "back_out_slot",
    "approach_charged",
    "dock_charged",
    "pick_charged",
    "back_out_charged",
    "carry_to_bay",
    "dock_van",
    "drop_charged",
    "back_out_van",
)
ABORT_PHASES = ("abort_pick", "abort_carry", "abort_dock", "abort_drop", "abort_back_out")
NAVIGATE_PHASES = (
    "approach_bay",
    "back_out_bay",
    "carry_to_slot",
    "back_out_slot",
    "approach_charged",
    "back_out_charged",
    "carry_to_bay",
    "back_out_van",
    "abort_carry",
    "abort_back_out",
)
NAV_TOL = (0.05, 0.035)
DOCK_TOL = (0.01, 0.02)  # the dock goal: the place error it leaves is the pack's place error
SOC_BAND = 5.0  # % below the best charged pack that still counts as "best" (the route decides)
WAIT_CHECK_S = 2.0  # station-clock seconds between looks for a charged pack while waiting


class SwapCoordinator:
    """Creates, runs and recovers swap jobs; feed it every robot state after the executor."""

    def __init__(
        self,
        store: Store,
        inventory: Inventory,
        missions: MissionExecutor,
        stations: Any,  # () -> dict[str, Pose2D] of the active map
        send: Any,  # Command -> None (raises when the robot process is down)
        sim: bool = True,
        robot_pid: Any = lambda: None,
        estop_latched: Any = lambda: False,
    ) -> None:
        self.store = store
        self.inv = inventory
        self.missions = missions
        self.stations = stations
        self.send = send
        self.sim = sim
        self.robot_pid = robot_pid
        self.estop_latched = estop_latched
        self._lock = threading.RLock()
        self._phase_of: dict[int, tuple[int, int, str]] = {}  # mission id -> (job, phase row id, name)
        self._ended: set[int] = set()  # missions of phases that ended (seen by the listener)
        self._spawned_for: Any = object()  # the robot process whose world got the packs
        self._last_wait_check = -1e18
        self.last_state: RobotState | None = None
        self.listeners: list[Any] = []  # called with a job id on every change
        missions.on_step_done = self._on_step_done
        missions.listeners.append(self._on_mission)
        self._recover_after_restart()

    # --- queries -------------------------------------------------------------------------
    def get(self, job_id: int) -> dict[str, Any]:
        j = self.store.get("swap_jobs", job_id)
        if j is None:
            raise StationNotFound(f"swap job {job_id} does not exist")
        phases = self.store.query(
            "select name, status, started_at, ended_at, robot_t0, robot_t1, mission_id from swap_phases "
            "where job_id = ? order by idx",
            [job_id],
        )
        return {
            "id": j["id"],
            "bay": j["bay"],
            "van": j["plate"],
            "status": j["status"],
            "phase": j["phase"],
            "confirmed_phase": j["confirmed_phase"],
            "mode": j["mode"],
            "phases": phases,
            "depleted_battery_id": j["depleted_battery_id"],
            "charged_battery_id": j["charged_battery_id"],
            "depleted_slot": j["depleted_slot"],
            "charged_slot": j["charged_slot"],
            "abort_slot": j["abort_slot"],
            "abort_battery_id": j["abort_battery_id"],
            "reason": j["reason"],
            "eta_s": j["eta_s"],
            "created_at": j["created_at"],
            "created_by": j["created_by"],
            "started_at": j["started_at"],
            "ended_at": j["ended_at"],
            "robot_t0": j["robot_t0"],
            "robot_t1": j["robot_t1"],
        }

    def list(
        self, status: str | None = None, van: str | None = None, battery: str | None = None, limit: int = 100
    ) -> list[dict[str, Any]]:
        where, args = [], []
        if status is not None:
            if status not in STATUSES:
                raise ValueError(f"status must be one of {STATUSES}, got {status!r}")
            where.append("status = ?")
            args.append(status)
        if van is not None:
            where.append("plate = ?")
            args.append(check_plate(van))
        if battery is not None:
            where.append("(depleted_battery_id = ? or charged_battery_id = ?)")
            args += [battery, battery]
        sql = "select id from swap_jobs" + (f" where {' and '.join(where)}" if where else "")
        rows = self.store.query(sql + " order by id desc limit ?", [*args, limit])
        return [self.get(r["id"]) for r in rows]

    def active(self) -> dict[str, Any] | None:
        rows = self.store.query("select * from swap_jobs where status in ('running', 'interrupted') limit 1")
        return rows[0] if rows else None

    def job_at_bay(self, bay: str) -> int | None:
        rows = self.store.query(
            f"select id from swap_jobs where bay = ? and status in {OPEN} order by id limit 1", [bay]
        )
        return rows[0]["id"] if rows else None

    # --- creation and the operator's actions -------------------------------------------------
    def create(self, bay: str, plate: str, who: str, role: str) -> dict[str, Any]:
        """A job for the van at ``bay``; refusals say why and store nothing."""
        plate = check_plate(plate)
        if bay not in self.inv.bays():
            raise StationNotFound(f"bay {bay!r} does not exist; the station has {self.inv.bays()}")
        van = self.inv.present_van(plate=plate)
        at_bay = self.inv.present_van(bay=bay)
        if van is None and at_bay is None:
            raise StationConflict(f"no van is at {bay} (and van {plate} is not at the station)")
        if van is None:
            raise StationNotFound(f"van {plate} is not at the station ({bay} has van {at_bay['plate']})")
        if van["bay"] != bay:
            raise ValueError(f"van {plate} is at {van['bay']}, not at {bay}")
        with self._lock, self.store.tx() as db:
            other = self.job_at_bay(bay)
            if other is not None:
                raise StationConflict(f"swap job {other} at {bay} is not finished yet")
            if self.inv.battery_of_van(van["id"]) is None:
                raise StationConflict(f"van {plate} at {bay} carries no battery to exchange")
            spare = len(self.inv.free_slots()) - (1 if self.inv.on_forks() else 0)
            if spare < 1:
                raise StationConflict(
                    f"no free slot for the depleted pack of van {plate}: every slot is full"
                )
            jid = int(
                db.execute(
                    "insert into swap_jobs (bay, van_id, plate, status, created_at, created_by) "
                    "values (?, ?, ?, 'queued', ?, ?)",
                    [bay, van["id"], plate, utcnow(), who],
                ).lastrowid
            )
            audit_in(db, who, role, "swap_create", f"swap/{jid}", {"bay": bay, "van": plate})
        self._notify(jid)
        return self.get(jid)

    def cancel(self, job_id: int, who: str, role: str) -> dict[str, Any]:
        """Queued or waiting: canceled. Running or interrupted: what is on the forks is set down
        in a free slot first (an abort), then the job is canceled."""
        with self._lock:
            j = self._job(job_id)
            if j["status"] in TERMINAL:
                raise StationConflict(f"swap job {job_id} is already {j['status']}")
            if j["status"] in ("queued", "waiting_battery"):
                with self.store.tx() as db:
                    self._end(db, job_id, "canceled", "canceled by the operator")
                    audit_in(db, who, role, "swap_cancel", f"swap/{job_id}")
                self._notify(job_id)
                return self.get(job_id)
            with self.missions.lock:  # no state between the check and the writes
                self._refuse_under_estop("canceling the swap (its pack is set down in a slot)")
                self._start_abort(j, who, role, "canceled by the operator", "swap_cancel")
        return self.get(job_id)

    def abort(self, job_id: int, who: str, role: str) -> dict[str, Any]:
        with self._lock:
            j = self._job(job_id)
            if j["status"] != "interrupted":
                raise StationConflict(
                    f"swap job {job_id} is {j['status']}: only an interrupted job can be aborted"
                )
            with self.missions.lock:  # no state between the check and the writes
                self._refuse_under_estop("aborting the swap")
                self._start_abort(j, who, role, "aborted by the operator", "swap_abort")
        return self.get(job_id)

    def resume(self, job_id: int, who: str, role: str) -> dict[str, Any]:
        """An interrupted job goes on from the start of the leg it was interrupted in."""
        with self._lock:
            j = self._job(job_id)
            if j["status"] != "interrupted":
                raise StationConflict(
                    f"swap job {job_id} is {j['status']}: only an interrupted job can be resumed"
                )
            with self.missions.lock:  # no state between the check and the writes
                self._refuse_under_estop("resuming the swap")
                s = self.last_state
                pending = self.store.query(
                    "select id, name from swap_phases where job_id = ? and status in ('pending', 'failed') "
                    "and idx >= (select coalesce(max(idx), -1) from swap_phases where "
                    "job_id = ? and status = 'succeeded') "
                    "order by idx",
                    [job_id, job_id],
                )
                names = [p["name"] for p in pending]
                plan = list(ABORT_PHASES if j["mode"] == "abort" else SWAP_PHASES)
                if names:
                    i = plan.index(names[0])
                    while i > 0 and plan[i] not in NAVIGATE_PHASES:
                        i -= 1  # back to the leg's start: a dock, pick or drop starts from its approach
                    names = plan[i:]
                forks = self.inv.on_forks()
                if forks is None and j["mode"] == "swap":
                    names = ["lower_forks", *names]
                elif forks is not None and j["mode"] == "swap" and not (s is not None and s.load_detected):
                    names = ["recover_pick", *names]  # a restarted robot's forks are down: lift it again
                with self.store.tx() as db:
                    db.execute(
                        "update swap_phases set status = 'canceled', ended_at = ? where "
                        "job_id = ? and status = 'pending'",
                        [utcnow(), job_id],
                    )
                    self._append_phases(db, job_id, names)
                    db.execute("update swap_jobs set status = 'running', reason = '' where id = ?", [job_id])
                    audit_in(db, who, role, "swap_resume", f"swap/{job_id}", {"phases": names})
                self.missions.resume_queue()  # the operator's explicit start (as resume-queue)
        self._notify(job_id)
        return self.get(job_id)

    def _refuse_under_estop(self, what: str) -> None:
        """Refuse (409, before anything is written) an action that needs motion while the e-stop
        is pressed: the station's latch or the robot's last state."""
        s = self.last_state
        if self.estop_latched() or self.missions.estop_active() or (s is not None and s.estop):
            raise StationConflict(f"the e-stop is pressed: release it (reset) before {what}")

    def _start_abort(self, j: dict[str, Any], who: str, role: str, reason: str, action: str) -> None:
        job_id = j["id"]
        forks = self.inv.on_forks()
        running_mid = None
        if j["status"] == "running":
            running_mid = self._running_mission(job_id)
        if forks is not None:
            slot = self._abort_slot(j)
            if slot is None:
                raise StationConflict("no free slot to set the pack on the forks down in")
            names = list(ABORT_PHASES)
        else:
            slot, names = None, ["lower_forks"]
        with self.store.tx() as db:
            db.execute(
                "update swap_phases set status = 'canceled', ended_at = ?, robot_t1 = ? "
                "where job_id = ? and status in ('pending', 'running')",
                [utcnow(), self.inv.clock, job_id],
            )
            self._append_phases(db, job_id, names)
            db.execute(
                "update swap_jobs set status = 'running', mode = 'abort', abort_slot = ?, "
                "abort_battery_id = ?, reason = ? where id = ?",
                [slot, forks["id"] if forks else None, reason, job_id],
            )
            audit_in(
                db,
                who,
                role,
                action,
                f"swap/{job_id}",
                {"forks": forks["id"] if forks else None, "slot": slot, "phases": names},
            )
        if running_mid is not None:
            self._phase_of.pop(running_mid, None)
            with contextlib.suppress(MissionError):  # it ended meanwhile
                self.missions.cancel(running_mid, reason)
        if j["status"] == "interrupted":
            self.missions.resume_queue()
        self._notify(job_id)

    def _abort_slot(self, j: dict[str, Any]) -> str | None:
        free = self.inv.free_slots()
        for s in (j["depleted_slot"], j["charged_slot"]):
            if s in free:
                return s
        return free[0] if free else None

    # --- vans ----------------------------------------------------------------------------------
    def van_arrived(self, plate: str, bay: str, soc: float | None, who: str, role: str) -> dict[str, Any]:
        van, bid = self.inv.arrive(plate, bay, soc, who, role)
        self._spawn(bid, self._pack_pose("van", bay))
        return {**self._van_dict(van), "battery_id": bid}

    def van_departs(self, plate: str, who: str, role: str) -> dict[str, Any]:
        plate = check_plate(plate)
        van = self.inv.present_van(plate=plate)
        if van is not None:
            rows = self.store.query(
                f"select id from swap_jobs where van_id = ? and status in {OPEN}", [van["id"]]
            )
            if rows:
                raise StationConflict(
                    f"swap job {rows[0]['id']} of van {plate} is not finished: cancel it first"
                )
        van, bid = self.inv.depart(plate, who, role)
        if bid is not None and self.sim:
            try:
                self.send(SimRemovePack(bid))
            except Exception as exc:  # robot down: its next world is built from the inventory
                log.info("pack %s not removed from the simulated world: %s", bid, exc)
        row = self.store.get("vans", van["id"])
        return {**self._van_dict(row), "battery_id": bid}

    @staticmethod
    def _van_dict(v: dict[str, Any]) -> dict[str, Any]:
        return {
            "plate": v["plate"],
            "bay": v["bay"],
            "arrived_at": v["arrived_at"],
            "departed_at": v["departed_at"],
        }

    # --- the simulated world ----------------------------------------------------------------------
    def _pack_pose(self, kind: str, name: str) -> Pose2D | None:
        st = self.stations()
        key = f"{name}_dock" if kind == "van" else name
        return pack_pose_for_dock(st[key]) if key in st else None

    def _spawn(self, pack_id: str, pose: Pose2D | None) -> None:
        if not self.sim or pose is None:
            return
        try:
            self.send(SimSpawnPack(pack_id, pose))
        except Exception as exc:  # robot down: its next world is built from the inventory
            log.info("pack %s not spawned in the simulated world: %s", pack_id, exc)

    def _populate_world(self, state: RobotState) -> None:
        """A new robot process (a fresh simulated world): every pack of the inventory put there."""
        there = {p.pack_id for p in (state.sim_packs or [])}
        for b in self.inv.in_station():
            if b["id"] in there:
                continue
            loc = self.inv.location(b)
            if loc["kind"] == "slot":
                self._spawn(b["id"], self._pack_pose("slot", loc["name"]))
            elif loc["kind"] == "van":
                van = self.store.get("vans", b["van_id"])
                self._spawn(b["id"], self._pack_pose("van", van["bay"]) if van else None)
            else:  # on the forks: where the forks of the restarted robot are
                self._spawn(b["id"], pack_pose_for_dock(state.sim_truth or state.pose))

    # --- the loop --------------------------------------------------------------------------------
    def on_state(self, state: RobotState) -> None:
        with self._lock:
            self.last_state = state
            pid = self.robot_pid()
            if pid != self._spawned_for:
                self._spawned_for = pid
                self.inv.new_robot_process()
                if self.sim and state.sim_packs is not None:
                    self._populate_world(state)
            self.inv.observe(state.stamp)
            ended, self._ended = self._ended, set()
            for mid in sorted(ended):
                self._phase_ended(mid, state)
            j = self.active()
            if j is not None:
                held = self.missions.hold_for(state)
                if j["status"] == "running" and held and self._held(j, held):
                    pass
                elif j["status"] == "running" and self._running_mission(j["id"]) is None:
                    self._next_phase(j, state)
                return
            if self.missions.busy() or self.missions.hold_for(state):
                return
            self._maybe_start(state)

    def robot_died(self, reason: str) -> None:
        """The robot process died: a running job is interrupted (its phase failed with that reason)."""
        with self._lock:
            j = self.active()
            if j is None or j["status"] != "running":
                return
            mid = self._running_mission(j["id"])
            if mid is None:
                return
            _, pid, name = self._phase_of.pop(mid)
            m = self.store.get("missions", mid)
            if m is not None and m["status"] not in ("succeeded", "failed", "canceled"):
                with contextlib.suppress(MissionError):
                    self.missions.cancel(mid, reason)
            self._interrupt(j["id"], pid, f"phase {name}: {reason}")

    def _held(self, j: dict[str, Any], why: str) -> bool:
        """The queue holds a phase that had not started yet (its mission queued, or not even
        submitted: an e-stop, a restarted robot not localized): the job is interrupted like one
        whose phase failed. False when no phase is left (the job may end: that needs no motion)."""
        mid = self._running_mission(j["id"])
        if mid is None:  # between two phases (the hold came before the next was submitted)
            nxt = self.store.query(
                "select id, name from swap_phases where job_id = ? and status = 'pending' "
                "order by idx limit 1",
                [j["id"]],
            )
            if not nxt:
                return False
            self._interrupt(j["id"], nxt[0]["id"], f"phase {nxt[0]['name']} could not start: {why}")
            return True
        m = self.store.get("missions", mid)
        if m is None or m["status"] != "queued":
            return True
        _, pid, name = self._phase_of.pop(mid)
        with contextlib.suppress(MissionError):
            self.missions.cancel(mid, why)
        self._interrupt(j["id"], pid, f"phase {name} could not start: {why}")
        return True

    def _on_mission(self, mission_id: int) -> None:
        if mission_id in self._phase_of:
            m = self.store.get("missions", mission_id)
            if m is not None and m["status"] in ("succeeded", "failed", "canceled"):
                self._ended.add(mission_id)

    def _maybe_start(self, state: RobotState) -> None:
        rows = self.store.query(
            "select * from swap_jobs where status in ('queued', 'waiting_battery') order by id limit 1"
        )
        if not rows:
            return
        j = rows[0]
        if j["status"] == "waiting_battery" and self.inv.clock - self._last_wait_check < WAIT_CHECK_S:
            return
        self._last_wait_check = self.inv.clock
        free = self.inv.free_slots()
        if not free:
            with self.store.tx() as db:
                self._end(db, j["id"], "failed", "no free slot for the depleted pack")
            self._notify(j["id"])
            return
        depleted = self.inv.battery_of_van(j["van_id"])
        if depleted is None:
            with self.store.tx() as db:
                self._end(db, j["id"], "failed", f"van {j['plate']} carries no battery")
            self._notify(j["id"])
            return
        minimum = self.inv.figures.min_swap_soc
        cands = self.inv.charged_candidates()
        good = [b for b in cands if b["soc"] >= minimum]
        if not good:
            etas = [self.inv.eta_to(b["soc"], b["capacity_kwh"], minimum) for b in cands]
            eta = round(min(etas), 1) if etas else None
            reason = f"no pack at >= {minimum:.0f} %" + (
                f"; the best is ready in {eta:.0f} s" if eta is not None else "; no pack is charging"
            )
            if j["status"] != "waiting_battery" or j["eta_s"] != eta:
                self.store.update(
                    "swap_jobs", j["id"], {"status": "waiting_battery", "eta_s": eta, "reason": reason}
                )
                self._notify(j["id"])
            return
        # the best charged packs (within SOC_BAND of the best), and of those with a free slot the
        # pair with the shortest round: bay -> free slot -> charged pack -> bay
        best = good[0]["soc"]
        bay = j["bay"]
        slot, charged = min(
            ((s, b) for s in free for b in good if b["soc"] >= best - SOC_BAND),
            key=lambda sb: (
                self._distance(bay, sb[0])
                + self._distance(sb[0], sb[1]["slot"])
                + self._distance(sb[1]["slot"], bay)
            ),
        )
        with self.store.tx() as db:
            db.execute(
                "update swap_jobs set status = 'running', depleted_battery_id = "
                "?, charged_battery_id = ?, "
                "depleted_slot = ?, charged_slot = ?, eta_s = NULL, reason = '', "
                "started_at = ?, robot_t0 = ? "
                "where id = ?",
                [depleted["id"], charged["id"], slot, charged["slot"], utcnow(), self.inv.clock, j["id"]],
            )
            self._append_phases(db, j["id"], list(SWAP_PHASES))
            audit_in(
                db,
                "station",
                "system",
                "swap_start",
                f"swap/{j['id']}",
                {"depleted": depleted["id"], "slot": slot, "charged": charged["id"], "from": charged["slot"]},
            )
        log.info(
            "swap %s started: %s -> %s, %s (%.0f %%) from %s",
            j["id"],
            depleted["id"],
            slot,
            charged["id"],
            charged["soc"],
            charged["slot"],
        )
        self._notify(j["id"])
        j = self.store.get("swap_jobs", j["id"])
        self._next_phase(j, state)

    def _distance(self, a: str, b: str) -> float:
        st = self.stations()
        return st[a].distance_to(st[b]) if a in st and b in st else math.inf

    def _next_phase(self, j: dict[str, Any], state: RobotState) -> None:
        rows = self.store.query(
            "select id, name from swap_phases where job_id = ? and status = 'pending' order by idx limit 1",
            [j["id"]],
        )
        if not rows:
            if j["mode"] == "abort":
                what = f"; pack set down in {j['abort_slot']}" if j["abort_slot"] else ""
                status, reason = "canceled", (j["reason"] or "aborted") + what
            else:
                status, reason = "succeeded", ""
            with self.store.tx() as db:
                self._end(db, j["id"], status, reason)
            self._notify(j["id"])
            return
        pid, name = rows[0]["id"], rows[0]["name"]
        j = self.store.get("swap_jobs", j["id"])
        try:
            step = self._step(j, name)
        except (KeyError, ValueError) as exc:
            self._interrupt(j["id"], pid, f"phase {name}: {exc}")
            return
        mid = self.missions.submit([step], who="station", name=f"swap {j['id']}: {name}")
        self._phase_of[mid] = (j["id"], pid, name)
        with self.store.tx() as db:
            db.execute(
                "update swap_phases set status = 'running', started_at = ?, robot_t0 = "
                "?, mission_id = ? where id = ?",
                [utcnow(), self.inv.clock, mid, pid],
            )
            db.execute("update swap_jobs set phase = ?, mission_id = ? where id = ?", [name, mid, j["id"]])
        self._notify(j["id"])
        # its first command goes out on this very state, not on the next one (event-driven: no
        # robot time passes between two phases for want of a state)
        self.missions.start_queued(state)

    def _running_mission(self, job_id: int) -> int | None:
        for mid, (jid, _, _) in self._phase_of.items():
            if jid == job_id:
                return mid
        return None

    def _phase_ended(self, mid: int, state: RobotState) -> None:
        entry = self._phase_of.pop(mid, None)
        if entry is None:
            return
        jid, pid, name = entry
        m = self.store.get("missions", mid)
        if m is None:
            return
        if m["status"] == "succeeded":  # the phase row was confirmed in the step's transaction
            return
        reason = m["reason"] or m["status"]
        if name in ("pick_depleted", "pick_charged") and reason.startswith("pick of"):
            with self.store.tx() as db:
                self._phase_done(db, pid, "failed")
                self._end(db, jid, "failed", reason)
                audit_in(
                    db, "station", "system", "swap_failed", f"swap/{jid}", {"phase": name, "reason": reason}
                )
            self._notify(jid)
            return
        self._interrupt(jid, pid, f"phase {name}: {reason}")

    def _interrupt(self, jid: int, pid: int, reason: str) -> None:
        with self.store.tx() as db:
            self._phase_done(db, pid, "failed")
            db.execute("update swap_jobs set status = 'interrupted', reason = ? where id = ?", [reason, jid])
            audit_in(db, "station", "system", "swap_interrupted", f"swap/{jid}", {"reason": reason})
        log.warning("swap %s interrupted: %s", jid, reason)
        self._notify(jid)

    # --- the confirmation (inside the executor's transaction) ---------------------------------------
    def _on_step_done(
        self, db: Any, mission_id: int, index: int, step: dict[str, Any], state: RobotState
    ) -> None:
        entry = self._phase_of.get(mission_id)
        if entry is None:
            if step["type"] in ("pick", "drop"):
                raise MissionError("a pick or drop outside a swap job has no battery to account for")
            return
        jid, pid, name = entry
        j = dict(next(iter(db.query("select * from swap_jobs where id = ?", [jid]))))
        moved = None
        if step["type"] == "pick":
            bid = step["loadId"]
            b = self.inv.battery(bid)
            if b is None:
                raise StationNotFound(f"battery {bid} does not exist")
            if not b["on_forks"]:
                where = self.inv.location(b)
                self.inv.move(db, bid, "forks")
                moved = {"battery_id": bid, "from": where, "to": {"kind": "forks", "name": "forks"}}
        elif step["type"] == "drop":
            bid = step["loadId"]
            if step["stationType"] == "van":
                self.inv.move(db, bid, "van", van_id=j["van_id"])
                to = {"kind": "van", "name": j["plate"]}
            else:
                self.inv.move(db, bid, "slot", name=step["stationName"])
                to = {"kind": "slot", "name": step["stationName"]}
            moved = {"battery_id": bid, "from": {"kind": "forks", "name": "forks"}, "to": to}
        self._phase_done(db, pid, "succeeded", self.inv.clock_at(state.stamp))
        db.execute("update swap_jobs set confirmed_phase = ? where id = ?", [name, jid])
        if moved is not None:
            p = state.pose
            moved.update(
                {
                    "job": jid,
                    "phase": name,
                    "robot_t": self.inv.clock,
                    "pose": {"x": p.x, "y": p.y, "yaw": p.yaw},
                    "load_detected": bool(state.load_detected),
                }
            )
            audit_in(db, "station", "system", "battery_moved", f"battery/{moved['battery_id']}", moved)

    def _phase_done(self, db: Any, pid: int, status: str, robot_t: float | None = None) -> None:
        db.execute(
            "update swap_phases set status = ?, ended_at = ?, robot_t1 = ? where id = ?",
            [status, utcnow(), self.inv.clock if robot_t is None else robot_t, pid],
        )

    # --- phases as mission steps -------------------------------------------------------------
    def _step(self, j: dict[str, Any], name: str) -> dict[str, Any]:
        st = self.stations()
        bay, dock = j["bay"], f"{j['bay']}_dock"

        def nav(station: str) -> dict[str, Any]:
            p = st[station]
            return {
                "type": "navigate",
                "station": station,
                "goal": p.as_dict(),
                "xy_tolerance": NAV_TOL[0],
                "yaw_tolerance": NAV_TOL[1],
            }

        def dock_at(station: str) -> dict[str, Any]:
            p = st[station]
            return {
                "type": "dock",
                "station": station,
                "goal": p.as_dict(),
                "xy_tolerance": DOCK_TOL[0],
                "yaw_tolerance": DOCK_TOL[1],
            }

        def pick(bid: str, station: str, kind: str) -> dict[str, Any]:
            return {
                "type": "pick",
                "loadId": bid,
                "stationName": station,
                "stationType": kind,
                "height": CARRY_HEIGHT_M,
            }

        def drop(bid: str, station: str, kind: str, dock_station: str) -> dict[str, Any]:
            f = self.inv.figures
            return {
                "type": "drop",
                "loadId": bid,
                "stationName": station,
                "stationType": kind,
                "pack_goal": pack_pose_for_dock(st[dock_station]).as_dict(),
                "xy_tolerance": f.drop_tolerance_m,
                "yaw_tolerance": f.drop_tolerance_rad,
            }

        ds, cs, ab = j["depleted_slot"], j["charged_slot"], j["abort_slot"]
        dep, chg = j["depleted_battery_id"], j["charged_battery_id"]
        if name == "recover_pick":
            forks = self.inv.on_forks()
            if forks is None:
                raise ValueError("nothing on the forks to lift again")
            return pick(forks["id"], "forks", "forks")
        if name == "lower_forks":
            return {"type": "lift", "height": 0.0}
        if name in ABORT_PHASES:
            bid = j["abort_battery_id"]
            if bid is None or ab is None:
                raise ValueError("no pack to set down")
            return {
                "abort_pick": lambda: pick(bid, "forks", "forks"),
                "abort_carry": lambda: nav(f"{ab}_entry"),
                "abort_dock": lambda: dock_at(ab),
                "abort_drop": lambda: drop(bid, ab, "slot", ab),
                "abort_back_out": lambda: nav(f"{ab}_entry"),
            }[name]()
        table = {
            "approach_bay": lambda: nav(bay),
            "dock_bay": lambda: dock_at(dock),
            "pick_depleted": lambda: pick(dep, bay, "van"),
            "back_out_bay": lambda: nav(bay),
            "carry_to_slot": lambda: nav(f"{ds}_entry"),
            "dock_slot": lambda: dock_at(ds),
            "drop_depleted": lambda: drop(dep, ds, "slot", ds),
            "back_out_slot": lambda: nav(f"{ds}_entry"),
            "approach_charged": lambda: nav(f"{cs}_entry"),
            "dock_charged": lambda: dock_at(cs),
            "pick_charged": lambda: pick(chg, cs, "slot"),
            "back_out_charged": lambda: nav(f"{cs}_entry"),
            "carry_to_bay": lambda: nav(bay),
            "dock_van": lambda: dock_at(dock),
            "drop_charged": lambda: drop(chg, bay, "van", dock),
            "back_out_van": lambda: nav(bay),
        }
        return table[name]()

    # --- bookkeeping -------------------------------------------------------------------------------
    def _job(self, job_id: int) -> dict[str, Any]:
        j = self.store.get("swap_jobs", job_id)
        if j is None:
            raise StationNotFound(f"swap job {job_id} does not exist")
        return j

    def _append_phases(self, db: Any, job_id: int, names: list[str]) -> None:
        start = next(
            iter(
                db.execute(
                    "select coalesce(max(idx), -1) + 1 from swap_phases where job_id = ?", [job_id]
                ).fetchone()
            )
        )
        for i, n in enumerate(names):
            db.execute(
                "insert into swap_phases (job_id, idx, name, status) values (?, ?, ?, 'pending')",
                [job_id, start + i, n],
            )

    def _end(self, db: Any, job_id: int, status: str, reason: str) -> None:
        db.execute(
            "update swap_phases set status = 'canceled' where job_id = ? and status = 'pending'", [job_id]
        )
        db.execute(
            "update swap_jobs set status = ?, reason = ?, ended_at = ?, robot_t1 "
            "= ?, eta_s = NULL where id = ?",
            [status, reason, utcnow(), self.inv.clock, job_id],
        )

    def _recover_after_restart(self) -> None:
        """A job left running by a server that stopped is interrupted with its last confirmed
        phase (the executor failed its mission); the operator resumes or aborts it."""
        for j in self.store.query("select * from swap_jobs where status = 'running'"):
            reason = "server stopped while it ran"
            with self.store.tx() as db:
                # a phase whose mission was still queued: that mission ends too (the operator
                # decides what runs next: resume or abort)
                db.execute(
                    "update missions set status = 'canceled', reason = ?, ended_at = ? "
                    "where status = 'queued' "
                    "and id in (select mission_id from swap_phases where job_id = ? and status = 'running')",
                    [reason, utcnow(), j["id"]],
                )
                db.execute(
                    "update swap_phases set status = 'failed', ended_at = ? where "
                    "job_id = ? and status = 'running'",
                    [utcnow(), j["id"]],
                )
                db.execute(
                    "update swap_jobs set status = 'interrupted', reason = ? where id = ?",
                    [reason, j["id"]],
                )
                audit_in(db, "station", "system", "swap_interrupted", f"swap/{j['id']}", {"reason": reason})

    def _notify(self, job_id: int) -> None:
        for cb in list(self.listeners):
            try:
                cb(job_id)
            except Exception:
                log.exception("swap listener failed")
