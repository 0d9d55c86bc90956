"""On-disk store of logs, models and jobs: atomic writes, sha256 checksums, restart-safe.

Pure Python + numpy (no web framework): both the HTTP process and the fit worker processes use it.
"""

from models_store.store import Listing, Store, new_id, validate_id

__all__ = ["Listing", "Store", "new_id", "validate_id"]
