"""Map files in the ROS map_server format, plus this project's station/zone side file.

Why this module exists: maps made by ROS tools (gmapping, slam_toolbox, map_saver) must load
here unchanged, and maps saved here must open in ROS tools unchanged. A map is a YAML file::

    image: institute_floor.pgm      # relative to the YAML file (or absolute)
    resolution: 0.05                # metres per pixel
    origin: [-1.0, -2.0, 0.0]       # pose of the lower-left pixel's outer corner: x, y, yaw
    negate: 0
    occupied_thresh: 0.65
    free_thresh: 0.196
    mode: trinary                   # optional: trinary (default) | scale | raw

Decoding follows ROS 1 ``map_server`` (image_loader.cpp) exactly: the pixel value is the mean of
the colour channels (alpha excluded); with ``negate`` it is inverted; ``p = (255 - value) / 255``;
``p > occupied_thresh`` is occupied (100), ``p < free_thresh`` is free (0), anything between is
unknown (-1) in trinary mode, or ``int(1 + 98 * ratio)`` in scale mode (unknown where a pixel is
fully transparent); raw mode stores the value itself (255 meaning -1). The image's top row is the
map's highest y, so rows are flipped into ``robot.grid``'s row-0-at-origin convention.

Named poses (stations) and zones (keep-out, speed limits) are not part of the ROS format; they
live in a side file ``<map>.stations.yaml`` beside the map YAML so the ROS YAML stays ROS-clean::

    name: service_station
    stations:
      start: {x: 1.0, y: 2.0, yaw: 0.0}
    zones:
      - {name: wash, kind: keepout, polygon: [[0, 0], [1, 0], [1, 1]]}
      - {name: bays, kind: speed, max_speed_mps: 0.3, polygon: [[2, 0], [4, 0], [4, 2], [2, 2]]}

Every map has a ``start`` station. A ROS map without a side file gets ``start`` at the free cell
nearest the map frame's origin (where a SLAM run began; the thesis recorded the Vicon room's map
from its origin), so an imported map is usable at once. Any malformed or inconsistent input is
refused whole with a ``MapFileError`` naming the problem.

Limits (a map comes from uploads too, and a hostile file must not take the host down): the image
header is read first and an image with more than ``max_pixels`` pixels is refused before a pixel
is decoded (``MapTooLarge``); only plain raster formats are read (no format that runs helper
programs); resolution, origin and yaw must be numbers a floor plan can have.
"""

from __future__ import annotations

import io
import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import yaml
from PIL import Image, UnidentifiedImageError

from robot.geometry import Pose2D
from robot.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid

MODES = ("trinary", "scale", "raw")
IMAGE_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_. -]*$")
ZONE_KINDS = ("keepout", "speed")
REQUIRED_KEYS = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh")
SIDE_SUFFIX = ".stations.yaml"
# Pixel values map_saver writes for trinary maps.
PIXEL_FREE, PIXEL_UNKNOWN, PIXEL_OCCUPIED = 254, 205, 0
# map_saver writes cells 0..25 as free and 65..100 as occupied in trinary maps.
SAVER_FREE, SAVER_OCCUPIED = 25, 65
# Sane physical ranges: a 1e-9 m or 1e300 m cell, or an origin at 1e308 m, is an error, not a map.
MIN_RESOLUTION_M, MAX_RESOLUTION_M = 0.005, 1.0
MAX_ORIGIN_M = 1e5
MAX_YAW_RAD = 2 * math.pi + 1e-6
MAX_COORD_M = 1e6  # zone vertices (a zone may reach beyond the map, not to infinity)
DEFAULT_MAX_PIXELS = 16_000_000  # 200 m x 200 m at 5 cm; decoding one costs about 3 bytes a pixel
# Raster formats Pillow may read a map image as (by content, whatever the file is called).
DEFAULT_START_BLOCK_CELLS = 1 << 18  # default_start scans the grid in blocks of about this many cells
IMAGE_FORMATS = ("PPM", "PNG", "BMP", "TIFF", "GIF", "JPEG")


