"""REST: who am I, tokens (admin), audit log (admin)."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException

from server.deps import Admin, Anyone, AuditLimitQuery, IdPath, StationDep
from server.models import ERROR_RESPONSES, TokenIn

router = APIRouter(prefix="/api", tags=["access"], responses=ERROR_RESPONSES)


@router.get("/auth/me")
def me(*, who: Anyone) -> dict:
    return {"id": who.token_id, "name": who.name, "role": who.role}


@router.get("/tokens")
def tokens(*, station: StationDep, _: Admin) -> list[dict]:
    return station.tokens.list()


@router.post("/tokens", status_code=201)
def create_token(*, body: TokenIn, station: StationDep, who: Admin) -> dict:
    """A new token; the token itself is shown only in this response (only its hash is stored)."""
    tid, token = station.tokens.create(body.name, body.role, who.name)
    station.store.audit(
        who.name, who.role, "token_create", f"token/{tid}", {"name": body.name, "role": body.role}
    )
    return {"id": tid, "name": body.name, "role": body.role, "token": token}


@router.delete("/tokens/{token_id}")
def revoke_token(*, token_id: IdPath, station: StationDep, who: Admin) -> dict:
    rows = station.store.query("select role from tokens where id = ? and revoked_at is null", [token_id])
    if not rows:
        raise HTTPException(404, f"token {token_id} does not exist or is already revoked")
    if rows[0]["role"] == "admin" and station.tokens.active_admins() <= 1:
        raise HTTPException(409, "cannot revoke the last admin token")
    station.tokens.revoke(token_id)
    station.store.audit(who.name, who.role, "token_revoke", f"token/{token_id}")
    return {"ok": True}


@router.get("/audit")
def audit(*, limit: AuditLimitQuery = 200, station: StationDep, _: Admin) -> list[dict]:
    if not 1 <= limit <= 5000:
        raise HTTPException(422, "limit must lie in 1..5000")
    return station.store.query("select * from audit order by id desc limit ?", [limit])
