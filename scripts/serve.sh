#!/usr/bin/env bash
# Set up koopnav in .venv (first run only) and start the service.
# Usage: scripts/serve.sh [--host 127.0.0.1] [--port 8000] [--store ./koopnav-store]
set -euo pipefail
cd "$(dirname "$0")/.."

VENV="${KOOPNAV_VENV:-.venv}"
if [ ! -x "$VENV/bin/koopnav-service" ]; then
    [ -x "$VENV/bin/python" ] || "${PYTHON:-python3.11}" -m venv "$VENV"
    # mlp: torch, so that MLP baselines and sweeps can be fitted by the workers
    "$VENV/bin/pip" install -e '.[mlp]'
fi

exec "$VENV/bin/koopnav-service" "$@"
