"""OpenAPI document tweaks that FastAPI cannot infer.

* ``FitBody`` (and the models it uses) is parsed by hand in ``routes/fits.py`` because the
  endpoint takes JSON *or* multipart; its schema is added to the components here.
* Our 422 body is :class:`ErrorBody`, not FastAPI's default ``HTTPValidationError``: every
  reference is rewritten so the document describes what the server really sends.
* Every status the server can send is documented on every operation that can send it (auth
  401/403, 408/413/422 for bodies, 429, 500, 503, 507 for writes), so a generated client
  knows them, and ``bearerAuth`` is declared as the security scheme of every operation except
  ``/healthz``.
* Links tie the operations together (an uploaded log's id to GET/DELETE ``/v1/logs/{log_id}``,
  a job id to ``/v1/jobs/{job_id}``, a session id to its step/get/delete), for clients and for
  schemathesis' stateful phase.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from pydantic import BaseModel

from service.api.schemas import ErrorBody, FitBody

EXTRA_MODELS: tuple[type[BaseModel], ...] = (FitBody, ErrorBody)
_DEFAULT_422 = "#/components/schemas/HTTPValidationError"
_ERROR = {"content": {"application/json": {"schema": {"$ref": "#/components/schemas/ErrorBody"}}}}
PUBLIC_OPERATIONS = frozenset({("/healthz", "get")})

#: status -> description, added to every operation (``_ALL``), to those with a request body
#: (``_BODY``) and to those that write to the store or queue work (``_WRITES``)
_ALL = {
    500: "internal error, or a stored object failing its checksum (`corrupt_data`)",
    503: "the server is overloaded (every connection busy; see Retry-After) or a solver failed",
}
_AUTH = {
    401: "no bearer token (when auth is on; `WWW-Authenticate: Bearer`)",
    403: "the bearer token is not valid",
}
_BODY = {
    408: "the request body stalled (KOOPNAV_BODY_TIMEOUT_S)",
    413: "the body exceeds KOOPNAV_MAX_JSON_BYTES (JSON) or KOOPNAV_MAX_UPLOAD_BYTES (uploads)",
    422: "bad input; `field` names it",
}
_WRITES = {
    429: "a cap is reached (job queue, sessions, uploads parsed at once); see Retry-After",
    507: "the store's disk is full; nothing was stored (retry once space is freed)",
}
#: (path, method) of the operations that store or queue something
_WRITE_OPS = frozenset({("/v1/logs", "post"), ("/v1/fits", "post"), ("/v1/sweeps", "post"),
                        ("/v1/sessions", "post")})
#: (path, method, status) -> {link name: (target path, target method, {param: expression})}
_LINKS: dict[tuple[str, str, str], dict[str, tuple[str, str, dict[str, str]]]] = {
    ("/v1/logs", "post", "201"): {
        "GetLog": ("/v1/logs/{log_id}", "get", {"log_id": "$response.body#/id"}),
        "DeleteLog": ("/v1/logs/{log_id}", "delete", {"log_id": "$response.body#/id"}),
    },
    **{(path, "post", "202"): {
        "GetJob": ("/v1/jobs/{job_id}", "get", {"job_id": "$response.body#/job_id"}),
        "CancelJob": ("/v1/jobs/{job_id}/cancel", "post", {"job_id": "$response.body#/job_id"}),
        "DeleteJob": ("/v1/jobs/{job_id}", "delete", {"job_id": "$response.body#/job_id"}),
    } for path in ("/v1/fits", "/v1/sweeps")},
    ("/v1/sessions", "post", "201"): {
        "StepSession": ("/v1/sessions/{session_id}/step", "post",
                        {"session_id": "$response.body#/id"}),
        "GetSession": ("/v1/sessions/{session_id}", "get", {"session_id": "$response.body#/id"}),
        "DeleteSession": ("/v1/sessions/{session_id}", "delete",
                          {"session_id": "$response.body#/id"}),
    },
}


def _add_responses(doc: dict[str, Any]) -> None:
    """Document every status each operation can answer with, in the one error format."""
    for path, item in doc.get("paths", {}).items():
        for method, op in item.items():
            codes = dict(_ALL)
            if (path, method) not in PUBLIC_OPERATIONS:
                codes.update(_AUTH)
                op["security"] = [{"bearerAuth": []}]
            else:
                op["security"] = []
            if "requestBody" in op:
                codes.update(_BODY)
            if (path, method) in _WRITE_OPS:
                codes.update(_WRITES)
            responses = op.setdefault("responses", {})
            for code, text in codes.items():
                responses.setdefault(str(code), {"description": text, **_ERROR})


def _add_links(doc: dict[str, Any]) -> None:
    op_ids = {(path, method): op["operationId"] for path, item in doc.get("paths", {}).items()
              for method, op in item.items() if "operationId" in op}
    for (path, method, code), links in _LINKS.items():
        response = doc["paths"][path][method]["responses"][code]
        response["links"] = {
            name: {"operationId": op_ids[(target, tmethod)], "parameters": params}
            for name, (target, tmethod, params) in links.items()
        }


def _rewrite_refs(node: Any, old: str, new: str) -> Any:
    if isinstance(node, dict):
        return {
            k: (new if k == "$ref" and v == old else _rewrite_refs(v, old, new))
            for k, v in node.items()
        }
    if isinstance(node, list):
        return [_rewrite_refs(v, old, new) for v in node]
    return node


def install_openapi(app: FastAPI) -> None:
    """Replace ``app.openapi`` with a cached generator that applies the tweaks above."""

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is not None:
            return app.openapi_schema
        doc = get_openapi(
            title=app.title,
            version=app.version,
            description=app.description,
            routes=app.routes,
        )
        schemas = doc.setdefault("components", {}).setdefault("schemas", {})
        for model in EXTRA_MODELS:
            js = model.model_json_schema(ref_template="#/components/schemas/{model}")
            for name, sub in js.pop("$defs", {}).items():
                schemas.setdefault(name, sub)
            schemas.setdefault(model.__name__, js)
        doc = {k: _rewrite_refs(v, _DEFAULT_422, "#/components/schemas/ErrorBody")
               for k, v in doc.items()}
        for name in ("HTTPValidationError", "ValidationError"):
            doc["components"]["schemas"].pop(name, None)
        doc["components"]["securitySchemes"] = {"bearerAuth": {
            "type": "http", "scheme": "bearer",
            "description": "one of the tokens in KOOPNAV_TOKEN; only enforced when it is set "
                           "(docs/security.md)"}}
        doc["security"] = [{"bearerAuth": []}]
        _add_responses(doc)
        _add_links(doc)
        app.openapi_schema = doc
        return doc

    # FastAPI's documented way to customise the document is to replace the method
    app.openapi = openapi  # type: ignore[method-assign]
