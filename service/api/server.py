"""Run the app under uvicorn with connection limits that hold against idle and slow clients.

uvicorn alone never closes a connection that opened and sent nothing (its keep-alive timer
starts only after a first response), lets a client take minutes to send its request head, and
has no connection cap short of ``limit_concurrency``, which answers 503 to newcomers while
idle connections keep their slots. Six hundred silent connections (past a 512 fd limit) took
``/healthz`` down. The protocol built by :func:`guarded_protocol` adds, per connection:

* a **head timeout**: a connection must deliver a complete request head within
  ``header_timeout_s`` of opening or of its previous response, or it is closed (this runs
  below auth, so it holds for clients without a token too);
* a **connection cap with idle eviction**: above ``max_connections`` open connections, the
  longest-idle one (no request in flight) is closed to make room, as nginx does with its
  keep-alive connections; only when every connection is busy is the newcomer answered 503.

Successful session steps are not written to uvicorn's access log below ``--log-level debug``
(:class:`QuietSteps`): a robot steps at 10 Hz, so sixty sessions would write 600 lines a second,
which buries the server's own warnings and trips journald's default rate limit (10,000
messages per 30 s per service, RateLimitBurst), after which journald drops *every* message
of the service, warnings included, for the rest of the interval. A step that fails (4xx, 5xx)
is still logged; ``GET /v1/sessions/{id}`` counts a session's steps.

``serve`` also raises the soft file-descriptor limit to the hard one and keeps the cap below
it, and sets uvicorn's keep-alive timeout and graceful-shutdown timeout (a slow client can hold
a SIGTERMed server for at most ``shutdown_timeout_s``).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import resource
import time
from typing import Any

from fastapi import FastAPI

from service.core.config import Settings

log = logging.getLogger("koopnav.server")

#: file descriptors kept free for the store, the workers' pipes, logs and the listener
FD_RESERVE = 64

_BUSY = json.dumps({"detail": {"code": "overloaded", "message": "every connection of the server "
                               "has a request in flight; retry shortly", "field": None}}).encode()
_BUSY_RESPONSE = (b"HTTP/1.1 503 Service Unavailable\r\ncontent-type: application/json\r\n"
                  b"retry-after: 1\r\nconnection: close\r\ncontent-length: "
                  + str(len(_BUSY)).encode() + b"\r\n\r\n" + _BUSY)


class QuietSteps(logging.Filter):
    """Drops uvicorn's access-log records of successful ``POST /v1/sessions/{id}/step``
    (module doc). uvicorn logs each request as ``(client, method, path, http version,
    status)`` in ``record.args``."""

    def filter(self, record: logging.LogRecord) -> bool:
        args = record.args
        if not isinstance(args, tuple) or len(args) != 5:
            return True
        _, method, path, _, status = args
        if method != "POST" or not isinstance(path, str) or not isinstance(status, int):
            return True
        parts = path.split("?", 1)[0].split("/")  # ["", "v1", "sessions", id, "step"]
        step = len(parts) == 5 and parts[1:3] == ["v1", "sessions"] and parts[4] == "step"
        return not (step and 200 <= status < 300)


def quiet_steps(log_level: str) -> None:
    """Attach :class:`QuietSteps` to uvicorn's access logger unless ``log_level`` is debug
    (or lower); idempotent."""
    logger = logging.getLogger("uvicorn.access")
    if logging.getLevelName(log_level.upper()) == logging.DEBUG or any(
            isinstance(f, QuietSteps) for f in logger.filters):
        return
    logger.addFilter(QuietSteps())


def connection_cap(wanted: int) -> int:
    """``wanted``, lowered to fit the process's file-descriptor limit (raised to its hard
    limit first, which needs no privilege)."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard == resource.RLIM_INFINITY or hard > soft:
        with contextlib.suppress(ValueError, OSError):
            target = hard if hard != resource.RLIM_INFINITY else max(soft, 65536)
            resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
            soft = target
    return max(4, min(wanted, soft - FD_RESERVE))


def guarded_protocol(header_timeout_s: float, max_connections: int) -> type[asyncio.Protocol]:
    """uvicorn's httptools protocol with a head timeout and idle eviction (module doc).

    Long because it is a class factory: the body is the subclass, whose methods are short.
    """
    from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

    class GuardedProtocol(HttpToolsProtocol):
        _head_timer: asyncio.TimerHandle | None = None
        _idle_since: float = 0.0
        _in_head: bool = False

        def _idle(self) -> bool:
            busy = self.cycle is not None and not self.cycle.response_complete
            return not busy and not self._in_head

        def _arm(self) -> None:
            self._disarm()
            self._idle_since = time.monotonic()
            self._head_timer = self.loop.call_later(header_timeout_s, self._head_timeout)

        def _disarm(self) -> None:
            if self._head_timer is not None:
                self._head_timer.cancel()
                self._head_timer = None

        def _head_timeout(self) -> None:
            self._head_timer = None
            busy = self.cycle is not None and not self.cycle.response_complete
            if not busy and not self.transport.is_closing():
                self.transport.close()  # silent or too slow: no complete head in time

        def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
            super().connection_made(transport)
            self._arm()
            if len(self.connections) <= max_connections:
                return
            idle = [c for c in self.connections
                    if c is not self and isinstance(c, GuardedProtocol) and c._idle()]
            if idle:
                oldest = min(idle, key=lambda c: c._idle_since)
                oldest.transport.close()
                return
            self._disarm()
            transport.write(_BUSY_RESPONSE)
            transport.close()

        def connection_lost(self, exc: Exception | None) -> None:
            self._disarm()
            super().connection_lost(exc)

        def on_message_begin(self) -> None:
            self._in_head = True
            super().on_message_begin()

        def on_headers_complete(self) -> None:
            self._in_head = False
            self._disarm()
            super().on_headers_complete()

        def on_response_complete(self) -> None:
            super().on_response_complete()
            if not self.transport.is_closing():
                self._arm()

    return GuardedProtocol


def uvicorn_config(app: FastAPI, settings: Settings, log_level: str = "info") -> Any:
    """The ``uvicorn.Config`` koopnav runs with (every limit from ``settings``)."""
    import uvicorn

    cap = connection_cap(settings.max_connections)
    config = uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        log_level=log_level,
        http=guarded_protocol(settings.header_timeout_s, cap),
        timeout_keep_alive=max(1, round(settings.keepalive_timeout_s)),
        timeout_graceful_shutdown=max(0, round(settings.shutdown_timeout_s)),
        # Tasks beyond this are refused with 503 by uvicorn itself: a backstop behind the
        # per-connection cap above (requests are pipelined at most one per connection).
        limit_concurrency=cap + FD_RESERVE // 2,
    )
    quiet_steps(log_level)  # after Config(): its dictConfig (re)creates uvicorn's loggers
    return config


def serve(app: FastAPI, settings: Settings, log_level: str = "info") -> None:
    """Run ``app`` until SIGTERM / SIGINT."""
    import uvicorn

    config = uvicorn_config(app, settings, log_level)
    log.info("connection cap %s, keep-alive %ss, head timeout %ss",
             config.limit_concurrency, config.timeout_keep_alive, settings.header_timeout_s)
    uvicorn.Server(config).run()
