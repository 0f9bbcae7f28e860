"""Maps in the database: ROS map files with their stations and zones, every change a new version.

A version is immutable: an upload, an edit or a restore appends version N+1 and moves the map's
head to it, so nothing is ever lost and "undo" is "restore version N-1". The YAML text and image
bytes of an upload are kept exactly as uploaded, so a download gives back the same files.
Validation is ``robot.mapfile``'s: an upload or edit that does not make a valid map is refused
whole (``MapFileError``) and nothing is stored. Activating a version writes its files under the
data directory and returns the YAML path the robot is told to load.

Uploads are hostile until proven otherwise: the YAML's ``image`` must be a plain file name (never
a path), the files written for the robot get names the server chooses, a zip is read in memory
(never extracted) with its inflated size counted while it streams, and images beyond the pixel
limit are refused from their header before a pixel is decoded (``MapTooLarge``).
"""

from __future__ import annotations

import collections
import contextlib
import copy
import io
import json
import os
import re
import stat
import struct
import tempfile
import threading
import zipfile
from dataclasses import replace
from pathlib import Path
from typing import Any
from zlib import error as zlib_error

import numpy as np

from robot.geometry import Pose2D
from robot.grid import FREE, OCCUPIED, UNKNOWN
from robot.mapfile import (
    DEFAULT_MAX_PIXELS,
    MAX_YAW_RAD,
    MapBundle,
    MapFileError,
    MapTooLarge,
    Zone,
    check_image_name,
    encode_map,
    load_map,
    load_map_bytes,
    map_yaml_text,
    parse_map_yaml,
    side_file_text,
)
from server.db import Store, utcnow

CELL_VALUES = {"occupied": OCCUPIED, "free": FREE, "unknown": UNKNOWN}
NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$")
ACTIVE_KEY = "active_map_version_id"
MAX_EDIT_CELLS = 2_000_000
DEFAULT_MAX_UPLOAD_BYTES = 32 * 1024 * 1024
BUNDLE_CACHE_SIZE = 8  # parsed versions kept in memory (each holds its grid: up to max_pixels bytes)
MAX_ZIP_DIRECTORY_BYTES = 64 * 1024  # a map zip lists 3 files; this bounds the entries zipfile parses
IMAGE_SUFFIXES = (".pgm", ".png", ".ppm", ".bmp", ".tif", ".tiff", ".gif", ".jpg", ".jpeg")


class MapNotFound(KeyError):
    def __str__(self) -> str:  # KeyError quotes its message otherwise
        return str(self.args[0])


def check_name(name: str) -> str:
    if not NAME_RE.match(name or ""):
        raise MapFileError(f"map name {name!r} is not allowed: use letters, digits, '_', '-', '.' (max 64)")
    return name


def _stations_json(stations: dict[str, Pose2D]) -> str:
    return json.dumps({k: {"x": p.x, "y": p.y, "yaw": p.yaw} for k, p in stations.items()})


def _zones_json(zones: list[Zone]) -> str:
    return json.dumps(
        [
            {
                "name": z.name,
                "kind": z.kind,
                "polygon": np.asarray(z.polygon).tolist(),
                "max_speed_mps": z.max_speed_mps,
            }
            for z in zones
        ]
    )


def _safe_image_name(name: str) -> bool:
    try:
        check_image_name(name)
    except MapFileError:
        return False
    return True


def _disk_image_name(name: str, image_name: str) -> str:
    """The name the server writes a version's image under: the map's name, the image's suffix."""
    suffix = Path(image_name).suffix.lower()
    return f"{name}{suffix if suffix in IMAGE_SUFFIXES else '.img'}"


def _zip_member_checked(info: zipfile.ZipInfo) -> None:
    """Refuse members that are links or whose names are paths out of the archive."""
    name = info.filename
    if "\0" in name or "\\" in name or name.startswith("/") or re.match(r"^[A-Za-z]:", name):
        raise MapFileError(f"zip member {name!r} has an absolute or unsafe name")
    if ".." in name.split("/"):
        raise MapFileError(f"zip member {name!r} points outside the archive ('..')")
    if stat.S_ISLNK(info.external_attr >> 16):
        raise MapFileError(f"zip member {name!r} is a symbolic link; a map zip holds plain files only")


