"""Is a goal pose reachable at all on the active map? Checked when a mission is submitted.

Why: a goal the navigator will refuse ("goal in collision") used to be accepted and failed only
when its step was reached, after the earlier steps had been driven. The check here uses the same
footprint test and the same lethal cells as the navigator's planner: ``FootprintChecker`` (the
forklift's real chassis and tines, no margin, outside the map lethal) on occupied and unknown map
cells (``>= 65`` or ``< 0``) plus the cells of keep-out zones (centre inside the polygon,
``robot.nav.costmap.zone_mask``). It only says *why* in operator terms: inside a keep-out zone,
footprint on occupied or unmapped cells, footprint reaching into a keep-out zone, outside the map.
Obstacles seen only by the sensors are not known here; the navigator still judges those.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict

from robot.mapfile import MapBundle
from robot.nav.collision import FootprintChecker
from robot.nav.costmap import zone_mask
from robot.params import DEFAULT_PARAMS, RobotParams

OCCUPIED_THRESHOLD = 65  # the costmap's occupied_threshold (map_server's "occupied")


class GoalChecker:
    """Judges map-frame poses against one map bundle (its grid and keep-out zones)."""

    def __init__(self, bundle: MapBundle, params: RobotParams = DEFAULT_PARAMS) -> None:
        self.bundle = bundle
        self.params = params
        g = bundle.grid
        self._grid = g
        self._keepouts = [z for z in bundle.zones if z.kind == "keepout"]
        self._zone_masks = [zone_mask(g, [z]) for z in self._keepouts]
        lethal = g.occupied_mask(OCCUPIED_THRESHOLD, unknown_is_occupied=True)
        self._walls = FootprintChecker(lethal, g.resolution, g.origin, params)
        self._occupied: FootprintChecker | None = None  # built when needed, to tell occupied from unknown
        self._zone_checkers: dict[int, FootprintChecker] = {}
        self._lock = threading.Lock()

    def problem(self, x: float, y: float, yaw: float) -> str | None:
        """None when the robot may stand at (x, y, yaw); else why not, as a short sentence."""
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw)):
            return "pose is not finite"
        g = self._grid
        col, row = g.world_to_cell(x, y)
        if not g.in_bounds(col, row):
            w, h = g.size_m
            return (
                f"pose ({x:.2f}, {y:.2f}) lies outside the active map "
                f"({w:.1f} m x {h:.1f} m from origin ({g.origin.x:.2f}, {g.origin.y:.2f}))"
            )
        for zone, mask in zip(self._keepouts, self._zone_masks, strict=True):
            if mask[row, col]:
                return f"pose is inside keep-out zone {zone.name!r}"
        with self._lock:
            if self._walls.collides(x, y, yaw):
                if self._occupied is None:
                    occupied = g.occupied_mask(OCCUPIED_THRESHOLD, unknown_is_occupied=False)
                    self._occupied = FootprintChecker(occupied, g.resolution, g.origin, self.params)
                what = "occupied" if self._occupied.collides(x, y, yaw) else "unmapped (unknown)"
                return f"the robot's footprint at this pose overlaps {what} cells of the map"
            for i, zone in enumerate(self._keepouts):
                if not self._zone_masks[i].any():
                    continue
                ch = self._zone_checkers.get(i)
                if ch is None:
                    ch = FootprintChecker(
                        self._zone_masks[i], g.resolution, g.origin, self.params, outside_is_lethal=False
                    )
                    self._zone_checkers[i] = ch
                if ch.collides(x, y, yaw):
                    return f"the robot's footprint at this pose reaches into keep-out zone {zone.name!r}"
        return None


_cache: OrderedDict[int, GoalChecker] = OrderedDict()
_cache_lock = threading.Lock()
CACHE_SIZE = 4  # map bundles (one checker holds a few grids' worth of arrays)


def checker_for(bundle: MapBundle, params: RobotParams = DEFAULT_PARAMS) -> GoalChecker:
    """The checker of ``bundle`` (built once per bundle object and robot figures, a few kept)."""
    key = id(bundle)
    with _cache_lock:
        c = _cache.get(key)
        if c is not None and c.bundle is bundle and c.params == params:
            _cache.move_to_end(key)
            return c
    c = GoalChecker(bundle, params)
    with _cache_lock:
        _cache[key] = c
        _cache.move_to_end(key)
        while len(_cache) > CACHE_SIZE:
            _cache.popitem(last=False)
    return c
