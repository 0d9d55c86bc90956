#!/usr/bin/env bash
# Set up koopnav in .venv (first run only) and run the end-to-end demo: start the service,
# collect G1 data in MuJoCo, fit the paper's Koopman model and the structured model, drive the
# robot through corridor_70 and maze_90, write a report (default ./demo-report).
# Needs the G1 assets: KOOPNAV_G1_ASSETS=DIR, or `koopnav-sim assets fetch` (docs/sim_client.md).
# Usage: scripts/demo.sh [--out DIR] [--server URL] [...]   (koopnav-sim demo --help)
set -euo pipefail
cd "$(dirname "$0")/.."

VENV="${KOOPNAV_VENV:-.venv}"
if [ ! -x "$VENV/bin/koopnav-sim" ] || ! "$VENV/bin/python" -c "import mujoco, torch, daqp" 2>/dev/null; then
    [ -x "$VENV/bin/python" ] || "${PYTHON:-python3.11}" -m venv "$VENV"
    "$VENV/bin/pip" install -e '.[sim,mpc]'
fi

exec "$VENV/bin/koopnav-sim" demo "$@"
