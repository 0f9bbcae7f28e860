"""FastAPI dependencies: the station object, bearer-token access control by role, and bounded
path/query parameter types shared by the routes."""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated

from fastapi import Depends, HTTPException, Path, Query, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from server.auth import Principal
from server.station import Station

bearer = HTTPBearer(auto_error=False, description="a token from FORKLIFT_ADMIN_TOKEN or POST /api/tokens")


def get_station(request: Request) -> Station:
    return request.app.state.station


async def principal(
    request: Request, creds: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]
) -> Principal:
    if creds is None or creds.scheme.lower() != "bearer":
        raise HTTPException(
            401,
            "missing bearer token (Authorization: Bearer <token>)",
            headers={"WWW-Authenticate": "Bearer"},
        )
    who = get_station(request).tokens.authenticate(creds.credentials)
    if who is None:
        raise HTTPException(401, "unknown or revoked token", headers={"WWW-Authenticate": "Bearer"})
    return who


def require(role: str) -> Callable[..., Principal]:
    """A dependency that admits callers with ``role`` or a higher one."""

    async def dep(who: Annotated[Principal, Depends(principal)]) -> Principal:
        if not who.has(role):
            raise HTTPException(403, f"this needs the {role} role; token {who.name!r} is a {who.role}")
        return who

    dep.__name__ = f"require_{role}"
    return dep


viewer = require("viewer")
operator = require("operator")
admin = require("admin")


# Annotated parameter types for the routes (``who: Operator`` admits operators and admins).
StationDep = Annotated[Station, Depends(get_station)]
Anyone = Annotated[Principal, Depends(principal)]
Viewer = Annotated[Principal, Depends(viewer)]
Operator = Annotated[Principal, Depends(operator)]
Admin = Annotated[Principal, Depends(admin)]

# Path and query integers: SQLite stores 64-bit signed integers, so anything beyond is no id at all
# (2**63 used to reach the database and fail there with a 500).
MAX_INT64 = 2**63 - 1
IdPath = Annotated[int, Path(ge=1, le=MAX_INT64, description="an id (1 .. 2^63-1)")]
VersionPath = Annotated[int, Path(ge=1, le=MAX_INT64, description="a map version (1 .. 2^63-1)")]
VersionQuery = Annotated[
    int | None, Query(ge=1, le=MAX_INT64, description="a map version (1 .. 2^63-1); default: the newest")
]
OffsetQuery = Annotated[int, Query(ge=0, le=MAX_INT64)]
LimitQuery = Annotated[int, Query(ge=1, le=1000, description="at most this many (1..1000)")]
AuditLimitQuery = Annotated[int, Query(ge=1, le=5000, description="at most this many (1..5000)")]
