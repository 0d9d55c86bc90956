"""``koopnav-service --host H --port P --store DIR``: run the service under uvicorn
(``service.api.server``: connection limits, timeouts, graceful shutdown)."""

from __future__ import annotations

import argparse
import ipaddress
import logging
import os
import sys
from collections.abc import Sequence

from pydantic import ValidationError

from models_store import Store, StoreLocked
from service.api.server import serve
from service.core.config import Settings
from service.main import create_app


def _loopback(host: str) -> bool:
    """Whether ``host`` only listens on this machine (127.0.0.0/8, ::1, localhost)."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def build_parser() -> argparse.ArgumentParser:
    """The ``koopnav-service`` options; each default shown is the setting's (an unset option
    leaves the KOOPNAV_* environment variable, then that default, in force)."""
    fields = Settings.model_fields
    parser = argparse.ArgumentParser(
        prog="koopnav-service",
        description="Run the koopnav planning service (HTTP API and fit workers) under uvicorn. "
        "Every other setting is a KOOPNAV_* environment variable (service/core/config.py, "
        "docs/security.md).")
    parser.add_argument("--host", default=None, help="bind address (default: $KOOPNAV_HOST, "
                        f"else {fields['host'].default})")
    parser.add_argument("--port", type=int, default=None,
                        help=f"port (default: $KOOPNAV_PORT, else {fields['port'].default})")
    parser.add_argument("--store", default=None, help="store directory (default: "
                        f"$KOOPNAV_STORE, else {fields['store'].default} in the working "
                        "directory)")
    parser.add_argument("--log-level", default="info",
                        choices=["critical", "error", "warning", "info", "debug"],
                        help="server log level (default: info)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)

    overrides = {k: v for k in ("host", "port", "store") if (v := getattr(args, k)) is not None}
    try:
        settings = Settings(**overrides)
    except ValidationError as exc:
        parser.error(str(exc))
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    if not settings.tokens and not _loopback(settings.host):
        logging.getLogger("koopnav").warning(
            "listening on %s with auth off: anyone who reaches this port can upload, fit and "
            "drive; set KOOPNAV_TOKEN (docs/security.md) or bind 127.0.0.1", settings.host)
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
