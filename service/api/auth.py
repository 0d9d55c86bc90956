"""Optional bearer-token auth, as a pure ASGI middleware (docs/security.md).

Why ASGI and not a FastAPI dependency: a middleware wraps the whole app, so every route —
including routers added later, the OpenAPI document and the docs pages — is covered without
each route having to remember a dependency. Only ``/healthz`` stays open: container and load
balancer probes carry no secret, and it reveals nothing but the version.

Answers (body in the service's error format ``{"detail": {"code", "message", "field"}}``):

* no ``Authorization: Bearer ...`` header -> 401 with ``WWW-Authenticate: Bearer``;
* a bearer token that matches none of the configured ones -> 403.

Tokens are compared with :func:`hmac.compare_digest` against *every* configured token (no early
exit), so the time taken does not reveal which token, or how much of one, matched.
"""

from __future__ import annotations

import hmac
import json
from collections.abc import Iterable

from starlette.types import ASGIApp, Receive, Scope, Send

#: paths served without a token (exact match, after the root path)
PUBLIC_PATHS: frozenset[str] = frozenset({"/healthz"})
_SCHEME = b"bearer"


def token_matches(given: bytes, tokens: Iterable[bytes]) -> bool:
    """True if ``given`` equals one of ``tokens``, in time independent of which one."""
    ok = False
    for token in tokens:
        # ``|=`` after the call, never ``or``: every token is compared, whatever matched.
        ok |= hmac.compare_digest(given, token)
    return ok


def bearer_token(headers: Iterable[tuple[bytes, bytes]]) -> bytes | None:
    """The token of an ``Authorization: Bearer <token>`` header, or None if there is none."""
    for name, value in headers:
        if name.lower() != b"authorization":
            continue
        scheme, _, rest = value.strip().partition(b" ")
        if scheme.lower() == _SCHEME and rest.strip():
            return rest.strip()
        return None  # another scheme (Basic ...) or an empty token: not a bearer credential
    return None


class BearerAuth:
    """Refuse requests without one of ``tokens``; a no-op when ``tokens`` is empty."""

    def __init__(self, app: ASGIApp, tokens: Iterable[str]) -> None:
        self.app = app
        self.tokens: tuple[bytes, ...] = tuple(t.encode("ascii") for t in tokens)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if not self.tokens or scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        path = scope.get("path", "")
        root = scope.get("root_path", "")
        if root and path.startswith(root):
            path = path[len(root) :]
        if path in PUBLIC_PATHS:
            await self.app(scope, receive, send)
            return
        given = bearer_token(scope.get("headers", []))
        if given is not None and token_matches(given, self.tokens):
            await self.app(scope, receive, send)
            return
        if scope["type"] == "websocket":
            await send({"type": "websocket.close", "code": 1008})  # policy violation
            return
        if given is None:
            await _reject(
                send, 401, "unauthorized", "missing credentials: send 'Authorization: Bearer "
                "<token>'", b'Bearer realm="koopnav"'
            )
        else:
            await _reject(
                send, 403, "forbidden", "the bearer token is not valid for this service",
                b'Bearer realm="koopnav", error="invalid_token"',
            )


async def _reject(send: Send, status: int, code: str, message: str, challenge: bytes) -> None:
    body = json.dumps(
        {"detail": {"code": code, "message": message, "field": "Authorization"}}
    ).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                (b"www-authenticate", challenge),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})
