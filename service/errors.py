"""The one exception hierarchy of koopnav.

Pure modules raise these; `service.api.errors` maps each class to an HTTP status code in one
place. No library or solver exception is allowed to cross the HTTP boundary unmapped.
"""

from __future__ import annotations


class KoopnavError(Exception):
    """Base of every error koopnav raises on purpose.

    ``field`` names the offending input (a JSON field, a CSV column, ``row 17``) so that the
    HTTP layer can tell the caller exactly what to fix.
    """

    status_code: int = 500
    code: str = "internal_error"

    def __init__(self, message: str, *, field: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.field = field

    def to_dict(self) -> dict[str, str | None]:
        return {"code": self.code, "message": self.message, "field": self.field}


class InvalidInput(KoopnavError):
    """The request or an uploaded file is malformed or inconsistent (HTTP 422)."""

    status_code = 422
    code = "invalid_input"


class LogFormatError(InvalidInput):
    """An uploaded trajectory log cannot be used (missing column, NaN, bad timing, ...)."""

    code = "invalid_log"


class DatasetError(InvalidInput):
    """The logs are valid but cannot form the requested dataset (too short, bad dt, ...)."""

    code = "invalid_dataset"


class PlanningError(InvalidInput):
    """No collision-free path: start/goal blocked or outside the map, or the goal unreachable.

    ``field`` names the culprit (``start``, ``goal``); HTTP 422 like any other bad input.
    """

    code = "no_path"


class UnsupportedContentType(InvalidInput):
    """A request body of another content type than the operation takes (HTTP 415); ``field``
    is ``content-type`` and the message names the operation that takes it."""

    status_code = 415
    code = "unsupported_media_type"


class NotFound(KoopnavError):
    """A log, model or job id that is not in the store (HTTP 404)."""

    status_code = 404
    code = "not_found"


class Conflict(KoopnavError):
    """The request conflicts with the stored state (HTTP 409)."""

    status_code = 409
    code = "conflict"


class LimitExceeded(KoopnavError):
    """A configured cap (jobs, sessions, lift dimension...) is reached (HTTP 429)."""

    status_code = 429
    code = "limit_exceeded"

    def __init__(self, message: str, *, field: str | None = None, retry_after: int = 5) -> None:
        super().__init__(message, field=field)
        self.retry_after = retry_after


class FitError(KoopnavError):
    """A fit failed for a numerical reason (singular data, non-finite result)."""

    status_code = 422
    code = "fit_failed"


class CorruptData(KoopnavError):
    """A stored object failed its checksum or could not be decoded (HTTP 500, reported per item)."""

    status_code = 500
    code = "corrupt_data"


class SolverError(KoopnavError):
    """A numerical solver failed in a way that could not be turned into a safe answer."""

    status_code = 503
    code = "solver_error"


class Unavailable(KoopnavError):
    """A shared backend (Redis in cluster mode) cannot be reached or answered too late; the
    request did nothing and can be retried (HTTP 503)."""

    status_code = 503
    code = "unavailable"