def _zip_directory_size(data: bytes) -> int:
    """The central directory's size from the end record, found the way ``zipfile`` finds it."""
    sig, tail = b"PK\x05\x06", 22
    at = len(data) - tail if data[-tail:-tail + 4] == sig and data[-2:] == b"\0\0" else -1
    if at < 0:
        at = data.rfind(sig, max(0, len(data) - tail - 65535))
    if at < 0 or len(data) < at + tail:
        raise MapFileError("upload is not a zip file (no end of central directory)")
    entries, size = struct.unpack_from("<HI", data, at + 10)
    if entries == 0xFFFF or size == 0xFFFFFFFF:
        raise MapFileError("zip64 archives are not accepted for maps")
    return size


def _read_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, budget: int) -> bytes:
    """The member's bytes, inflated in chunks and stopped as soon as they exceed ``budget``."""
    if info.file_size > budget:
        raise MapTooLarge(f"zip member {info.filename!r} declares {info.file_size} bytes inflated, "
                          f"over the map upload limit (map_max_upload_bytes)")
    out = bytearray()
    with zf.open(info) as f:
        while chunk := f.read(min(1 << 20, budget - len(out) + 1)):
            out += chunk
            if len(out) > budget:
                raise MapTooLarge(f"zip member {info.filename!r} inflates beyond the map upload limit "
                                  f"(map_max_upload_bytes)")
    return bytes(out)


def _write_file(folder: Path, fname: str, data: bytes) -> None:
    """Write ``folder/fname`` through a temporary file and a rename: the rename replaces whatever
    is there (a symbolic link included) instead of writing through it, and readers see either
    the old or the new file, never half of one."""
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, folder / fname)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


