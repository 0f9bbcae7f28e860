"""The station's inventory in SQLite: bays, slots, vans and battery packs, and the station clock.

Bays and slots come from the active map's stations (``bay_N`` with ``bay_N_dock``; ``rack_N`` and
``shelf_N`` with their ``_entry``). Every battery has exactly one location, a slot, a van or the
forks; the schema (``migrations/0002_station.sql``) enforces it, so a move is one UPDATE that either
happens whole or not at all. Moves are made only inside a transaction the caller opened together
with the phase that confirmed them (``server.swap_jobs``); each is audited in that transaction.

Time is the *station clock*: the robot clock (``RobotState.stamp``) summed over robot processes
(a restarted process starts its clock again) and kept across server restarts, so charging runs as
fast as the simulated world and a history's times never go back.
"""

from __future__ import annotations

import json
import random
import re
import threading
from dataclasses import dataclass
from typing import Any

from robot.geometry import Pose2D
from server.charging import ChargerModel
from server.db import Store, utcnow

CLOCK_KEY = "station_clock_s"
SEEDED_KEY = "station_seeded"
CHARGE_PERIOD_S = 5.0  # station-clock seconds between charging updates
HISTORY_PERIOD_S = 30.0  # station-clock seconds between SOC history points of a charging pack
PLATE_RE = re.compile(r"^[A-Z0-9][A-Z0-9 -]{0,14}[A-Z0-9]$")
SLOT_RE = re.compile(r"^(rack|shelf)_\d+$")
BAY_RE = re.compile(r"^bay_\d+$")


class StationNotFound(LookupError):
    """An unknown bay, slot, van, battery or swap job (404)."""


class StationConflict(Exception):
    """A request the station cannot honour in its present state (409); the message says why."""


@dataclass(frozen=True)
class StationFigures:
    """The figures of the station model; every one *assumed* (the thesis gives none)."""

    seed_packs: int = 5
    seed_soc: float = 95.0
    pack_kwh: float = 40.0
    van_soc_min: float = 10.0
    van_soc_max: float = 40.0
    min_swap_soc: float = 80.0
    drop_tolerance_m: float = 0.03
    drop_tolerance_rad: float = 0.035
    seed: int = 0


def _natural(name: str) -> tuple:
    return tuple(int(p) if p.isdigit() else p for p in re.split(r"(\d+)", name))


def audit_in(db: Any, who: str, role: str, action: str, target: str, detail: Any = None) -> None:
    """An audit row written inside the caller's transaction (it commits or rolls back with it)."""
    db.execute(
        "insert into audit (at, who, role, action, target, detail_json) values (?, ?, ?, ?, ?, ?)",
        [utcnow(), who, role, action, target, json.dumps(detail or {})],
    )


def check_plate(plate: str) -> str:
    """A licence plate as stored (upper case, single spaces); ValueError (422) when it is none."""
    p = " ".join(str(plate).upper().split())
    if not PLATE_RE.match(p):
        raise ValueError(f"plate {plate!r} is not a licence plate (2-16 letters, digits, spaces or '-')")
    return p


