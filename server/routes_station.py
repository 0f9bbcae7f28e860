"""REST: the battery-exchange station (inventory, vans, swap jobs, a battery's charge history)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path

from server import station_service as svc
from server.deps import IdPath, LimitQuery, Operator, StationDep, Viewer
from server.models import ERROR_RESPONSES, SwapIn, VanIn

router = APIRouter(prefix="/api", responses=ERROR_RESPONSES, tags=["station"])
Text = Annotated[str, Path(min_length=1, max_length=64)]


@router.get("/inventory")
def inventory(*, station: StationDep, _: Viewer) -> dict:
    """Bays, slots, the forks, vans at the station and every battery held, with state of charge."""
    return svc.inventory(station)


@router.post("/vans", status_code=201)
def van_arrived(*, body: VanIn, station: StationDep, who: Operator) -> dict:
    """A van arrived at a bay with its pack (404 unknown bay, 409 bay occupied, 422 bad plate or soc)."""
    return svc.van_arrived(station, who, body.plate, body.bay, body.soc)


@router.get("/vans")
def vans(*, limit: LimitQuery = 100, station: StationDep, _: Viewer) -> list[dict]:
    """Vans seen, newest first (departed ones too)."""
    return station.inventory.vans(include_departed=True, limit=limit)


@router.post("/vans/{plate}/depart")
def van_departs(*, plate: Text, station: StationDep, who: Operator) -> dict:
    """The van leaves with the pack it carries (409 while its swap is not finished)."""
    return svc.van_departs(station, who, plate)


@router.post("/swaps", status_code=201)
def create_swap(*, body: SwapIn, station: StationDep, who: Operator) -> dict:
    """Exchange the pack of the van at a bay; the job queues behind the one running."""
    return svc.create_swap(station, who, body.bay, body.van)


@router.get("/swaps")
def swaps(
    *,
    status: str | None = None,
    van: str | None = None,
    battery: str | None = None,
    limit: LimitQuery = 100,
    station: StationDep,
    _: Viewer,
) -> list[dict]:
    return station.swaps.list(status, van, battery, limit)


@router.get("/swaps/{job_id}")
def swap(*, job_id: IdPath, station: StationDep, _: Viewer) -> dict:
    return station.swaps.get(job_id)


def _action(action: str, doc: str):
    def endpoint(*, job_id: IdPath, station: StationDep, who: Operator) -> dict:
        return svc.swap_action(station, who, job_id, action)

    endpoint.__name__ = f"{action}_swap"
    endpoint.__doc__ = doc
    return endpoint


for _name, _doc in (
    ("cancel", "Cancel a swap; during a carry the pack is set down in a free slot first."),
    ("resume", "Resume an interrupted swap from the start of the leg it was interrupted in."),
    ("abort", "End an interrupted swap in a safe state: a pack on the forks is set down in a free slot."),
):
    router.add_api_route(f"/swaps/{{job_id}}/{_name}", _action(_name, _doc), methods=["POST"])


@router.get("/batteries/{battery_id}/soc")
def battery_soc(*, battery_id: Text, station: StationDep, _: Viewer) -> dict:
    """The battery's state of charge over the station clock (robot time): [[robot_t, soc], ...]."""
    return station.inventory.soc_history(battery_id)
