"""The store's own exceptions (it imports nothing of the service).

The service maps them to HTTP in one place (``service/api/errors.py``: ``ObjectNotFound`` ->
404 ``not_found``, ``CorruptObject`` -> 500 ``corrupt_data``), the job workers report their
message verbatim. ``field`` is always ``"id"``: the id the caller asked for is what is wrong.
"""

from __future__ import annotations


class StoreError(Exception):
    """Base of every error the store raises on purpose."""

    def __init__(self, message: str, *, field: str | None = "id") -> None:
        super().__init__(message)
        self.message = message
        self.field = field


class ObjectNotFound(StoreError):
    """No log, model or job with this id (or the id is malformed: it cannot exist)."""


class CorruptObject(StoreError):
    """A stored object failed its checksum, lost a payload or cannot be decoded."""


class StoreFull(StoreError):
    """The disk under the store is full (ENOSPC / EDQUOT): nothing was written (HTTP 507).

    Recoverable: once space is freed the same write succeeds; ``field`` is None (the request
    is fine, the server's disk is not).
    """

    def __init__(self, message: str) -> None:
        super().__init__(message, field=None)


class StoreLocked(StoreError):
    """Another server process owns the store (its exclusive owner lock is held)."""

    def __init__(self, message: str) -> None:
        super().__init__(message, field="store")
