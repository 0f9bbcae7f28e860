"""The scenario file: one experiment (map, true world, start, goals, limits) as YAML.

A scenario states everything a run needs so that it is reproducible from the file alone; paths
are relative to the file. Unknown keys and bad values are refused with a ``ValueError`` that
names the offending key, so a typo never silently becomes a default. Example::

    name: door_challenge
    map: ../institute_floor.yaml
    sensor: laser
    start: {x: 1.0, y: 2.0, yaw: 0.0}          # or {station: start}
    initial_estimate: {x: 1.0, y: 2.0, yaw: 0.0, sigma_xy: 0.05, sigma_yaw: 0.05}
    goals:
      - {x: 6.0, y: 4.5, yaw: 1.57, xy_tolerance: 0.05, yaw_tolerance: 0.035}
      - {station: bay_1, docking: true}
    obstacles:
      - {type: box, x: 4.0, y: 3.0, yaw: 0.3, length: 0.6, width: 0.4}
      - {type: circle, x: 5.0, y: 2.0, radius: 0.25}
    time_limit_s: 180
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from robot.geometry import Pose2D
from robot.params import GOAL_XY_TOLERANCE_M, GOAL_YAW_TOLERANCE_RAD
from robot.runtime.config import SENSORS, BoxObstacle, CircleObstacle, Obstacle

DEFAULT_XY_TOL = GOAL_XY_TOLERANCE_M
DEFAULT_YAW_TOL = GOAL_YAW_TOLERANCE_RAD


@dataclass(frozen=True)
class PoseRef:
    """A pose given directly, or by the name of a station on the map (resolved when loading the map)."""

    pose: Pose2D | None = None
    station: str | None = None

    def resolve(self, stations: dict[str, Pose2D]) -> Pose2D:
        if self.pose is not None:
            return self.pose
        if self.station not in stations:
            raise ValueError(f"station {self.station!r} is not on the map (stations: {sorted(stations)})")
        return stations[self.station]


@dataclass(frozen=True)
class InitialEstimate:
    pose: PoseRef | None  # None: the true start
    sigma_xy: float = 0.0
    sigma_yaw: float = 0.0


@dataclass(frozen=True)
class Goal:
    target: PoseRef
    xy_tolerance: float = DEFAULT_XY_TOL
    yaw_tolerance: float = DEFAULT_YAW_TOL
    docking: bool = False


@dataclass(frozen=True)
class Scenario:
    name: str
    map_path: Path  # absolute
    sensor: str
    start: PoseRef
    goals: tuple[Goal, ...]
    initial_estimate: InitialEstimate
    obstacles: tuple[Obstacle, ...] = ()
    time_limit_s: float = 180.0
    description: str = ""
    thesis: str = ""  # the thesis section this reproduces, e.g. "6.2.1.2"
    planner: str | None = None  # defaults for `forklift sim run`; the command line wins
    controller: str | None = None
    source: Path | None = None
    extra: dict[str, Any] = field(default_factory=dict)


# --- validation helpers -----------------------------------------------------------------
def _check_keys(d: Any, where: str, required: set[str], optional: set[str]) -> dict[str, Any]:
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected a mapping, got {type(d).__name__}")
    unknown = sorted(set(d) - required - optional)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))} "
                         f"(allowed: {', '.join(sorted(required | optional))})")
    missing = sorted(required - set(d))
    if missing:
        raise ValueError(f"{where}: missing key(s) {', '.join(map(repr, missing))}")
    return d


def _num(d: dict[str, Any], key: str, where: str, default: float | None = None, *, positive: bool = False,
         non_negative: bool = False) -> float:
    if key not in d:
        if default is None:
            raise ValueError(f"{where}.{key}: missing")
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
        raise ValueError(f"{where}.{key}: expected a finite number, got {v!r}")
    v = float(v)
    if positive and not v > 0:
        raise ValueError(f"{where}.{key}: must be positive, got {v}")
    if non_negative and v < 0:
        raise ValueError(f"{where}.{key}: must not be negative, got {v}")
    return v


def _str(d: dict[str, Any], key: str, where: str, default: str | None = None) -> str:
    if key not in d:
        if default is None:
            raise ValueError(f"{where}.{key}: missing")
        return default
    v = d[key]
    if not isinstance(v, str) or not v:
        raise ValueError(f"{where}.{key}: expected a non-empty string, got {v!r}")
    return v


def _pose_ref(d: Any, where: str, extra_keys: set[str] = frozenset()) -> PoseRef:
    if isinstance(d, dict) and "station" in d:
        _check_keys(d, where, {"station"}, set(extra_keys))
        return PoseRef(station=_str(d, "station", where))
    _check_keys(d, where, {"x", "y"}, {"yaw"} | set(extra_keys))
    return PoseRef(pose=Pose2D(_num(d, "x", where), _num(d, "y", where), _num(d, "yaw", where, 0.0)))


def _obstacle(d: Any, where: str) -> Obstacle:
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected a mapping, got {type(d).__name__}")
    kind = d.get("type")
    if kind == "box":
        _check_keys(d, where, {"type", "x", "y", "length", "width"}, {"yaw"})
        return BoxObstacle(_num(d, "x", where), _num(d, "y", where), _num(d, "length", where, positive=True),
                           _num(d, "width", where, positive=True), _num(d, "yaw", where, 0.0))
    if kind == "circle":
        _check_keys(d, where, {"type", "x", "y", "radius"}, set())
        return CircleObstacle(_num(d, "x", where), _num(d, "y", where),
                              _num(d, "radius", where, positive=True))
    raise ValueError(f"{where}.type: expected 'box' or 'circle', got {kind!r}")


_TOP_REQUIRED = {"name", "map", "start", "goals"}
_TOP_OPTIONAL = {"sensor", "initial_estimate", "obstacles", "time_limit_s", "description", "thesis",
                 "planner", "controller"}


def parse_scenario(data: Any, base_dir: Path, source: Path | None = None) -> Scenario:
    """Validate a parsed YAML document; map paths are resolved against ``base_dir``."""
    d = _check_keys(data, "scenario", _TOP_REQUIRED, _TOP_OPTIONAL)
    name = _str(d, "name", "scenario")
    where = f"scenario {name!r}"
    map_path = (base_dir / _str(d, "map", where)).resolve()
    if not map_path.is_file():
        raise ValueError(f"{where}.map: file not found: {map_path}")
    sensor = _str(d, "sensor", where, "laser")
    if sensor not in SENSORS:
        raise ValueError(f"{where}.sensor: expected one of {SENSORS}, got {sensor!r}")
    start = _pose_ref(d["start"], f"{where}.start")

    est_d = d.get("initial_estimate")
    if est_d is None:
        estimate = InitialEstimate(None)
    else:
        w = f"{where}.initial_estimate"
        if not isinstance(est_d, dict):
            raise ValueError(f"{w}: expected a mapping, got {type(est_d).__name__}")
        sig = {"sigma_xy", "sigma_yaw"}
        has_pose = bool({"x", "y", "yaw", "station"} & set(est_d))
        if has_pose:
            ref = _pose_ref(est_d, w, sig)
        else:
            _check_keys(est_d, w, set(), sig)
            ref = None
        estimate = InitialEstimate(ref, _num(est_d, "sigma_xy", w, 0.0, non_negative=True),
                                   _num(est_d, "sigma_yaw", w, 0.0, non_negative=True))

    goals_d = d["goals"]
    if not isinstance(goals_d, list) or not goals_d:
        raise ValueError(f"{where}.goals: expected a non-empty list")
    goals = []
    for i, g in enumerate(goals_d):
        w = f"{where}.goals[{i}]"
        opt = {"xy_tolerance", "yaw_tolerance", "docking"}
        ref = _pose_ref(g, w, opt)
        docking = g.get("docking", False)
        if not isinstance(docking, bool):
            raise ValueError(f"{w}.docking: expected true or false, got {docking!r}")
        goals.append(Goal(ref, _num(g, "xy_tolerance", w, DEFAULT_XY_TOL, positive=True),
                          _num(g, "yaw_tolerance", w, DEFAULT_YAW_TOL, positive=True), docking))

    obs_d = d.get("obstacles", [])
    if obs_d is None:
        obs_d = []
    if not isinstance(obs_d, list):
        raise ValueError(f"{where}.obstacles: expected a list")
    obstacles = tuple(_obstacle(o, f"{where}.obstacles[{i}]") for i, o in enumerate(obs_d))

    time_limit = _num(d, "time_limit_s", where, 180.0, positive=True)
    for key in ("description", "thesis", "planner", "controller"):
        if key in d and not isinstance(d[key], str):
            raise ValueError(f"{where}.{key}: expected a string, got {d[key]!r}")
    return Scenario(name=name, map_path=map_path, sensor=sensor, start=start, goals=tuple(goals),
                    initial_estimate=estimate, obstacles=obstacles, time_limit_s=time_limit,
                    description=d.get("description", ""), thesis=str(d.get("thesis", "")),
                    planner=d.get("planner"), controller=d.get("controller"), source=source)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario YAML file."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"scenario file not found: {p}")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise ValueError(f"{p}: not valid YAML: {exc}") from exc
    return parse_scenario(data, p.resolve().parent, source=p.resolve())
