"""One Redis client per process, and Redis failures as koopnav errors.

redis-py's client holds a thread-safe connection pool (the sync routes run in a thread pool).
Every command has a timeout (``redis_timeout_s``): a Redis that hangs fails the request with
503 instead of holding a robot's step.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import TYPE_CHECKING

from service.errors import Unavailable

if TYPE_CHECKING:
    from redis import Redis

__all__ = ["connect", "unavailable"]


def connect(url: str, timeout_s: float = 2.0) -> Redis:
    """A client for ``url`` (``redis://host:port/db``); nothing is sent until first use."""
    import redis

    return redis.Redis.from_url(url, socket_timeout=timeout_s, socket_connect_timeout=timeout_s,
                                health_check_interval=30, retry_on_timeout=False)


@contextlib.contextmanager
def unavailable(what: str) -> Iterator[None]:
    """Turn redis-py's connection and timeout errors into :class:`Unavailable` (503)."""
    import redis

    try:
        yield
    except (redis.ConnectionError, redis.TimeoutError) as exc:
        raise Unavailable(f"{what}: the shared state (Redis) is unavailable "
                          f"({type(exc).__name__}); retry shortly") from None
