#!/usr/bin/env bash
# Lint, type-check and test koopnav. Uses the venv in $KOOPNAV_VENV (default .venv) and makes
# sure it holds the dev extra first (whatever created it: scripts/demo.sh or serve.sh install
# less), saying what it installs. Extra arguments go to pytest.
set -euo pipefail
source "$(dirname "$0")/setup-venv.sh"
koopnav_assets_absolute
cd "$(dirname "$0")/.."
koopnav_venv scripts/test.sh dev

"$VENV/bin/ruff" check .
# the type checker (settings in pyproject.toml: strict for service/ and models_store/)
"$VENV/bin/mypy" service models_store sim_client tests benchmarks scripts
"$VENV/bin/python" -m pytest -q "$@"
