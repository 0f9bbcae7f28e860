"""The battery-exchange station as the API shows it: the inventory view, and the station's rules
for vans and swap jobs shared by every front end (REST routes, the headless ``forklift sim station``).

The rules themselves live in ``server.inventory`` (what may be where) and ``server.swap_jobs`` (how a
swap runs); this module composes their answers into the documents of the API contract
(``GET /api/inventory``) and keeps the audit of every operator action in one place. Refusals are
domain exceptions, mapped by ``server.app``: ``StationNotFound`` 404, ``StationConflict`` 409,
``ValueError`` 422.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from server.auth import Principal
    from server.station import Station


def inventory(station: Station) -> dict[str, Any]:
    """Bays (with the van and its open job), slots (with their battery), the forks (the battery the
    inventory puts there and what the load sensor says), vans at the station, every battery held."""
    inv, swaps = station.inventory, station.swaps
    st = station.stations()
    s = station.supervisor.latest()
    forks = inv.on_forks()
    bays = []
    for name in inv.bays():
        van = inv.present_van(bay=name)
        bays.append(
            {
                "name": name,
                "dock": f"{name}_dock",
                "pose": st[name].as_dict() if name in st else None,
                "van": van["plate"] if van else None,
                "job_id": swaps.job_at_bay(name),
            }
        )
    slots = [
        {
            "name": r["name"],
            "entry": r["entry"],
            "kind": r["kind"],
            "battery_id": r["battery_id"],
            "pose": st[r["name"]].as_dict() if r["name"] in st else None,
        }
        for r in inv.slots()
    ]
    return {
        "robot_time": round(inv.clock, 3),
        "bays": bays,
        "slots": slots,
        "forks": {
            "battery_id": forks["id"] if forks else None,
            "load_detected": bool(getattr(s, "load_detected", False)) if s is not None else False,
        },
        "vans": [
            {k: v[k] for k in ("plate", "bay", "battery_id", "arrived_at", "departed_at")}
            for v in inv.vans(include_departed=False)
        ],
        "batteries": [inv.battery_dict(b) for b in inv.in_station()],
        "min_swap_soc": inv.figures.min_swap_soc,
        "conserved": inv.conserved(),
    }


def van_arrived(station: Station, who: Principal, plate: str, bay: str, soc: float | None) -> dict[str, Any]:
    return station.swaps.van_arrived(plate, bay, soc, who.name, who.role)


def van_departs(station: Station, who: Principal, plate: str) -> dict[str, Any]:
    return station.swaps.van_departs(plate, who.name, who.role)


def create_swap(station: Station, who: Principal, bay: str, van: str) -> dict[str, Any]:
    return station.swaps.create(bay, van, who.name, who.role)


def swap_action(station: Station, who: Principal, job_id: int, action: str) -> dict[str, Any]:
    """cancel | resume | abort of a swap job (each audited by the coordinator)."""
    return getattr(station.swaps, action)(job_id, who.name, who.role)
