"""REST: maps (list, upload, download, grid for drawing, edit, versions, restore, activate)."""

from __future__ import annotations

import base64
import binascii
import io

import numpy as np
from fastapi import APIRouter, HTTPException, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import Response
from PIL import Image

from server import map_service
from server.deps import Admin, StationDep, VersionPath, VersionQuery, Viewer
from server.models import ERROR_RESPONSES, ActivateIn, MapEditIn, MapUploadIn

router = APIRouter(prefix="/api/maps", tags=["maps"], responses=ERROR_RESPONSES)


class PNGResponse(Response):
    media_type = "image/png"


class ZipResponse(Response):
    media_type = "application/zip"


def _binary(media: str, what: str) -> dict:
    return {"description": what, "content": {media: {"schema": {"type": "string", "format": "binary"}}}}


_ZIP_BODY = {"requestBody": {"required": True, "content": _binary("application/zip", "")["content"]}}


def _bundle_json(row: dict, bundle) -> dict:
    g = bundle.grid
    return {
        "version": row["version"],
        "version_id": row["id"],
        "note": row.get("note", ""),
        "created_at": row.get("created_at"),
        "created_by": row.get("created_by"),
        "width": g.width,
        "height": g.height,
        "resolution": g.resolution,
        "origin": {"x": g.origin.x, "y": g.origin.y, "yaw": g.origin.yaw},
        "stations": {k: {"x": p.x, "y": p.y, "yaw": p.yaw} for k, p in bundle.stations.items()},
        "zones": [
            {
                "name": z.name,
                "kind": z.kind,
                "polygon": np.asarray(z.polygon).tolist(),
                "max_speed_mps": z.max_speed_mps,
            }
            for z in bundle.zones
        ],
        "meta": {
            "image": row["image_name"],
            "mode": bundle.meta.mode,
            "negate": bundle.meta.negate,
            "occupied_thresh": bundle.meta.occupied_thresh,
            "free_thresh": bundle.meta.free_thresh,
        },
    }


@router.get("")
def list_maps(*, station: StationDep, _: Viewer) -> list[dict]:
    return station.maps.list()


