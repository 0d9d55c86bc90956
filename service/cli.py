"""``koopnav-service --host H --port P --store DIR``: run the service under uvicorn
(``service.api.server``: connection limits, timeouts, graceful shutdown)."""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Sequence

from pydantic import ValidationError

from models_store import Store, StoreLocked
from service.api.server import serve
from service.core.config import Settings
from service.main import create_app


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="koopnav-service", description=__doc__)
    parser.add_argument("--host", default=None, help="bind address (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=None, help="port (default 8000)")
    parser.add_argument(
        "--store", default=None, help="store directory (default $KOOPNAV_STORE or ./koopnav-store)"
    )
    parser.add_argument("--log-level", default="info")
    args = parser.parse_args(argv)

    overrides = {k: v for k in ("host", "port", "store") if (v := getattr(args, k)) is not None}
    try:
        settings = Settings(**overrides)
    except ValidationError as exc:
        parser.error(str(exc))
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    os.makedirs(settings.store, exist_ok=True)
    # A clear one-line refusal when another server owns the store (the app's lifespan takes
    # the lock for real; this only spares the operator uvicorn's start-up traceback).
    probe = Store(settings.store)
    try:
        probe.acquire_owner(shared=bool(settings.redis_url))  # replicas share a store
    except StoreLocked as exc:
        print(f"koopnav-service: error: {exc.message}", file=sys.stderr)
        return 2
    probe.release_owner()
    serve(create_app(settings), settings, log_level=args.log_level)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