class Inventory:
    """Reads and writes of the station model. Thread-safe through the store's lock."""

    def __init__(self, store: Store, figures: StationFigures, charger: ChargerModel) -> None:
        self.store = store
        self.figures = figures
        self.charger = charger
        self._rng = random.Random(figures.seed)
        self._lock = threading.Lock()
        self.clock = float(store.kv_get(CLOCK_KEY, "0") or 0.0)
        self._last_stamp: float | None = None
        self._last_charge = self.clock
        self._last_history: dict[str, float] = {}

    # --- the map and the first start --------------------------------------------------------
    def sync_from_map(self, stations: dict[str, Pose2D]) -> None:
        """Bays and slots of the map added (ones the map lost stay while a battery is in them)."""
        with self.store.tx() as db:
            for name in stations:
                if BAY_RE.match(name) and f"{name}_dock" in stations:
                    db.execute(
                        "insert or ignore into bays (name, dock) values (?, ?)", [name, f"{name}_dock"]
                    )
                if SLOT_RE.match(name) and f"{name}_entry" in stations:
                    db.execute(
                        "insert or ignore into slots (name, entry, kind) values (?, ?, ?)",
                        [name, f"{name}_entry", name.split("_")[0]],
                    )

    def seed(self, stations: dict[str, Pose2D]) -> int:
        """At the very first start: ``seed_packs`` charged packs into the slots (once). The slot
        nearest a bay stays free (the first depleted pack goes there) and the packs fill the next
        nearest ones, so the first swaps have short rounds; the farthest slots stay free."""
        if self.store.kv_get(SEEDED_KEY):
            return 0
        bays = [stations[b] for b in self.bays() if b in stations]

        def reach(name: str) -> float:
            p = stations.get(name)
            return min((p.distance_to(b) for b in bays), default=0.0) if p is not None else float("inf")

        slots = sorted((r["name"] for r in self.store.query("select name from slots")), key=_natural)
        slots.sort(key=reach)
        n = min(self.figures.seed_packs, len(slots))
        order = slots[1:] + slots[:1] if n < len(slots) else slots
        with self.store.tx() as db:
            for name in order[:n]:
                self._new_battery(db, self.figures.seed_soc, slot=name)
            db.execute("insert or replace into kv (key, value) values (?, ?)", [SEEDED_KEY, str(n)])
            audit_in(db, "station", "system", "station_seed", "inventory", {"packs": n, "slots": order[:n]})
        return n

    def _new_battery(self, db: Any, soc: float, slot: str | None = None, van_id: int | None = None) -> str:
        n = int(next(iter(db.execute("select count(*) from batteries").fetchone()))) + 1
        bid, serial = f"PK-{n:04d}", f"FS40-{n:06d}"
        db.execute(
            "insert into batteries (id, serial, capacity_kwh, soc, charge_cycles, health, slot, van_id, "
            "on_forks, created_at) values (?, ?, ?, ?, 0, 100, ?, ?, NULL, ?)",
            [bid, serial, self.figures.pack_kwh, round(float(soc), 3), slot, van_id, utcnow()],
        )
        db.execute(
            "insert into soc_history (battery_id, robot_t, soc) values (?, ?, ?)", [bid, self.clock, soc]
        )
        return bid

    # --- the clock and charging --------------------------------------------------------------
    def clock_at(self, stamp: float) -> float:
        """The station clock at robot stamp ``stamp`` (a state not observed yet: the mission
        executor confirms a step on the state before ``observe`` has seen it), without charging."""
        with self._lock:
            last = self._last_stamp
            return self.clock + (stamp - last) if last is not None and stamp >= last else self.clock

    def observe(self, stamp: float) -> None:
        """A robot state's stamp: advance the station clock, and charge the packs in the slots."""
        with self._lock:
            last = self._last_stamp
            self._last_stamp = stamp
            if last is None or stamp < last:  # a (re)started robot process: its clock starts anew
                return
            self.clock += stamp - last
            if self.clock - self._last_charge < CHARGE_PERIOD_S:
                return
            dt, self._last_charge = self.clock - self._last_charge, self.clock
        self._charge(dt)

    def new_robot_process(self) -> None:
        """The next stamp is from a new robot process (its clock restarted)."""
        with self._lock:
            self._last_stamp = None

    def _charge(self, dt: float) -> None:
        rows = self.store.query(
            "select id, soc, capacity_kwh, charge_cycles from batteries where slot is not null"
        )
        now = self.clock
        with self.store.tx() as db:
            for r in rows:
                soc = self.charger.advance(r["soc"], dt, r["capacity_kwh"])
                if soc == r["soc"]:
                    continue
                cycles = r["charge_cycles"] + (soc - r["soc"]) / 100.0
                db.execute(
                    "update batteries set soc = ?, charge_cycles = ? where id = ?", [soc, cycles, r["id"]]
                )
                if now - self._last_history.get(r["id"], -1e18) >= HISTORY_PERIOD_S or soc >= 100.0:
                    self._last_history[r["id"]] = now
                    db.execute(
                        "insert into soc_history (battery_id, robot_t, soc) values (?, ?, ?)",
                        [r["id"], now, round(soc, 3)],
                    )
            db.execute("insert or replace into kv (key, value) values (?, ?)", [CLOCK_KEY, repr(self.clock)])

    def soc_history(self, battery_id: str) -> dict[str, Any]:
        if not self.store.query("select id from batteries where id = ?", [battery_id]):
            raise StationNotFound(f"battery {battery_id!r} does not exist")
        rows = self.store.query(
            "select robot_t, soc from soc_history where battery_id = ? order by robot_t, id", [battery_id]
        )
        return {"battery_id": battery_id, "points": [[r["robot_t"], r["soc"]] for r in rows]}

    def eta_to(self, soc: float, capacity_kwh: float, target: float) -> float:
        return self.charger.time_to(soc, target, capacity_kwh)

    # --- reads --------------------------------------------------------------------------------
    def bays(self) -> list[str]:
        return sorted((r["name"] for r in self.store.query("select name from bays")), key=_natural)

    def slots(self) -> list[dict[str, Any]]:
        rows = self.store.query(
            "select s.name, s.entry, s.kind, b.id as battery_id from slots s left "
            "join batteries b on b.slot = s.name"
        )
        return sorted(rows, key=lambda r: _natural(r["name"]))

    def free_slots(self) -> list[str]:
        return [s["name"] for s in self.slots() if s["battery_id"] is None]

    def present_van(self, plate: str | None = None, bay: str | None = None) -> dict[str, Any] | None:
        if plate is not None:
            rows = self.store.query("select * from vans where plate = ? and departed_at is null", [plate])
        else:
            rows = self.store.query("select * from vans where bay = ? and departed_at is null", [bay])
        return rows[0] if rows else None

    def battery(self, battery_id: str) -> dict[str, Any] | None:
        rows = self.store.query("select * from batteries where id = ?", [battery_id])
        return rows[0] if rows else None

    def battery_of_van(self, van_id: int) -> dict[str, Any] | None:
        rows = self.store.query("select * from batteries where van_id = ?", [van_id])
        return rows[0] if rows else None

    def on_forks(self) -> dict[str, Any] | None:
        rows = self.store.query("select * from batteries where on_forks = 1")
        return rows[0] if rows else None

    def charged_candidates(self, exclude_slot: str | None = None) -> list[dict[str, Any]]:
        """Packs in slots, best charged first."""
        rows = self.store.query(
            "select * from batteries where slot is not null and slot is not ? order by soc desc, id",
            [exclude_slot],
        )
        return rows

    def in_station(self) -> list[dict[str, Any]]:
        """Every battery the station holds: in a slot, on the forks, or in a van at a bay."""
        return self.store.query(
            "select b.* from batteries b left join vans v on v.id = b.van_id "
            "where b.van_id is null or v.departed_at is null order by b.id"
        )

    def location(self, b: dict[str, Any]) -> dict[str, str]:
        if b["slot"] is not None:
            return {"kind": "slot", "name": b["slot"]}
        if b["on_forks"]:
            return {"kind": "forks", "name": "forks"}
        plate = self.store.query("select plate from vans where id = ?", [b["van_id"]])
        return {"kind": "van", "name": plate[0]["plate"] if plate else "?"}

    def battery_dict(self, b: dict[str, Any]) -> dict[str, Any]:
        charging = b["slot"] is not None and b["soc"] < 100.0
        return {
            "id": b["id"],
            "serial": b["serial"],
            "capacity_kwh": b["capacity_kwh"],
            "soc": round(b["soc"], 2),
            "charge_cycles": round(b["charge_cycles"], 3),
            "health": b["health"],
            "charging": charging,
            "eta_full_s": round(self.eta_to(b["soc"], b["capacity_kwh"], 100.0), 1) if charging else None,
            "location": self.location(b),
        }

    def vans(self, include_departed: bool = True, limit: int = 200) -> list[dict[str, Any]]:
        where = "" if include_departed else "where v.departed_at is null"
        rows = self.store.query(
            "select v.*, b.id as battery_id from vans v left join batteries b on b.van_id = v.id "
            f"{where} order by v.id desc limit ?",
            [limit],
        )
        return [
            {
                "plate": r["plate"],
                "bay": r["bay"],
                "battery_id": r["battery_id"],
                "arrived_at": r["arrived_at"],
                "departed_at": r["departed_at"],
                "arrived_robot_t": r["arrived_robot_t"],
                "departed_robot_t": r["departed_robot_t"],
            }
            for r in rows
        ]

    def counts(self) -> dict[str, int]:
        """What conservation is checked against: packs seeded plus packs that came in vans (one
        each) minus those that left in vans (``departed``), and the packs the station holds."""
        seeded = int(self.store.kv_get(SEEDED_KEY, "0") or 0)
        arrived = self.store.query("select count(*) as n from vans")[0]["n"]
        departed = self.store.query(
            "select count(*) as n from batteries b join vans v on v.id = b.van_id "
            "where v.departed_at is not null"
        )[0]["n"]
        held = len(self.in_station())
        total = self.store.query("select count(*) as n from batteries")[0]["n"]
        return {"seeded": seeded, "arrived": arrived, "departed": departed, "held": held, "total": total}

    def conserved(self) -> bool:
        c = self.counts()
        return (
            c["total"] == c["seeded"] + c["arrived"]
            and c["held"] == c["seeded"] + c["arrived"] - c["departed"]
        )

    # --- writes (each in the caller's transaction) -----------------------------------------------
    def move(
        self, db: Any, battery_id: str, to: str, name: str | None = None, van_id: int | None = None
    ) -> None:
        """Move a battery to ``to`` ("slot" with ``name``, "van" with ``van_id``, or "forks")."""
        slot = name if to == "slot" else None
        van = van_id if to == "van" else None
        forks = 1 if to == "forks" else None
        cur = db.execute(
            "update batteries set slot = ?, van_id = ?, on_forks = ? where id = ?",
            [slot, van, forks, battery_id],
        )
        if cur.rowcount != 1:
            raise StationNotFound(f"battery {battery_id!r} does not exist")

    def arrive(
        self, plate: str, bay: str, soc: float | None, who: str, role: str
    ) -> tuple[dict[str, Any], str]:
        """A van at ``bay`` with its pack: the van and its battery stored in one transaction."""
        plate = check_plate(plate)
        if bay not in self.bays():
            raise StationNotFound(f"bay {bay!r} does not exist; the station has {self.bays()}")
        if soc is None:
            soc = self._rng.uniform(self.figures.van_soc_min, self.figures.van_soc_max)
        if not 0.0 <= float(soc) <= 100.0:
            raise ValueError(f"soc must lie in 0..100 %, got {soc}")
        with self.store.tx() as db:
            busy = self.present_van(bay=bay)
            if busy is not None:
                raise StationConflict(f"bay {bay} is occupied by van {busy['plate']}")
            here = self.present_van(plate=plate)
            if here is not None:
                raise StationConflict(f"van {plate} is already at {here['bay']}")
            van_id = int(
                db.execute(
                    "insert into vans (plate, bay, arrived_at, arrived_robot_t) values (?, ?, ?, ?)",
                    [plate, bay, utcnow(), self.clock],
                ).lastrowid
            )
            bid = self._new_battery(db, float(soc), van_id=van_id)
            audit_in(
                db, who, role, "van_arrived", f"van/{plate}", {"bay": bay, "battery_id": bid, "soc": soc}
            )
        van = self.present_van(plate=plate)
        assert van is not None
        return van, bid

    def depart(self, plate: str, who: str, role: str) -> tuple[dict[str, Any], str | None]:
        """The van at a bay leaves with the battery it carries (if any)."""
        plate = check_plate(plate)
        van = self.present_van(plate=plate)
        if van is None:
            raise StationNotFound(f"no van {plate} is at the station")
        b = self.battery_of_van(van["id"])
        with self.store.tx() as db:
            db.execute(
                "update vans set departed_at = ?, departed_robot_t = ? where id = ?",
                [utcnow(), self.clock, van["id"]],
            )
            audit_in(
                db,
                who,
                role,
                "van_departed",
                f"van/{plate}",
                {"bay": van["bay"], "battery_id": b["id"] if b else None},
            )
        return van, (b["id"] if b else None)
