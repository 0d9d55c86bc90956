#!/usr/bin/env bash
# Run the end-to-end demo: start the service, collect G1 data in MuJoCo, fit the paper's
# Koopman model and the structured model, drive the robot through corridor_70 and maze_90, write
# a report (default ./demo-report). Makes sure the venv ($KOOPNAV_VENV, default .venv) holds the
# sim and mpc extras first, saying what it installs.
# Needs the G1 assets: KOOPNAV_G1_ASSETS=DIR, or `koopnav-sim assets fetch` (docs/sim_client.md).
# Usage: scripts/demo.sh [--out DIR] [--server URL] [...]   (koopnav-sim demo --help)
set -euo pipefail
source "$(dirname "$0")/setup-venv.sh"
koopnav_assets_absolute
cd "$(dirname "$0")/.."
koopnav_venv scripts/demo.sh sim,mpc

exec "$VENV/bin/koopnav-sim" demo "$@"