@router.post("", status_code=201)
def upload_map(*, body: MapUploadIn, station: StationDep, who: Admin) -> dict:
    """Upload ROS map files (YAML text, base64 image, optional stations side file); refused whole if invalid.
    An existing name gets a new version."""
    try:
        image = base64.b64decode(body.image_base64, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise HTTPException(422, f"image_base64 is not valid base64 ({exc})") from exc
    if not image:
        raise HTTPException(422, "image_base64 holds no image")
    info = station.maps.upload(body.name, body.yaml, image, body.stations, who.name)
    station.store.audit(who.name, who.role, "map_upload", f"map/{body.name}", info)
    return info


@router.post("/{name}/zip", status_code=201, openapi_extra=_ZIP_BODY)
async def upload_zip(*, name: str, request: Request, station: StationDep, who: Admin) -> dict:
    """Upload a zip (body: application/zip) of a map YAML, its image and optionally the stations file,
    as produced by the download endpoint."""
    body = await request.body()  # server.guard bounds it by map_max_upload_bytes while it arrives
    if not body:
        raise HTTPException(422, "the request body must be a zip file")
    info = await run_in_threadpool(station.maps.upload_zip, name, bytes(body), who.name)
    station.store.audit(who.name, who.role, "map_upload", f"map/{name}", info)
    return info


@router.get("/{name}")
def get_map(*, name: str, version: VersionQuery = None, station: StationDep, _: Viewer) -> dict:
    """The map's head (or given) version: geometry, stations, zones, and its version list."""
    row, bundle = station.maps.bundle(name, version)
    out = {
        "name": name,
        **_bundle_json(row, bundle),
        "versions": station.maps.versions(name),
        "active_version_id": station.maps.active_version_id(),
    }
    return out


@router.get("/{name}/versions")
def versions(*, name: str, station: StationDep, _: Viewer) -> list[dict]:
    return station.maps.versions(name)


@router.get("/{name}/grid")
def grid(*, name: str, version: VersionQuery = None, station: StationDep, _: Viewer) -> dict:
    """Cells for drawing and editing: ``data`` is base64 of int8 values (-1 unknown, 0..100), row-major,
    row 0 at the origin (lowest y)."""
    row, bundle = station.maps.bundle(name, version)
    out = _bundle_json(row, bundle)
    out["data"] = base64.b64encode(np.ascontiguousarray(bundle.grid.data, dtype=np.int8).tobytes()).decode()
    return out


@router.get("/{name}/image.png", response_class=PNGResponse, responses={200: _binary("image/png", "PNG")})
def image_png(*, name: str, version: VersionQuery = None, station: StationDep, _: Viewer) -> Response:
    """The map as a grey PNG (top row = highest y): white free, black occupied, grey unknown."""
    _, bundle = station.maps.bundle(name, version)
    d = bundle.grid.data
    img = np.where(d < 0, 205, 255 - (d.astype(np.int16) * 255 // 100)).astype(np.uint8)[::-1]
    buf = io.BytesIO()
    Image.fromarray(img, mode="L").save(buf, format="PNG")
    return Response(buf.getvalue(), media_type="image/png")


@router.get(
    "/{name}/download", response_class=ZipResponse, responses={200: _binary("application/zip", "map files")}
)
def download(*, name: str, version: VersionQuery = None, station: StationDep, _: Viewer) -> Response:
    """A zip of the ROS map files: ``<name>.yaml``, its image, ``<name>.stations.yaml``."""
    row = station.maps.version_row(name, version)
    data = station.maps.zip_bytes(name, version)
    return Response(
        data,
        media_type="application/zip",
        headers={"Content-Disposition": f'attachment; filename="{name}-v{row["version"]}.zip"'},
    )


@router.get(
    "/{name}/files/{filename}",
    response_class=Response,
    responses={
        200: {
            "description": "the file: YAML text or the image",
            "content": {
                "text/yaml": {"schema": {"type": "string"}},
                "application/octet-stream": {"schema": {"type": "string", "format": "binary"}},
            },
        }
    },
)
def file(
    *, name: str, filename: str, version: VersionQuery = None, station: StationDep, _: Viewer
) -> Response:
    """One of the map's files by name (the YAML, the image it names, or the stations side file)."""
    files = station.maps.files(name, version)
    if filename not in files:
        raise HTTPException(404, f"map {name!r} has no file {filename!r}; it has {sorted(files)}")
    media = "text/yaml" if filename.endswith(".yaml") else "application/octet-stream"
    return Response(files[filename], media_type=media)


@router.post("/{name}/edits", status_code=201)
def edit(*, name: str, body: MapEditIn, station: StationDep, who: Admin) -> dict:
    """Apply edits (cells/polygons set occupied|free|unknown, stations, keep-out and speed zones) to the
    newest version; the result is stored as a new version. Invalid edits change nothing."""
    ops = [op.model_dump() for op in body.ops]
    info = station.maps.edit(name, ops, who.name, body.note)
    station.store.audit(who.name, who.role, "map_edit", f"map/{name}", {"ops": len(ops), **info})
    return info


@router.post("/{name}/versions/{version}/restore", status_code=201)
def restore(*, name: str, version: VersionPath, station: StationDep, who: Admin) -> dict:
    """Make an older version the newest again (as a new version; nothing is lost)."""
    info = station.maps.restore(name, version, who.name)
    station.store.audit(who.name, who.role, "map_restore", f"map/{name}", info)
    return info


@router.post("/{name}/activate")
def activate(*, name: str, body: ActivateIn | None = None, station: StationDep, who: Admin) -> dict:
    """Give the robot this map version (default: newest) and, once the robot has accepted it, make it
    the active map and its stations the station list. A map the robot refuses gives 422 with the
    robot's reason (504 when it does not answer in time); the active map then stays as it was.
    409 while a mission is queued or running, or while mapping."""
    try:
        return map_service.activate(station, who, name, body.version if body else None)
    except map_service.ActivationRefused as exc:
        raise HTTPException(409, str(exc)) from exc
    except map_service.RobotRefusedMap as exc:
        raise HTTPException(422, str(exc)) from exc
    except map_service.RobotDidNotAnswer as exc:
        raise HTTPException(504, str(exc)) from exc
