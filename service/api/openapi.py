"""OpenAPI document tweaks that FastAPI cannot infer.

* ``FitBody`` (and the models it uses) is parsed by hand in ``routes/fits.py`` because the
  endpoint takes JSON *or* multipart; its schema is added to the components here.
* Our 422 body is :class:`ErrorBody`, not FastAPI's default ``HTTPValidationError``: every
  reference is rewritten so the document describes what the server really sends.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from pydantic import BaseModel

from service.api.schemas import ErrorBody, FitBody

EXTRA_MODELS: tuple[type[BaseModel], ...] = (FitBody, ErrorBody)
_DEFAULT_422 = "#/components/schemas/HTTPValidationError"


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
        app.openapi_schema = doc
        return doc

    # FastAPI's documented way to customise the document is to replace the method
    app.openapi = openapi  # type: ignore[method-assign]
