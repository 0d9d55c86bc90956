"""On-disk store of logs, models and jobs: atomic writes, sha256 checksums, restart-safe.

Pure Python + numpy, no web framework and nothing of the service: plain data in and out (dicts
of arrays, JSON-able dicts, bytes) and its own errors (:mod:`models_store.errors`). Both the
HTTP process and the fit worker processes use it.
"""

from models_store.errors import CorruptObject, ObjectNotFound, StoreError, StoreFull, StoreLocked
from models_store.store import (
    ACTIVE_STATUSES,
    JOB_STATUSES,
    JOB_TRANSITIONS,
    TERMINAL_STATUSES,
    Arrays,
    Listing,
    Store,
    new_id,
    validate_id,
)

__all__ = [
    "ACTIVE_STATUSES",
    "JOB_STATUSES",
    "JOB_TRANSITIONS",
    "TERMINAL_STATUSES",
    "Arrays",
    "CorruptObject",
    "Listing",
    "ObjectNotFound",
    "Store",
    "StoreError",
    "StoreFull",
    "StoreLocked",
    "new_id",
    "validate_id",
]