class MapFileError(ValueError):
    """A map file (YAML, image or side file) that cannot be loaded or saved; the message says why."""


class MapTooLarge(MapFileError):
    """A map beyond a size limit (pixels, bytes); the message names the limit."""


def check_image_name(name: object, where: str = "map YAML") -> str:
    """The YAML's ``image`` as given in an upload: a plain file name, never a path.

    Uploaded files are stored and written under names the server chooses; a name with a
    separator, ``..``, an absolute path, a NUL or control characters is refused outright so
    that no stored name can ever point anywhere (not even inside a downloaded zip).
    """
    if not isinstance(name, str) or not name.strip():
        raise MapFileError(f"{where}: 'image' must be a non-empty file name, got {name!r}")
    if any(ord(c) < 32 or ord(c) == 127 for c in name):
        raise MapFileError(f"{where}: 'image' {name!r} contains a NUL or control character")
    if name.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", name):
        raise MapFileError(f"{where}: 'image' {name!r} is an absolute path; give the file name only")
    if "/" in name or "\\" in name:
        raise MapFileError(f"{where}: 'image' {name!r} contains a path separator; give the file name only")
    if name in (".", "..") or name.startswith("."):
        raise MapFileError(f"{where}: 'image' {name!r} is not a file name (no '..' or hidden names)")
    if len(name) > 128 or not IMAGE_NAME_RE.match(name):
        raise MapFileError(f"{where}: 'image' {name!r} is not allowed: use letters, digits, ' ', '_', "
                           "'-', '.' (max 128)")
    return name


@dataclass(frozen=True)
class Zone:
    """A polygon in the map frame: ``keepout`` (never enter) or ``speed`` (limit to max_speed_mps)."""

    kind: str
    polygon: np.ndarray  # (N, 2) map frame
    name: str = ""
    max_speed_mps: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in ZONE_KINDS:
            raise MapFileError(f"zone {self.name!r}: kind must be one of {ZONE_KINDS}, got {self.kind!r}")
        poly = np.asarray(self.polygon, dtype=float)
        if poly.ndim != 2 or poly.shape[1] != 2 or poly.shape[0] < 3:
            raise MapFileError(f"zone {self.name!r}: polygon must be a list of at least 3 [x, y] points")
        if not np.all(np.isfinite(poly)):
            raise MapFileError(f"zone {self.name!r}: polygon has non-finite coordinates")
        if np.any(np.abs(poly) > MAX_COORD_M):
            raise MapFileError(f"zone {self.name!r}: polygon coordinates must lie within +-{MAX_COORD_M:g} m")
        object.__setattr__(self, "polygon", poly)
        if self.kind == "speed":
            v = self.max_speed_mps
            if v is None or not (math.isfinite(v) and v > 0):
                raise MapFileError(f"zone {self.name!r}: a speed zone needs a positive max_speed_mps")
        elif self.max_speed_mps is not None:
            raise MapFileError(f"zone {self.name!r}: max_speed_mps only applies to speed zones")


@dataclass(frozen=True)
class MapMeta:
    """How the map image is to be read (and was read): the ROS YAML fields besides geometry."""

    image: str = "map.pgm"
    mode: str = "trinary"
    negate: bool = False
    occupied_thresh: float = 0.65
    free_thresh: float = 0.196
    stations_from_file: bool = True  # False: ``start`` was placed by default (no side file)


@dataclass
class MapBundle:
    """A loaded map: grid, named poses, zones, how it was encoded, and its name."""

    grid: OccupancyGrid
    stations: dict[str, Pose2D] = field(default_factory=dict)
    zones: list[Zone] = field(default_factory=list)
    meta: MapMeta = field(default_factory=MapMeta)
    name: str = "map"

    def station(self, name: str) -> Pose2D:
        try:
            return self.stations[name]
        except KeyError:
            known = sorted(self.stations)
            raise KeyError(f"map {self.name!r} has no station {name!r}; it has {known}") from None

    def zones_of(self, kind: str) -> list[Zone]:
        return [z for z in self.zones if z.kind == kind]


