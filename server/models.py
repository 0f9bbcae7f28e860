"""Request and response bodies of the REST API (pydantic), so bad input is a 422 naming the field.

Every request model forbids unknown fields: a typo (``"hieght"``) is an error, not a silent default.
Numbers are finite and bounded to what a station can mean (coordinates within 100 km, angles
within two turns, covariances within (100 m)^2 and (2 pi)^2), so absurd values are a 422 and
never reach the robot. The error bodies the API answers with are described here too.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from robot.params import GOAL_XY_TOLERANCE_M, GOAL_YAW_TOLERANCE_RAD

Finite = Annotated[float, Field(allow_inf_nan=False)]
MAX_COORD_M = 1e5  # |x|, |y| of anything on a map: 100 km is already far beyond any station
MAX_YAW = 4 * math.pi  # two turns either way: headings are angles, not accumulated windings
MAX_VAR_XY = 1e4  # m^2: a 100 m standard deviation is "anywhere"
MAX_VAR_YAW = (2 * math.pi) ** 2  # rad^2: a full turn of uncertainty
Coord = Annotated[float, Field(allow_inf_nan=False, ge=-MAX_COORD_M, le=MAX_COORD_M)]
Yaw = Annotated[float, Field(allow_inf_nan=False, ge=-MAX_YAW, le=MAX_YAW)]
CovEntry = Annotated[float, Field(allow_inf_nan=False, ge=-MAX_VAR_XY, le=MAX_VAR_XY)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class PoseIn(Strict):
    x: Coord
    y: Coord
    yaw: Yaw = 0.0


class InitialPoseIn(Strict):
    x: Coord
    y: Coord
    yaw: Yaw = 0.0
    covariance: list[list[CovEntry]] | None = Field(
        None,
        description="3x3 covariance of (x, y, yaw), symmetric positive semi-definite; variances at most "
        f"{MAX_VAR_XY:g} m^2 (x, y) and {MAX_VAR_YAW:.1f} rad^2 (yaw)",
    )

    @field_validator("covariance")
    @classmethod
    def _cov(cls, c: list[list[float]] | None) -> list[list[float]] | None:
        if c is None:
            return c
        if len(c) != 3 or any(len(r) != 3 for r in c):
            raise ValueError("covariance must be a 3x3 matrix")
        for i in range(3):
            if c[i][i] < 0:
                raise ValueError("covariance diagonal must not be negative")
            if c[i][i] > (MAX_VAR_XY if i < 2 else MAX_VAR_YAW):
                raise ValueError(
                    f"covariance variances must be at most {MAX_VAR_XY:g} m^2 (x, y) and "
                    f"{MAX_VAR_YAW:.1f} rad^2 (yaw); got {c[i][i]:g} at [{i}][{i}]"
                )
            for j in range(3):
                if abs(c[i][j] - c[j][i]) > 1e-9 * max(1.0, abs(c[i][j])):
                    raise ValueError("covariance must be symmetric")
        import numpy as np

        if np.linalg.eigvalsh(np.asarray(c)).min() < -1e-12:
            raise ValueError("covariance must be positive semi-definite")
        return c


class TeleopIn(Strict):
    v: Finite = Field(..., ge=-1.0, le=1.0, description="forward speed of base_link, m/s")
    w: Finite = Field(..., ge=-1.5, le=1.5, description="yaw rate, rad/s")


class GoalIn(Strict):
    """A goal for the robot: a station of the active map or a pose (runs as a one-step mission)."""

    station: str | None = None
    pose: PoseIn | None = None

    @model_validator(mode="after")
    def _one(self) -> GoalIn:
        if (self.station is None) == (self.pose is None):
            raise ValueError("give exactly one of 'station' or 'pose'")
        return self


class ErrorsClearIn(Strict):
    codes: list[str] | None = Field(
        None, min_length=1, description="error codes to acknowledge; default: every listed error"
    )


# --- mission steps --------------------------------------------------------------------------
class NavigateStep(Strict):
    type: Literal["navigate"]
    station: str | None = None
    pose: PoseIn | None = None
    xy_tolerance: float = Field(GOAL_XY_TOLERANCE_M, gt=0, le=1.0)
    yaw_tolerance: float = Field(GOAL_YAW_TOLERANCE_RAD, gt=0, le=math.pi)
    timeout_s: float | None = Field(None, gt=0, le=36000)

    @model_validator(mode="after")
    def _one(self) -> NavigateStep:
        if (self.station is None) == (self.pose is None):
            raise ValueError("a navigate step needs exactly one of 'station' or 'pose'")
        return self


class DockStep(Strict):
    type: Literal["dock"]
    station: str
    xy_tolerance: float = Field(0.02, gt=0, le=0.5)
    yaw_tolerance: float = Field(0.02, gt=0, le=1.0)
    timeout_s: float | None = Field(None, gt=0, le=36000)


class LiftStep(Strict):
    type: Literal["lift"]
    height: float = Field(..., ge=0.0, le=0.30, description="fork height, m (stroke 0 to 0.30 m)")
    timeout_s: float | None = Field(None, gt=0, le=3600)


class WaitStep(Strict):
    type: Literal["wait"]
    seconds: float = Field(..., ge=0.0, le=3600.0)


Step = Annotated[NavigateStep | DockStep | LiftStep | WaitStep, Field(discriminator="type")]


class MissionIn(Strict):
    name: str = Field("", max_length=200)
    steps: list[Step] = Field(..., min_length=1, max_length=200)


# --- the station --------------------------------------------------------------------------
class VanIn(Strict):
    plate: str = Field(..., min_length=1, max_length=32, description="licence plate, e.g. 'G-AB 123'")
    bay: str = Field(..., min_length=1, max_length=64)
    soc: float | None = Field(None, ge=0, le=100, description="the pack's state of charge, %; default: drawn")


class SwapIn(Strict):
    bay: str = Field(..., min_length=1, max_length=64)
    van: str = Field(..., min_length=1, max_length=32, description="the van's licence plate")


# --- maps ---------------------------------------------------------------------------------
class MapUploadIn(Strict):
    name: str = Field(..., description="map name (letters, digits, _ - .)")
    yaml: str = Field(..., description="the ROS map_server YAML text")
    image_base64: str = Field(..., description="the image file (PGM or PNG) named by the YAML, base64")
    stations: str | None = Field(None, description="optional <map>.stations.yaml side file text")


class ZoneIn(Strict):
    name: str = Field(..., min_length=1, max_length=100)
    kind: Literal["keepout", "speed"]
    polygon: list[tuple[Coord, Coord]] = Field(..., min_length=3)
    max_speed_mps: float | None = Field(None, gt=0, le=2.0)


CellIndex = Annotated[int, Field(ge=0, le=2**31 - 1)]


class CellsEdit(Strict):
    op: Literal["cells"]
    cells: list[tuple[CellIndex, CellIndex]] = Field(
        ..., min_length=1, description="[col, row] pairs, row 0 at the origin"
    )
    value: Literal["occupied", "free", "unknown"]


class PolygonEdit(Strict):
    op: Literal["polygon"]
    polygon: list[tuple[Coord, Coord]] = Field(..., min_length=3, description="[x, y] map frame")
    value: Literal["occupied", "free", "unknown"]


class SetStationEdit(Strict):
    op: Literal["set_station"]
    name: str = Field(..., min_length=1, max_length=100)
    pose: PoseIn


class RemoveStationEdit(Strict):
    op: Literal["remove_station"]
    name: str


class SetZoneEdit(Strict):
    op: Literal["set_zone"]
    zone: ZoneIn


class RemoveZoneEdit(Strict):
    op: Literal["remove_zone"]
    name: str


Edit = Annotated[
    CellsEdit | PolygonEdit | SetStationEdit | RemoveStationEdit | SetZoneEdit | RemoveZoneEdit,
    Field(discriminator="op"),
]


class MapEditIn(Strict):
    ops: list[Edit] = Field(..., min_length=1, max_length=10000)
    note: str = Field("", max_length=500)


class MappingStartIn(Strict):
    resolution: Finite = Field(0.05, ge=0.02, le=0.2, description="map cell size, m")


class MappingStopIn(Strict):
    name: str | None = Field(None, min_length=1, max_length=64,
                             description="the new map's name (default: mapped_<UTC date>_<time>)")


class ActivateIn(Strict):
    version: int | None = Field(None, ge=1, le=2**63 - 1, description="default: the newest version")


# --- tokens -------------------------------------------------------------------------------
class TokenIn(Strict):
    name: str = Field(..., min_length=1, max_length=100)
    role: Literal["viewer", "operator", "admin"]


# --- error answers (what app.py's handlers and the request guard really send) --------------------
class ErrorOut(BaseModel):
    detail: str = Field(..., description="what went wrong, for a person to read")


class FieldErrorOut(BaseModel):
    loc: list[str | int] = Field(..., description="where: 'body', 'query', 'path' then the field names")
    msg: str
    type: str


class ValidationErrorOut(BaseModel):
    detail: str = Field(..., description="every problem, 'field: message', joined by '; '")
    errors: list[FieldErrorOut] | None = Field(None, description="one entry per problem (request validation)")


ERROR_RESPONSES: dict[int | str, dict] = {
    400: {"model": ErrorOut, "description": "the body could not be read (not UTF-8)"},
    401: {"model": ErrorOut, "description": "missing, unknown or revoked token"},
    403: {"model": ErrorOut, "description": "the token's role is not enough"},
    404: {"model": ErrorOut, "description": "no such thing"},
    409: {"model": ErrorOut, "description": "refused in the current state (mission running, e-stop, ...)"},
    413: {"model": ErrorOut, "description": "request body over the limit"},
    422: {"model": ValidationErrorOut, "description": "invalid request"},
    429: {"model": ErrorOut, "description": "too many failed authentications from here (Retry-After)"},
    503: {"model": ErrorOut, "description": "the robot process is not available"},
}
