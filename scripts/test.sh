#!/usr/bin/env bash
# Lint, type-check and test koopnav. Uses the venv in $KOOPNAV_VENV (default .venv); creates it and
# installs the package with its dev extra when it does not exist yet (a newcomer's first run).
set -euo pipefail
cd "$(dirname "$0")/.."

VENV="${KOOPNAV_VENV:-.venv}"
if [ ! -x "$VENV/bin/python" ]; then
    "${PYTHON:-python3.11}" -m venv "$VENV"
    "$VENV/bin/pip" install -e '.[dev]'
fi

"$VENV/bin/ruff" check .
# the type checker (settings in pyproject.toml: strict for service/ and models_store/)
"$VENV/bin/mypy" service models_store sim_client tests benchmarks scripts
"$VENV/bin/python" -m pytest -q "$@"
