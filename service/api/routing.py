"""JSON bodies parsed off the event loop, with one error for every way JSON can be bad.

FastAPI reads and ``json.loads`` a request body on the event loop, even for a sync route: a
large body then stalls every other request (``/healthz`` included) while it parses, and a
deeply nested one raises ``RecursionError``, which FastAPI answers with an undocumented 400.
:class:`JSONRoute` parses the body in a worker thread first (bodies up to
:data:`INLINE_JSON_BYTES` on the loop: the hop costs more), with :func:`parse_json`, and hands
the result to FastAPI (Starlette's ``Request.json()`` returns a body parsed once); routes that
read their body by hand (``routes/fits.py``) call :func:`parse_json` the same way.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Coroutine
from typing import Any

from fastapi import Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.routing import APIRoute

from service.errors import InvalidInput

#: bodies up to this size are parsed on the event loop (well under a millisecond even for
#: the worst case, a body nested to the recursion limit)
INLINE_JSON_BYTES = 16 * 1024


def parse_json(raw: bytes | str, field: str = "body") -> Any:
    """``json.loads`` with InvalidInput (422, naming ``field``) for anything it cannot read."""
    try:
        return json.loads(raw)
    except RecursionError:
        raise InvalidInput(f"the {field} nests too deeply to be parsed", field=field) from None
    except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError
        raise InvalidInput(f"the {field} is not valid JSON: {exc}", field=field) from None


class JSONRoute(APIRoute):
    """An ``APIRoute`` whose JSON body is parsed in the thread pool (see the module doc)."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def route_handler(request: Request) -> Response:
            ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
            is_json = ctype in ("application/json", "") or ctype.endswith("+json")
            if request.method in ("POST", "PUT", "PATCH") and is_json:
                raw = await request.body()
                if raw:
                    # Starlette's Request.json() returns this instead of parsing again.
                    # A small body parses in microseconds, less than the hop to a worker
                    # thread and back costs (issue 16: a session step is ~100 bytes).
                    request._json = (parse_json(raw) if len(raw) <= INLINE_JSON_BYTES
                                     else await run_in_threadpool(parse_json, raw))
            return await handler(request)

        return route_handler
