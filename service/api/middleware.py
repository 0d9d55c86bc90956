"""Pure ASGI middlewares: request body limits (size and pace) and the last-resort 500.

Both work below FastAPI, on the raw ASGI messages, so they cover every route (and the ones
added later) without each route having to remember them.
"""

from __future__ import annotations

import asyncio
import json
import logging

from starlette.types import ASGIApp, Message, Receive, Scope, Send

log = logging.getLogger("koopnav.api")

#: the only content type whose body is spooled to disk (file uploads); every other body is
#: parsed in memory and gets the JSON limit
_UPLOAD_TYPE = b"multipart/form-data"


async def send_error(send: Send, status: int, code: str, message: str, field: str | None,
                     *, close: bool = False, headers: list[tuple[bytes, bytes]] | None = None
                     ) -> None:
    """Send a complete error response in the service's one error format."""
    body = json.dumps({"detail": {"code": code, "message": message, "field": field}}).encode()
    hdrs = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
            *(headers or [])]
    if close:
        hdrs.append((b"connection", b"close"))
    await send({"type": "http.response.start", "status": status, "headers": hdrs})
    await send({"type": "http.response.body", "body": body})


def _content_type(scope: Scope) -> bytes:
    for name, value in scope.get("headers", []):
        if name == b"content-type":
            return bytes(value.split(b";")[0].strip().lower())
    return b""


class BodySizeLimit:
    """413 when a request body exceeds its limit; 408 when it stalls.

    The limit is ``max_bytes`` for multipart file uploads (spooled to disk by the form parser)
    and ``max_json_bytes`` for every other body (JSON, parsed in memory). A declared
    ``Content-Length`` over the limit is refused before reading anything; a chunked body is
    counted as it arrives and cut off at the limit (the app sees a disconnect and its response is
    replaced by the 413), so no body is ever buffered beyond its limit. A body that pauses for
    longer than ``timeout_s`` between two chunks gets 408 and the connection is closed: a slow
    client cannot hold a worker thread and its half-read upload for ever.
    """

    def __init__(self, app: ASGIApp, max_bytes: int, max_json_bytes: int | None = None,
                 timeout_s: float | None = None) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.max_json_bytes = max_bytes if max_json_bytes is None else max_json_bytes
        self.timeout_s = timeout_s

    async def _reject(self, send: Send, limit: int, is_json: bool) -> None:
        what, setting, field = (
            ("JSON request body", "KOOPNAV_MAX_JSON_BYTES", "body") if is_json
            else ("request body (file upload)", "KOOPNAV_MAX_UPLOAD_BYTES", "file"))
        await send_error(send, 413, "payload_too_large",
                         f"{what} exceeds the limit of {limit} bytes ({setting})", field,
                         close=True)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        is_json = _content_type(scope) != _UPLOAD_TYPE
        limit = self.max_json_bytes if is_json else self.max_bytes
        for name, value in scope.get("headers", []):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = 0
                if declared > limit:
                    await self._reject(send, limit, is_json)
                    return
        received = 0
        failure: str | None = None  # "size" | "timeout"
        started = False
        body_done = False

        async def limited_receive() -> Message:
            nonlocal received, failure, body_done
            if failure is not None:
                return {"type": "http.disconnect"}
            if body_done:  # e.g. waiting for a disconnect: not a stalled body
                return await receive()
            try:
                message = await asyncio.wait_for(receive(), self.timeout_s)
            except TimeoutError:
                failure = "timeout"
                return {"type": "http.disconnect"}
            if message["type"] == "http.request":
                body_done = not message.get("more_body", False)
                received += len(message.get("body", b""))
                if received > limit:
                    failure = "size"
                    return {"type": "http.disconnect"}
            return message

        async def guarded_send(message: Message) -> None:
            nonlocal started
            if failure is None:
                started = started or message["type"] == "http.response.start"
                await send(message)

        try:
            await self.app(scope, limited_receive, guarded_send)
        except Exception:
            if failure is None:
                raise
        if failure is None or started:
            return
        if failure == "size":
            await self._reject(send, limit, is_json)
        else:
            await send_error(send, 408, "request_timeout",
                             f"the request body stalled for more than {self.timeout_s:g} s "
                             "(KOOPNAV_BODY_TIMEOUT_S)", "body", close=True)


class CatchAll:
    """The last resort: an unexpected exception becomes a generic 500 *and ends there*.

    Starlette's own 500 handler re-raises after answering, and uvicorn then closes the
    connection, so the client's next request on that keep-alive connection was reset. Caught
    here, the 500 is a normal response and the connection stays usable. If the response had
    already started, it cannot be replaced: then the exception goes on and the connection is
    closed, the only honest end of a half-sent response.
    """

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False

        async def tracking_send(message: Message) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, receive, tracking_send)
        except Exception:
            log.exception("unhandled error on %s %s", scope.get("method"), scope.get("path"))
            if started:
                raise
            await send_error(send, 500, "internal_error",
                             "internal server error; see the server log", None)
