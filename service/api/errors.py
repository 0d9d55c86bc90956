"""The one place where errors become HTTP responses.

Every error body is ``{"detail": {"code", "message", "field"}}``: ``KoopnavError`` subclasses
carry their own status code; the store's own errors (``models_store.errors``) are mapped here
(:data:`STORE_ERRORS`), the store knowing nothing of HTTP; request validation names the field
path (``model.poly_degree``); anything unexpected is logged and answered with a generic 500
that leaks nothing (``service.api.middleware.CatchAll``).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from models_store import CorruptObject, ObjectNotFound, StoreError, StoreFull, StoreLocked
from service.api.schemas import OBSTACLE_TYPES
from service.errors import KoopnavError, LimitExceeded

log = logging.getLogger("koopnav.api")

#: request locations FastAPI prefixes to a field path; not part of the caller's field name
_LOCATIONS = frozenset({"body", "query", "path", "header", "cookie"})
#: tags pydantic inserts after a list index for a discriminated union member
#: (``obstacles, 3, "circle", "radius"``); no list-item model has a field of these names
_UNION_TAGS = frozenset(OBSTACLE_TYPES)


#: store error -> (HTTP status, code); the same codes as the service's NotFound / CorruptData
STORE_ERRORS: dict[type[StoreError], tuple[int, str]] = {
    ObjectNotFound: (404, "not_found"),
    CorruptObject: (500, "corrupt_data"),
    StoreFull: (507, "insufficient_storage"),
    StoreLocked: (503, "store_locked"),
}


def error_body(code: str, message: str, field: str | None = None) -> dict[str, Any]:
    return {"detail": {"code": code, "message": message, "field": field}}


def field_path(loc: Sequence[int | str]) -> str | None:
    """``("body", "model", "poly_degree")`` -> ``model.poly_degree``; ``logs, 2`` -> ``logs[2]``."""
    parts = list(loc)
    if parts and parts[0] in _LOCATIONS:
        parts = parts[1:]
    out = ""
    for k, p in enumerate(parts):
        if k > 0 and isinstance(parts[k - 1], int) and p in _UNION_TAGS:
            continue  # the union member's tag, not a field the caller wrote
        if isinstance(p, int):
            out += f"[{p}]"
        elif str(p).startswith(("function-", "union[", "json-or-python")):
            continue  # pydantic's internal validator names, meaningless to a caller
        else:
            out += f".{p}" if out else str(p)
    return out or None


async def koopnav_error_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, KoopnavError)
    headers = {}
    if isinstance(exc, LimitExceeded):
        headers["Retry-After"] = str(exc.retry_after)
    if exc.status_code >= 500:
        log.error("%s %s -> %s: %s", request.method, request.url.path, exc.code, exc.message)
    return JSONResponse(
        error_body(exc.code, exc.message, exc.field), status_code=exc.status_code, headers=headers
    )


async def store_error_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StoreError)
    status, code = next(
        (v for cls, v in STORE_ERRORS.items() if isinstance(exc, cls)), (500, "store_error")
    )
    if status >= 500:
        log.error("%s %s -> %s: %s", request.method, request.url.path, code, exc.message)
    return JSONResponse(error_body(code, exc.message, exc.field), status_code=status)


async def validation_error_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    errors = list(exc.errors())
    first = errors[0] if errors else {"loc": (), "msg": "invalid request"}
    field = field_path(first.get("loc", ())) or "body"
    msg = str(first.get("msg", "invalid value"))
    if first.get("type") == "json_invalid":
        # FastAPI puts the character offset in loc (("body", 11)); that is not a field name.
        pos = next((p for p in first.get("loc", ()) if isinstance(p, int)), None)
        field = "body"
        msg = "the body is not valid JSON" + (f" (error at character {pos})" if pos else "")
    message = f"{field}: {msg}" if field else msg
    if len(errors) > 1:
        message += f" (and {len(errors) - 1} more problem(s))"
    return JSONResponse(error_body("invalid_input", message, field), status_code=422)


async def http_error_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    if exc.status_code == 400:
        # Starlette's answer to a body it cannot parse (a broken multipart form): the same
        # 422 as any other unreadable body, so the API has one documented status for it.
        return JSONResponse(error_body("invalid_input", f"body: {exc.detail}", "body"),
                            status_code=422)
    code = {404: "not_found", 405: "method_not_allowed"}.get(exc.status_code, "http_error")
    headers = dict(getattr(exc, "headers", None) or {})
    if exc.status_code == 405:
        # Starlette lists the methods of the first route matching the path only; a path served
        # by several routes (GET and DELETE /v1/logs/{id}) must list all of them.
        headers["Allow"] = ", ".join(allowed_methods(request))
    return JSONResponse(
        error_body(code, str(exc.detail)), status_code=exc.status_code, headers=headers
    )


def allowed_methods(request: Request) -> list[str]:
    """Every method some route of the app serves at the request's path."""
    scope = {**request.scope, "method": "GET"}
    methods: set[str] = set()
    for route in request.app.router.routes:
        match, _ = route.matches(scope)
        if match is not Match.NONE:
            methods |= set(getattr(route, "methods", None) or ())
    return sorted(methods)


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(KoopnavError, koopnav_error_handler)
    app.add_exception_handler(StoreError, store_error_handler)
    app.add_exception_handler(RequestValidationError, validation_error_handler)
    app.add_exception_handler(StarletteHTTPException, http_error_handler)
    # No handler for Exception here: Starlette would answer and then re-raise, and uvicorn
    # closes the connection on a raised exception. service.api.middleware.CatchAll answers
    # unexpected errors with a 500 that leaves the connection usable.