# --- parsing helpers ------------------------------------------------------------------------
def _number(doc: dict, key: str, where: str) -> float:
    v = doc[key]
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise MapFileError(f"{where}: {key!r} must be a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise MapFileError(f"{where}: {key!r} must be finite, got {v!r}")
    return v


def _parse_yaml(text: str, where: str) -> dict:
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise MapFileError(f"{where}: not valid YAML ({exc})") from exc
    if not isinstance(doc, dict):
        raise MapFileError(f"{where}: expected a YAML mapping of keys, got {type(doc).__name__}")
    return doc


def parse_map_yaml(text: str, where: str = "map YAML") -> tuple[MapMeta, float, Pose2D]:
    """Validate a map_server YAML text; returns (meta, resolution, origin)."""
    doc = _parse_yaml(text, where)
    missing = [k for k in REQUIRED_KEYS if k not in doc]
    if missing:
        raise MapFileError(f"{where}: missing key(s) {', '.join(missing)}")
    image = doc["image"]
    if not isinstance(image, str) or not image.strip():
        raise MapFileError(f"{where}: 'image' must be a non-empty file name, got {image!r}")
    resolution = _number(doc, "resolution", where)
    if resolution <= 0:
        raise MapFileError(f"{where}: 'resolution' must be positive, got {resolution}")
    if not MIN_RESOLUTION_M <= resolution <= MAX_RESOLUTION_M:
        raise MapFileError(f"{where}: 'resolution' must lie in [{MIN_RESOLUTION_M}, {MAX_RESOLUTION_M}] "
                           f"m per pixel, got {resolution}")
    origin = doc["origin"]
    if not isinstance(origin, list | tuple) or len(origin) != 3:
        raise MapFileError(f"{where}: 'origin' must be a list [x, y, yaw] of 3 numbers, got {origin!r}")
    ox, oy, oyaw = (_number({"origin": o}, "origin", where) for o in origin)
    if max(abs(ox), abs(oy)) > MAX_ORIGIN_M:
        raise MapFileError(f"{where}: 'origin' x and y must lie within +-{MAX_ORIGIN_M:g} m, got "
                           f"[{ox}, {oy}]")
    if abs(oyaw) > MAX_YAW_RAD:
        raise MapFileError(f"{where}: 'origin' yaw must lie within +-2 pi rad, got {oyaw}")
    negate = doc["negate"]
    if isinstance(negate, bool):
        negate = int(negate)
    if negate not in (0, 1) or isinstance(negate, float):
        raise MapFileError(f"{where}: 'negate' must be 0 or 1, got {doc['negate']!r}")
    occ = _number(doc, "occupied_thresh", where)
    free = _number(doc, "free_thresh", where)
    for key, v in (("occupied_thresh", occ), ("free_thresh", free)):
        if not 0.0 <= v <= 1.0:
            raise MapFileError(f"{where}: {key!r} must lie in [0, 1], got {v}")
    if not free < occ:
        raise MapFileError(f"{where}: thresholds out of order: free_thresh {free} must be below "
                           f"occupied_thresh {occ}")
    mode = doc.get("mode", "trinary")
    if mode not in MODES:
        raise MapFileError(f"{where}: 'mode' must be one of {MODES}, got {mode!r}")
    meta = MapMeta(image=image, mode=mode, negate=bool(negate), occupied_thresh=occ, free_thresh=free)
    return meta, resolution, Pose2D(ox, oy, oyaw)


def image_size(image_bytes: bytes, where: str = "map image") -> tuple[int, int]:
    """(width, height) from the image header alone (nothing is decoded)."""
    try:
        with Image.open(io.BytesIO(image_bytes), formats=IMAGE_FORMATS) as im:
            return im.size
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise MapFileError(f"{where}: cannot read image ({exc})") from exc


def _check_pixels(width: int, height: int, max_pixels: int | None, where: str) -> None:
    if max_pixels is not None and width * height > max_pixels:
        raise MapTooLarge(f"{where}: image of {width} x {height} = {width * height} pixels exceeds the "
                          f"limit of {max_pixels} pixels")


def _averages(meta: MapMeta, channels: int) -> np.ndarray:
    """map_server's pixel value (channel mean, inverted with negate) for every channel sum."""
    avg = np.arange(255 * channels + 1, dtype=np.float64) / channels
    return 255.0 - avg if meta.negate else avg


def _value_table(meta: MapMeta, channels: int, transparent: bool) -> tuple[np.ndarray, np.ndarray]:
    """Cell value for every possible channel sum (0 .. 255 * channels) of a pixel, and which sums
    are invalid (raw mode only). The same arithmetic as map_server, on the sums instead of the
    pixels: a map costs a lookup per pixel, not a float64 array per step."""
    avg = _averages(meta, channels)
    bad = np.zeros(avg.shape, dtype=bool)
    if meta.mode == "raw":
        raw = np.trunc(avg).astype(np.int64)
        bad = (raw > OCCUPIED) & (raw != 255)
        return np.where(raw == 255, UNKNOWN, np.clip(raw, UNKNOWN, OCCUPIED)).astype(np.int8), bad
    occ = (255.0 - avg) / 255.0
    data = np.full(avg.shape, UNKNOWN, dtype=np.int8)
    if meta.mode == "scale" and not transparent:
        ratio = (occ - meta.free_thresh) / (meta.occupied_thresh - meta.free_thresh)
        data = np.clip(np.trunc(1.0 + 98.0 * ratio), 1, 99).astype(np.int8)
    data[occ > meta.occupied_thresh] = OCCUPIED
    data[occ < meta.free_thresh] = FREE
    return data, bad


def decode_image(image_bytes: bytes, meta: MapMeta, where: str = "map image",
                 max_pixels: int | None = DEFAULT_MAX_PIXELS) -> np.ndarray:
    """Image bytes (PGM P5/P2, PNG, other plain rasters at 8 bits) to int8 data, row 0 at the bottom.

    The header's size is checked against ``max_pixels`` (None: Pillow's own bomb limit) before
    any pixel is decoded.
    """
    if not image_bytes:
        raise MapFileError(f"{where}: image is empty")
    try:
        with Image.open(io.BytesIO(image_bytes), formats=IMAGE_FORMATS) as im:
            _check_pixels(im.size[0], im.size[1], max_pixels, where)
            im.load()
            if im.mode == "P":
                im = im.convert("RGBA" if "transparency" in im.info else "RGB")
            elif im.mode == "1":
                im = im.convert("L")
            if im.mode not in ("L", "LA", "RGB", "RGBA"):
                raise MapFileError(f"{where}: unsupported image mode {im.mode!r} (need 8-bit grey or colour)")
            px = np.asarray(im)
            mode = im.mode
    except MapFileError:
        raise
    except Image.DecompressionBombError as exc:  # Pillow's own guard, at open for the largest headers
        limit = f"exceeds the limit of {max_pixels} pixels: " if max_pixels is not None else ""
        raise MapTooLarge(f"{where}: image {limit}{exc}") from exc
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise MapFileError(f"{where}: cannot read image ({exc})") from exc
    if px.ndim == 2:
        px = px[:, :, None]
    if px.shape[0] == 0 or px.shape[1] == 0:
        raise MapFileError(f"{where}: image has no pixels")
    has_alpha = mode in ("LA", "RGBA")
    channels = px.shape[2] - int(has_alpha)
    total = px[:, :, 0].astype(np.uint16)
    for k in range(1, channels):
        total += px[:, :, k]
    table, bad = _value_table(meta, channels, transparent=False)
    if np.any(bad):
        hit = bad[total]
        if np.any(hit):
            first = int(np.trunc(_averages(meta, channels)[total[hit][0]]))
            raise MapFileError(f"{where}: raw mode needs values 0..100 or 255 (unknown); found {first}")
    data = table[total]
    if meta.mode == "scale" and has_alpha:  # fully transparent pixels in the middle band are unknown
        clear = px[:, :, -1] == 0
        if np.any(clear):
            data[clear] = _value_table(meta, channels, transparent=True)[0][total[clear]]
    return np.ascontiguousarray(data[::-1])


def _pose_from(doc: object, where: str) -> Pose2D:
    if isinstance(doc, list | tuple) and len(doc) == 3:
        doc = {"x": doc[0], "y": doc[1], "yaw": doc[2]}
    if not isinstance(doc, dict) or not {"x", "y"} <= set(doc):
        raise MapFileError(f"{where}: a pose must be {{x, y, yaw}} or [x, y, yaw], got {doc!r}")
    extra = set(doc) - {"x", "y", "yaw"}
    if extra:
        raise MapFileError(f"{where}: unknown pose key(s) {sorted(extra)}")
    vals = {k: _number(doc, k, where) for k in ("x", "y")}
    yaw = _number(doc, "yaw", where) if "yaw" in doc else 0.0
    if abs(yaw) > MAX_YAW_RAD:
        raise MapFileError(f"{where}: 'yaw' must lie within +-2 pi rad, got {yaw}")
    return Pose2D(vals["x"], vals["y"], yaw)


def parse_side_file(text: str, where: str = "stations file") -> tuple[str | None, dict[str, Pose2D],
                                                                     list[Zone]]:
    """Validate a ``<map>.stations.yaml`` text; returns (name or None, stations, zones)."""
    doc = _parse_yaml(text, where)
    unknown = set(doc) - {"name", "stations", "zones"}
    if unknown:
        raise MapFileError(f"{where}: unknown key(s) {sorted(unknown)}")
    name = doc.get("name")
    if name is not None and (not isinstance(name, str) or not name):
        raise MapFileError(f"{where}: 'name' must be a non-empty string, got {name!r}")
    st = doc.get("stations")
    if not isinstance(st, dict) or not st:
        raise MapFileError(f"{where}: 'stations' must be a mapping of name -> pose")
    stations: dict[str, Pose2D] = {}
    for key, pose in st.items():
        if not isinstance(key, str) or not key:
            raise MapFileError(f"{where}: station names must be non-empty strings, got {key!r}")
        stations[key] = _pose_from(pose, f"{where}: station {key!r}")
    if "start" not in stations:
        raise MapFileError(f"{where}: every map needs a 'start' station")
    zones_doc = doc.get("zones") or []
    if not isinstance(zones_doc, list):
        raise MapFileError(f"{where}: 'zones' must be a list")
    zones: list[Zone] = []
    for i, z in enumerate(zones_doc):
        if not isinstance(z, dict):
            raise MapFileError(f"{where}: zone {i} must be a mapping")
        extra = set(z) - {"name", "kind", "polygon", "max_speed_mps"}
        if extra:
            raise MapFileError(f"{where}: zone {i}: unknown key(s) {sorted(extra)}")
        if "kind" not in z or "polygon" not in z:
            raise MapFileError(f"{where}: zone {i} needs 'kind' and 'polygon'")
        msp = z.get("max_speed_mps")
        if msp is not None:
            msp = _number(z, "max_speed_mps", f"{where}: zone {i}")
        try:
            poly = np.asarray(z["polygon"], dtype=float)
        except (TypeError, ValueError) as exc:
            raise MapFileError(f"{where}: zone {i}: polygon must be [[x, y], ...] numbers") from exc
        zname = str(z.get("name", f"zone_{i}"))
        zones.append(Zone(kind=z["kind"], polygon=poly, name=zname, max_speed_mps=msp))
    return name, stations, zones


def default_start(grid: OccupancyGrid) -> Pose2D:
    """The free cell centre nearest the map frame's origin (yaw 0); the grid's centre if none is free."""
    best: tuple[float, float, float] | None = None  # (squared distance, x, y)
    step = max(1, DEFAULT_START_BLOCK_CELLS // max(grid.width, 1))  # rows per block: bounded memory
    for r0 in range(0, grid.height, step):
        rows, cols = np.nonzero(grid.data[r0:r0 + step] == FREE)
        if rows.size == 0:
            continue
        wx, wy = grid.cell_to_world(cols, rows + r0)
        d2 = wx * wx + wy * wy
        i = int(np.argmin(d2))
        if best is None or d2[i] < best[0]:  # strict: the first such cell in row order, as argmin
            best = (float(d2[i]), float(wx[i]), float(wy[i]))
    if best is None:
        x, y = grid.cell_to_world(grid.width / 2 - 0.5, grid.height / 2 - 0.5)
        return Pose2D(float(x), float(y), 0.0)
    return Pose2D(best[1], best[2], 0.0)


def _check_inside(grid: OccupancyGrid, stations: dict[str, Pose2D], zones: list[Zone], where: str) -> None:
    for key, p in stations.items():
        col, row = grid.world_to_cell(p.x, p.y)
        if not grid.in_bounds(col, row):
            raise MapFileError(f"{where}: station {key!r} at ({p.x:.3f}, {p.y:.3f}) lies outside the map")
    for z in zones:
        col, row = grid.world_to_cell(z.polygon[:, 0], z.polygon[:, 1])
        if not np.any(grid.in_bounds(col, row)):
            raise MapFileError(f"{where}: zone {z.name!r} lies entirely outside the map")


# --- public API -------------------------------------------------------------------------------
def load_map_bytes(yaml_text: str | bytes, image_bytes: bytes, stations_text: str | bytes | None = None,
                   name: str | None = None, default_name: str | None = None,
                   max_pixels: int | None = DEFAULT_MAX_PIXELS) -> MapBundle:
    """Load a map from its file contents (e.g. an upload): YAML text, image bytes, optional side file.

    The bundle's name is ``name`` if given, else the side file's ``name``, else ``default_name``,
    else the image file's stem. An image of more than ``max_pixels`` pixels raises ``MapTooLarge``.
    """
    if isinstance(yaml_text, bytes):
        yaml_text = _text(yaml_text, "map YAML")
    meta, resolution, origin = parse_map_yaml(yaml_text)
    data = decode_image(image_bytes, meta, where=f"map image {meta.image!r}", max_pixels=max_pixels)
    grid = OccupancyGrid(data, resolution, origin)
    if stations_text is None:
        side_name, stations, zones = None, {"start": default_start(grid)}, []
        meta = _replace_meta(meta, stations_from_file=False)
    else:
        if isinstance(stations_text, bytes):
            stations_text = _text(stations_text, "stations file")
        side_name, stations, zones = parse_side_file(stations_text)
        _check_inside(grid, stations, zones, "stations file")
    return MapBundle(grid=grid, stations=stations, zones=zones, meta=meta,
                     name=name or side_name or default_name or Path(meta.image).stem)


def side_file_path(yaml_path: str | Path) -> Path:
    """``maps/foo.yaml`` -> ``maps/foo.stations.yaml``."""
    p = Path(yaml_path)
    return p.with_name(p.stem + SIDE_SUFFIX)


def load_map(yaml_path: str | Path, max_pixels: int | None = None) -> MapBundle:
    """Load ``yaml_path`` (ROS map_server YAML), its image, and its side file if present.

    A file on disk is the owner's own (the server writes only maps it validated), so by default
    only Pillow's decompression-bomb limit applies; ``max_pixels`` sets a tighter one.
    """
    yaml_path = Path(yaml_path)
    try:
        yaml_text = yaml_path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MapFileError(f"cannot read map YAML {str(yaml_path)!r}: {exc}") from exc
    meta, _, _ = parse_map_yaml(yaml_text, where=str(yaml_path))
    img_path = Path(meta.image)
    if not img_path.is_absolute():
        img_path = yaml_path.parent / img_path
    try:
        image_bytes = img_path.read_bytes()
    except OSError as exc:
        raise MapFileError(f"{yaml_path}: image file {str(img_path)!r} cannot be read "
                           f"({exc.strerror})") from exc
    side = side_file_path(yaml_path)
    try:
        stations_text = side.read_text(encoding="utf-8") if side.exists() else None
    except (OSError, UnicodeDecodeError) as exc:
        raise MapFileError(f"cannot read stations file {str(side)!r}: {exc}") from exc
    try:
        return load_map_bytes(yaml_text, image_bytes, stations_text, default_name=yaml_path.stem,
                              max_pixels=max_pixels)
    except MapFileError as exc:
        raise MapFileError(f"{yaml_path}: {exc}") from exc


def encode_image(grid: OccupancyGrid, meta: MapMeta) -> np.ndarray:
    """The uint8 image (top row = highest y) that decodes back to ``grid`` under ``meta``.

    Trinary: 254 free (cells 0..25), 0 occupied (65..100), 205 otherwise, as map_saver writes;
    inverted with negate.
    Scale: for each cell value the pixel that the decoder maps back to it. Raw: the values.
    """
    d = grid.data.astype(np.int16)  # int16, not int64: a large map's copies cost 2 bytes a cell
    if meta.mode == "raw":
        img = np.where(d < 0, 255, d)
    else:
        table = decode_image_table(meta)  # decoded value for each pixel 0..255
        inv = 255 if meta.negate else 0  # the fixed pixels are inverted with negate; the table already is
        img = np.full(d.shape, abs(inv - PIXEL_UNKNOWN), dtype=np.int16)
        if meta.mode == "scale":
            mid = (d > FREE) & (d < OCCUPIED)
            img[mid] = _inverse_table(table)[d[mid]]
            free, occupied = d == FREE, d >= OCCUPIED
        else:  # map_saver's quantisation of a cell to a trinary pixel
            free, occupied = (d >= 0) & (d <= SAVER_FREE), d >= SAVER_OCCUPIED
        img[free] = abs(inv - PIXEL_FREE)
        img[occupied] = abs(inv - PIXEL_OCCUPIED)
        # The fixed pixels must decode to what they stand for under these thresholds.
        unknown = ~(free | occupied) if meta.mode == "trinary" else d < 0
        for mask, value, pixel in ((free, FREE, PIXEL_FREE), (unknown, UNKNOWN, PIXEL_UNKNOWN),
                                   (occupied, OCCUPIED, PIXEL_OCCUPIED)):
            p = 255 - pixel if meta.negate else pixel
            if np.any(mask) and table[p] != value:
                raise MapFileError(f"thresholds free={meta.free_thresh} occupied={meta.occupied_thresh} "
                                   f"cannot represent value {value} with pixel {p}")
    return np.ascontiguousarray(img[::-1].astype(np.uint8))


def decode_image_table(meta: MapMeta) -> np.ndarray:
    """Decoded cell value for each 8-bit grey pixel value under ``meta`` (int array of 256)."""
    px = np.arange(256, dtype=np.uint8).reshape(1, 256)
    buf = io.BytesIO()
    Image.fromarray(px, mode="L").save(buf, format="PNG")
    return decode_image(buf.getvalue(), meta)[0].astype(np.int64)


def _inverse_table(table: np.ndarray) -> np.ndarray:
    """For each value 0..100, a pixel decoding to it (nearest value if none decodes exactly)."""
    out = np.zeros(101, dtype=np.int64)
    for v in range(101):
        exact = np.nonzero(table == v)[0]
        if exact.size:
            out[v] = exact[exact.size // 2]
        else:
            known = np.nonzero(table >= 0)[0]
            out[v] = known[np.argmin(np.abs(table[known] - v))]
    return out


def map_yaml_text(meta: MapMeta, resolution: float, origin: Pose2D) -> str:
    """A map_server YAML text (the same fields and layout as map_saver writes)."""
    lines = [
        f"image: {meta.image}",
        f"resolution: {resolution!r}",
        f"origin: [{origin.x!r}, {origin.y!r}, {origin.yaw!r}]",
        f"negate: {int(meta.negate)}",
        f"occupied_thresh: {meta.occupied_thresh!r}",
        f"free_thresh: {meta.free_thresh!r}",
    ]
    if meta.mode != "trinary":
        lines.append(f"mode: {meta.mode}")
    return "\n".join(lines) + "\n"


def side_file_text(bundle: MapBundle) -> str:
    doc: dict = {
        "name": bundle.name,
        "stations": {k: {"x": round(p.x, 6), "y": round(p.y, 6), "yaw": round(p.yaw, 6)}
                     for k, p in bundle.stations.items()},
    }
    if bundle.zones:
        zones = []
        for z in bundle.zones:
            entry: dict = {"name": z.name, "kind": z.kind}
            if z.max_speed_mps is not None:
                entry["max_speed_mps"] = float(z.max_speed_mps)
            entry["polygon"] = [[round(float(x), 6), round(float(y), 6)] for x, y in z.polygon]
            zones.append(entry)
        doc["zones"] = zones
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)


def pgm_bytes(img: np.ndarray, resolution: float) -> bytes:
    """Binary PGM (P5, maxval 255) with map_saver's header comment."""
    h, w = img.shape
    header = f"P5\n# CREATOR: forklift-station mapfile.py {resolution:.3f} m/pix\n{w} {h}\n255\n"
    return header.encode("ascii") + np.ascontiguousarray(img, dtype=np.uint8).tobytes()


def encode_map(bundle: MapBundle, image_name: str) -> tuple[str, bytes, str]:
    """File contents for ``bundle``: (map YAML text, image bytes, side file text)."""
    if "start" not in bundle.stations:
        raise MapFileError(f"map {bundle.name!r}: every map needs a 'start' station")
    _check_inside(bundle.grid, bundle.stations, bundle.zones, f"map {bundle.name!r}")
    d = bundle.grid.data
    if d.size and (d.min() < UNKNOWN or d.max() > OCCUPIED):
        raise MapFileError(f"map {bundle.name!r}: cell values must lie in -1..100")
    meta = _replace_meta(bundle.meta, image=image_name)
    img = encode_image(bundle.grid, meta)
    ext = Path(image_name).suffix.lower()
    if ext == ".pgm":
        image = pgm_bytes(img, bundle.grid.resolution)
    elif ext == ".png":
        buf = io.BytesIO()
        Image.fromarray(img, mode="L").save(buf, format="PNG")
        image = buf.getvalue()
    else:
        raise MapFileError(f"image name {image_name!r}: use .pgm or .png")
    return map_yaml_text(meta, bundle.grid.resolution, bundle.grid.origin), image, side_file_text(bundle)


def save_map(bundle: MapBundle, yaml_path: str | Path, image_format: str = "pgm") -> Path:
    """Write ``<stem>.yaml``, ``<stem>.pgm|png`` and ``<stem>.stations.yaml``; returns the YAML path."""
    yaml_path = Path(yaml_path)
    if image_format not in ("pgm", "png"):
        raise MapFileError(f"image_format must be 'pgm' or 'png', got {image_format!r}")
    image_name = f"{yaml_path.stem}.{image_format}"
    yaml_text, image, side = encode_map(bundle, image_name)
    yaml_path.parent.mkdir(parents=True, exist_ok=True)
    (yaml_path.parent / image_name).write_bytes(image)
    yaml_path.write_text(yaml_text, encoding="utf-8")
    side_file_path(yaml_path).write_text(side, encoding="utf-8")
    return yaml_path


def _replace_meta(meta: MapMeta, **changes: object) -> MapMeta:
    return replace(meta, **changes)


def _text(raw: bytes, where: str) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MapFileError(f"{where}: not UTF-8 text ({exc})") from exc

def station_or_pose(text: str, stations: dict[str, Pose2D], what: str) -> Pose2D:
    """A station name or ``x,y,yaw``; ``ValueError`` naming ``what`` and the choices."""
    text = text.strip()
    if text in stations:
        return stations[text]
    try:
        x, y, yaw = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"{what} must be a station of the map ({', '.join(sorted(stations))}) or x,y,yaw; "
                         f"got {text!r}") from None
    if not all(math.isfinite(v) for v in (x, y, yaw)):
        raise ValueError(f"{what} must be finite, got {text!r}")
    return Pose2D(x, y, yaw)
