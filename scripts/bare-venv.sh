#!/usr/bin/env bash
# A venv with `pip install .` and nothing else (no extra), for tests/service/test_bare_install.py:
# what a user gets from a plain `pip install koopnav` must fit models and answer /v1/mpc and
# sessions with the default solver (round 3: "a service with no solver installed is a defect").
#
#   scripts/bare-venv.sh          # creates/updates $KOOPNAV_BARE_VENV (default .venv-bare)
#
# The package is installed as a wheel (not editable), so the test runs what pip would ship;
# it is reinstalled on every run (a few seconds), the dependencies only when they change.
# Without the venv the test skips saying why; with KOOPNAV_REQUIRE_BARE=1 (.ci/run sets it) it
# fails instead.
set -euo pipefail
cd "$(dirname "$0")/.."

VENV="${KOOPNAV_BARE_VENV:-.venv-bare}"
PY="${KOOPNAV_PYTHON:-python3.11}"
command -v "$PY" >/dev/null || PY=python3
if [ ! -x "$VENV/bin/python" ]; then
    echo "bare-venv: creating $VENV with $PY: pip install . (no extras)" >&2
    "$PY" -m venv "$VENV"
fi
"$VENV/bin/pip" install -q --disable-pip-version-check . 2>&1 | grep -v "^WARNING: Location" >&2 || true
"$VENV/bin/python" -c "import service.main" # fails the script when the install is broken