class MapStore:
    def __init__(
        self,
        store: Store,
        files_dir: Path,
        max_pixels: int = DEFAULT_MAX_PIXELS,
        max_upload_bytes: int = DEFAULT_MAX_UPLOAD_BYTES,
    ) -> None:
        self.store = store
        self.files_dir = Path(files_dir)
        self.max_pixels = max_pixels
        self.max_upload_bytes = max_upload_bytes
        self._cache: collections.OrderedDict[int, MapBundle] = collections.OrderedDict()
        self._lock = threading.RLock()

    # --- reading -----------------------------------------------------------------------
    def list(self) -> list[dict[str, Any]]:
        active = self.active_version_id()
        rows = self.store.query(
            "select m.id, m.name, m.created_at, m.created_by, m.head_version_id, v.version as head_version, "
            "v.created_at as updated_at, v.created_by as updated_by from maps m "
            "join map_versions v on v.id = m.head_version_id order by m.name"
        )
        for r in rows:
            r["active_version_id"] = active if self._map_of_version(active) == r["id"] else None
            r["active"] = r["active_version_id"] is not None
        return rows

    def map_row(self, name: str) -> dict[str, Any]:
        rows = self.store.query("select * from maps where name = ?", [name])
        if not rows:
            raise MapNotFound(f"map {name!r} does not exist")
        return rows[0]

    def versions(self, name: str) -> list[dict[str, Any]]:
        m = self.map_row(name)
        return self.store.query(
            "select id, version, parent_version_id, note, created_at, created_by from map_versions "
            "where map_id = ? order by version",
            [m["id"]],
        )

    def version_row(self, name: str, version: int | None = None) -> dict[str, Any]:
        m = self.map_row(name)
        if version is None:
            rows = self.store.query("select * from map_versions where id = ?", [m["head_version_id"]])
        else:
            rows = self.store.query(
                "select * from map_versions where map_id = ? and version = ?", [m["id"], version]
            )
        if not rows:
            raise MapNotFound(f"map {name!r} has no version {version}")
        return rows[0]

    def bundle_of(self, version_id: int) -> MapBundle:
        """The parsed map of a version (cached: versions never change)."""
        with self._lock:
            if version_id in self._cache:
                self._cache.move_to_end(version_id)
                return self._cache[version_id]
        rows = self.store.query(
            "select v.*, m.name from map_versions v join maps m on m.id = v.map_id where v.id = ?",
            [version_id],
        )
        if not rows:
            raise MapNotFound(f"map version id {version_id} does not exist")
        r = rows[0]
        bundle = load_map_bytes(r["yaml_text"], r["image"], None, name=r["name"], max_pixels=self.max_pixels)
        bundle.stations = {
            k: Pose2D(v["x"], v["y"], v["yaw"]) for k, v in json.loads(r["stations_json"]).items()
        }
        bundle.zones = [
            Zone(
                kind=z["kind"],
                polygon=np.asarray(z["polygon"], dtype=float),
                name=z["name"],
                max_speed_mps=z["max_speed_mps"],
            )
            for z in json.loads(r["zones_json"])
        ]
        with self._lock:
            self._cache[version_id] = bundle
            while len(self._cache) > BUNDLE_CACHE_SIZE:
                self._cache.popitem(last=False)
        return bundle

    def bundle(self, name: str, version: int | None = None) -> tuple[dict[str, Any], MapBundle]:
        row = self.version_row(name, version)
        return row, self.bundle_of(row["id"])

    # --- writing -----------------------------------------------------------------------
    def _add_version(
        self,
        name: str,
        yaml_text: str,
        image_name: str,
        image: bytes,
        bundle: MapBundle,
        who: str,
        note: str,
        create: bool,
    ) -> dict[str, Any]:
        with self.store.tx() as db:
            rows = list(db.query("select * from maps where name = ?", [name]))
            if rows:
                m = rows[0]
                head = list(db.query("select version from map_versions where id = ?", [m["head_version_id"]]))
                number, parent = int(head[0]["version"]) + 1, m["head_version_id"]
                map_id = m["id"]
            elif create:
                map_id = int(
                    db["maps"]
                    .insert(
                        {"name": name, "head_version_id": None, "created_at": utcnow(), "created_by": who}
                    )
                    .last_pk
                )
                number, parent = 1, None
            else:
                raise MapNotFound(f"map {name!r} does not exist")
            vid = int(
                db["map_versions"]
                .insert(
                    {
                        "map_id": map_id,
                        "version": number,
                        "parent_version_id": parent,
                        "yaml_text": yaml_text,
                        "image_name": image_name,
                        "image": image,
                        "stations_json": _stations_json(bundle.stations),
                        "zones_json": _zones_json(bundle.zones),
                        "note": note,
                        "created_at": utcnow(),
                        "created_by": who,
                    }
                )
                .last_pk
            )
            db["maps"].update(map_id, {"head_version_id": vid})
        return {"map": name, "version": number, "version_id": vid}

    def upload(
        self,
        name: str,
        yaml_text: str | bytes,
        image: bytes,
        stations_text: str | bytes | None,
        who: str,
        note: str = "uploaded",
        image_file: str | None = None,
    ) -> dict[str, Any]:
        """Store uploaded ROS map files (validated whole first) as a new map or a new version.

        The YAML's ``image`` must be a plain file name (and, when the upload named the image file,
        ``image_file``, that very name); images beyond ``max_pixels`` or ``max_upload_bytes`` are
        refused with ``MapTooLarge``."""
        check_name(name)
        if isinstance(yaml_text, bytes):
            try:
                yaml_text = yaml_text.decode("utf-8")
            except UnicodeDecodeError as exc:
                raise MapFileError(f"map YAML: not UTF-8 text ({exc})") from exc
        meta, _, _ = parse_map_yaml(yaml_text)
        check_image_name(meta.image)
        if image_file is not None and image_file != meta.image:
            raise MapFileError(f"map YAML: 'image' {meta.image!r} does not name the uploaded image "
                               f"{image_file!r}")
        if len(image) > self.max_upload_bytes:
            raise MapTooLarge(f"map image of {len(image)} bytes exceeds the limit of "
                              f"{self.max_upload_bytes} bytes (map_max_upload_bytes)")
        bundle = load_map_bytes(yaml_text, image, stations_text, name=name, max_pixels=self.max_pixels)
        encode_map(bundle, f"{name}.pgm")  # must also be savable (stations inside, values in range)
        return self._add_version(name, yaml_text, meta.image, image, bundle, who, note, create=True)

    def upload_zip(self, name: str, data: bytes, who: str) -> dict[str, Any]:
        """A zip holding one ``*.yaml`` map file, its image and optionally ``*.stations.yaml``.

        Read in memory, never extracted: links and members named out of the archive refuse the
        whole zip, and the members used may inflate to ``max_upload_bytes`` in total, counted
        while they stream (a declared size is not trusted)."""
        if len(data) > self.max_upload_bytes:
            raise MapTooLarge(f"upload of {len(data)} bytes exceeds the limit of {self.max_upload_bytes} "
                              "bytes (map_max_upload_bytes)")
        if _zip_directory_size(data) > MAX_ZIP_DIRECTORY_BYTES:
            raise MapFileError(f"the zip lists more files than a map has (central directory over "
                               f"{MAX_ZIP_DIRECTORY_BYTES} bytes)")
        try:
            zf = zipfile.ZipFile(io.BytesIO(data))
        except (zipfile.BadZipFile, zipfile.LargeZipFile, ValueError, struct.error) as exc:
            raise MapFileError(f"upload is not a zip file ({exc})") from exc
        with zf:
            infos = [i for i in zf.infolist() if not i.is_dir()]
            for info in zf.infolist():
                _zip_member_checked(info)
            by_name = {i.filename: i for i in infos}
            sides = [n for n in by_name if n.endswith(".stations.yaml")]
            yamls = [n for n in by_name if n.endswith((".yaml", ".yml")) and n not in sides]
            if len(yamls) != 1:
                raise MapFileError(f"the zip must hold exactly one map YAML file, found {yamls}")
            if len(sides) > 1:
                raise MapFileError(f"the zip must hold at most one stations file, found {sides}")
            budget = self.max_upload_bytes
            try:
                yaml_text = _read_member(zf, by_name[yamls[0]], budget)
                budget -= len(yaml_text)
                try:
                    meta, _, _ = parse_map_yaml(yaml_text.decode("utf-8"), where=yamls[0])
                except UnicodeDecodeError as exc:
                    raise MapFileError(f"{yamls[0]}: not UTF-8 text ({exc})") from exc
                check_image_name(meta.image, where=yamls[0])
                folder = yamls[0].rpartition("/")[0]
                image_path = f"{folder}/{meta.image}" if folder else meta.image
                if image_path not in by_name:
                    raise MapFileError(f"the zip has no image {meta.image!r} named by {yamls[0]}")
                side = _read_member(zf, by_name[sides[0]], budget) if sides else None
                budget -= len(side or b"")
                image = _read_member(zf, by_name[image_path], budget)
            except (zipfile.BadZipFile, zlib_error, EOFError, NotImplementedError) as exc:
                raise MapFileError(f"the zip cannot be read ({exc})") from exc
        return self.upload(name, yaml_text, image, side, who, image_file=meta.image)

    def import_file(self, name: str, yaml_path: Path, who: str, note: str = "imported") -> dict[str, Any]:
        """Import a map from disk (the default map at first start, a map made by live mapping).

        A file on disk may name its image by a path (ROS allows it); the stored copy names it by
        its file name alone."""
        yaml_path = Path(yaml_path)
        bundle = load_map(yaml_path, max_pixels=self.max_pixels)
        side = side_file_text(bundle)
        img_path = Path(bundle.meta.image)
        image = (img_path if img_path.is_absolute() else yaml_path.parent / img_path).read_bytes()
        yaml_text = yaml_path.read_text(encoding="utf-8")
        if img_path.name != bundle.meta.image:
            meta = replace(bundle.meta, image=img_path.name)
            yaml_text = map_yaml_text(meta, bundle.grid.resolution, bundle.grid.origin)
        return self.upload(name, yaml_text, image, side, who, note=note)

    def edit(self, name: str, ops: list[dict[str, Any]], who: str, note: str = "") -> dict[str, Any]:
        """Apply edit operations to the head version; the result is stored as a new version."""
        row, head = self.bundle(name)
        bundle = MapBundle(
            grid=head.grid.copy(),
            stations=dict(head.stations),
            zones=list(head.zones),
            meta=copy.copy(head.meta),
            name=name,
        )
        for i, op in enumerate(ops):
            try:
                apply_edit(bundle, op)
            except MapFileError as exc:
                raise MapFileError(f"edit {i} ({op.get('op')}): {exc}") from exc
        image_name = (
            row["image_name"]
            if row["image_name"].lower().endswith((".pgm", ".png")) and _safe_image_name(row["image_name"])
            else f"{name}.pgm"
        )
        yaml_text, image, _ = encode_map(bundle, image_name)
        return self._add_version(
            name, yaml_text, image_name, image, bundle, who, note or f"{len(ops)} edit(s)", create=False
        )

    def restore(self, name: str, version: int, who: str) -> dict[str, Any]:
        """A new head version with the contents of ``version``."""
        row = self.version_row(name, version)
        bundle = self.bundle_of(row["id"])
        return self._add_version(
            name,
            row["yaml_text"],
            row["image_name"],
            row["image"],
            bundle,
            who,
            f"restored version {version}",
            create=False,
        )

    # --- files and activation -------------------------------------------------------------
    def files(self, name: str, version: int | None = None) -> dict[str, bytes]:
        """The version's files by name: ``<name>.yaml``, its image, ``<name>.stations.yaml``.

        The YAML and image are the uploaded ones; a version stored before image names were
        checked, whose name is a path, is given under the server's own name with a YAML naming it.
        """
        row, bundle = self.bundle(name, version)
        image_name, yaml_text = row["image_name"], row["yaml_text"]
        if not _safe_image_name(image_name):
            image_name = _disk_image_name(name, image_name)
            yaml_text = self._yaml_naming(bundle, image_name)
        return {
            f"{name}.yaml": yaml_text.encode(),
            image_name: row["image"],
            f"{name}.stations.yaml": side_file_text(bundle).encode(),
        }

    @staticmethod
    def _yaml_naming(bundle: MapBundle, image_name: str) -> str:
        meta = replace(bundle.meta, image=image_name)
        return map_yaml_text(meta, bundle.grid.resolution, bundle.grid.origin)

    def zip_bytes(self, name: str, version: int | None = None) -> bytes:
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
            for fname, data in self.files(name, version).items():
                zf.writestr(fname, data)
        return buf.getvalue()

    def write_files(self, name: str, version: int | None = None) -> Path:
        """Write the version's files into ``files_dir/<name>-v<N>/`` and return the YAML path.

        Every name written is the server's (``<name>.yaml``, ``<name>.<suffix>``,
        ``<name>.stations.yaml``), never one from the upload; the YAML is written anew to name
        that image. A link in place of the folder or a file is replaced, never written through.
        """
        row, bundle = self.bundle(name, version)
        check_name(name)
        base = self.files_dir
        base.mkdir(parents=True, exist_ok=True)
        folder = base / f"{name}-v{row['version']}"
        if folder.is_symlink() or (folder.exists() and not folder.is_dir()):
            folder.unlink()
        folder.mkdir(exist_ok=True)
        if folder.resolve().parent != base.resolve():
            raise MapFileError(f"map folder {folder} does not lie in {base}")
        image_name = _disk_image_name(name, row["image_name"])
        _write_file(folder, image_name, row["image"])
        _write_file(folder, f"{name}.stations.yaml", side_file_text(bundle).encode())
        _write_file(folder, f"{name}.yaml", self._yaml_naming(bundle, image_name).encode())
        return folder / f"{name}.yaml"

    def set_active(self, version_id: int) -> None:
        self.store.kv_set(ACTIVE_KEY, str(version_id))

    def active_version_id(self) -> int | None:
        v = self.store.kv_get(ACTIVE_KEY)
        return int(v) if v else None

    def active(self) -> tuple[dict[str, Any], MapBundle] | None:
        vid = self.active_version_id()
        if vid is None:
            return None
        rows = self.store.query(
            "select v.id, v.version, v.map_id, m.name from map_versions v "
            "join maps m on m.id = v.map_id where v.id = ?",
            [vid],
        )
        return (rows[0], self.bundle_of(vid)) if rows else None

    def _map_of_version(self, version_id: int | None) -> int | None:
        if version_id is None:
            return None
        rows = self.store.query("select map_id from map_versions where id = ?", [version_id])
        return rows[0]["map_id"] if rows else None


