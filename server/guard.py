"""The HTTP request guard: who may send a body, and how large it may be, checked before it is read.

FastAPI reads and parses a request's body before it runs the route's dependencies, so without this
guard an anonymous client could make the server buffer and parse any amount of JSON only to be told
401 afterwards. This pure ASGI middleware runs first and, for ``/api/`` paths:

1. refuses a request without a valid bearer token (except ``/api/health``) with 401, or 429 while
   its address is blocked for failed authentications (``server.auth.AuthFailures``), before a
   single byte of the body is read;
2. refuses a body whose ``Content-Length`` exceeds the limit with 413 at once, and counts a body
   of unknown length (chunked) as it streams, stopping at the limit (Starlette's body limiter; the
   route then answers 413). The limit is ``max_body_bytes`` for JSON and ``map_max_upload_bytes`` for
   the map uploads.

Every refusal of a request with a body carries ``Connection: close``, so the server drops the
rest of the body instead of reading (and discarding) it. Roles are still checked by the routes'
dependencies (``server.deps``).
"""

from __future__ import annotations

import math
import re

from starlette.datastructures import Headers
from starlette.middleware.body_limit import RequestBodyLimitMiddleware
from starlette.responses import JSONResponse
from starlette.types import ASGIApp, Receive, Scope, Send

from server.auth import AuthFailures, TokenStore

PUBLIC_PATHS = frozenset({"/api/health"})
_UPLOAD = re.compile(r"/api/maps(/[^/]+/zip)?")


def client_address(scope: Scope) -> str:
    client = scope.get("client")
    return str(client[0]) if client else "unknown"


def bearer_token(headers: Headers) -> str | None:
    """The token of an ``Authorization: Bearer <token>`` header, else None."""
    scheme, _, token = headers.get("authorization", "").partition(" ")
    if scheme.lower() != "bearer":
        return None
    return token.strip() or None


BODY_LIMIT_SCOPE_KEY = "forklift.body_limit"  # (bytes, setting name) of the limit this request got


def too_large(limit: int, setting: str) -> JSONResponse:
    return JSONResponse(
        {"detail": f"request body larger than {limit} bytes (setting {setting})"},
        status_code=413,
        headers={"Connection": "close"},
    )


def too_many(retry_after: float) -> JSONResponse:
    s = math.ceil(retry_after)
    return JSONResponse(
        {"detail": f"too many failed authentications from this address: try again in {s} s"},
        status_code=429,
        headers={"Retry-After": str(s)},
    )


class RequestGuard:
    def __init__(
        self,
        app: ASGIApp,
        tokens: TokenStore,
        failures: AuthFailures,
        max_body_bytes: int,
        max_upload_bytes: int,
    ) -> None:
        self.tokens, self.failures = tokens, failures
        self.limits = {
            False: (max_body_bytes, "max_body_bytes"),
            True: (max_upload_bytes, "map_max_upload_bytes"),
        }
        self.apps = {k: RequestBodyLimitMiddleware(app, max_body_size=v[0]) for k, v in self.limits.items()}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.apps[False](scope, receive, send)  # lifespan, WebSocket: nothing to guard here
            return
        path: str = scope["path"]
        headers = Headers(scope=scope)
        if path.startswith("/api/") and path not in PUBLIC_PATHS:
            refusal = self._authenticate(scope, headers, path)
            if refusal is not None:
                if headers.get("content-length", "0") != "0" or "transfer-encoding" in headers:
                    refusal.headers["Connection"] = "close"  # drop the body unread, do not drain it
                await refusal(scope, receive, send)
                return
        upload = scope["method"] == "POST" and _UPLOAD.fullmatch(path) is not None
        length = headers.get("content-length", "")
        limit, setting = scope[BODY_LIMIT_SCOPE_KEY] = self.limits[upload]
        if length.isdigit() and int(length) > limit:
            await too_large(limit, setting)(scope, receive, send)
            return
        await self.apps[upload](scope, receive, send)

    def _authenticate(self, scope: Scope, headers: Headers, path: str) -> JSONResponse | None:
        """None if the request carries a valid token, else the answer to give (401 or 429)."""
        token = bearer_token(headers)
        if token is not None and self.tokens.authenticate(token) is not None:
            return None
        client = client_address(scope)
        wait = self.failures.retry_after(client)
        if wait is not None:
            return too_many(wait)
        auth_header = {"WWW-Authenticate": "Bearer"}
        if token is None:
            return JSONResponse(
                {"detail": "missing bearer token (Authorization: Bearer <token>)"}, 401, headers=auth_header
            )
        self.failures.failed(client, path, "unknown or revoked token")
        return JSONResponse({"detail": "unknown or revoked token"}, 401, headers=auth_header)
