#!/usr/bin/env bash
# Start the service (what a robot laptop talks to). Makes sure the venv ($KOOPNAV_VENV, default
# .venv) holds the mpc extra first (the QP solvers and CasADi/IPOPT, no torch), saying what it
# installs. MLP baselines need torch in the fit workers: KOOPNAV_SERVE_EXTRAS=mpc,mlp.
# Usage: scripts/serve.sh [--host 127.0.0.1] [--port 8000] [--store ./koopnav-store]
set -euo pipefail
source "$(dirname "$0")/setup-venv.sh"
cd "$(dirname "$0")/.."
koopnav_venv scripts/serve.sh "${KOOPNAV_SERVE_EXTRAS:-mpc}"

exec "$VENV/bin/koopnav-service" "$@"