def apply_edit(bundle: MapBundle, op: dict[str, Any]) -> None:
    """One edit operation on ``bundle`` in place; ``MapFileError`` names what is wrong."""
    kind = op.get("op")
    grid = bundle.grid
    if kind in ("cells", "polygon"):
        value = CELL_VALUES.get(op.get("value", ""))
        if value is None:
            raise MapFileError(f"value must be one of {sorted(CELL_VALUES)}, got {op.get('value')!r}")
        if kind == "cells":
            cells = np.asarray(op.get("cells", []), dtype=np.int64).reshape(-1, 2)
            if len(cells) > MAX_EDIT_CELLS:
                raise MapFileError(f"too many cells in one edit ({len(cells)} > {MAX_EDIT_CELLS})")
            cols, rows = cells[:, 0], cells[:, 1]
            bad = ~grid.in_bounds(cols, rows)
            if np.any(bad):
                c, r = cells[np.argmax(bad)]
                raise MapFileError(
                    f"cell (col {c}, row {r}) is outside the {grid.width} x {grid.height} grid"
                )
            grid.data[rows, cols] = value
        else:
            poly = np.asarray(op.get("polygon", []), dtype=float)
            if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3 or not np.all(np.isfinite(poly)):
                raise MapFileError("polygon must be at least 3 finite [x, y] points")
            grid.fill_polygon(poly, value)
    elif kind == "set_station":
        name = str(op.get("name", "")).strip()
        if not name:
            raise MapFileError("a station needs a name")
        p = op.get("pose") or {}
        pose = Pose2D(float(p["x"]), float(p["y"]), float(p.get("yaw", 0.0)))
        if not abs(pose.yaw) <= MAX_YAW_RAD:
            raise MapFileError(f"station {name!r}: 'yaw' must lie within +-2 pi rad, got {pose.yaw}")
        col, row = grid.world_to_cell(pose.x, pose.y)
        if not grid.in_bounds(col, row):
            raise MapFileError(f"station {name!r} at ({pose.x:.2f}, {pose.y:.2f}) lies outside the map")
        bundle.stations[name] = pose
    elif kind == "remove_station":
        name = str(op.get("name", ""))
        if name not in bundle.stations:
            raise MapFileError(f"there is no station {name!r}")
        if name == "start":
            raise MapFileError("the 'start' station cannot be removed (move it instead)")
        del bundle.stations[name]
    elif kind == "set_zone":
        z = op.get("zone") or {}
        zone = Zone(
            kind=z.get("kind", ""),
            polygon=np.asarray(z.get("polygon", []), dtype=float),
            name=str(z.get("name", "")),
            max_speed_mps=z.get("max_speed_mps"),
        )
        if not zone.name:
            raise MapFileError("a zone needs a name")
        bundle.zones = [q for q in bundle.zones if q.name != zone.name] + [zone]
    elif kind == "remove_zone":
        name = str(op.get("name", ""))
        if not any(z.name == name for z in bundle.zones):
            raise MapFileError(f"there is no zone {name!r}")
        bundle.zones = [z for z in bundle.zones if z.name != name]
    else:
        raise MapFileError(f"unknown edit op {kind!r}")
