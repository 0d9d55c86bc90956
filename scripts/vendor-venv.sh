#!/usr/bin/env bash
# The vendors' own Python stacks, for the relay's conformance tests (docs/relay.md, "Verified
# against the vendors' code"): a Python 3.10 venv with Unitree's SDK on its pinned Cyclone DDS
# and LCM (which ships lcm-gen).
#
#   scripts/vendor-venv.sh        # creates/updates $KOOPNAV_VENDOR_VENV (default .venv-vendor)
#
# Why 3.10: unitree-sdk2 1.0.1 requires cyclonedds==0.10.2, whose wheels stop at Python 3.10;
# that is the Cyclone the robot's services run (its XTypes type ids equal those in Unitree's C++
# SDK headers). The interpreter is $KOOPNAV_PYTHON310, else python3.10 on PATH, else pyenv's.
# The tests find the venv through $KOOPNAV_VENDOR_VENV or at .venv-vendor and skip, saying why,
# where it is missing; with KOOPNAV_REQUIRE_VENDOR=1 (.ci/run sets it) they fail instead.
# A stamp file records the pinned set, so a second run installs nothing.
set -euo pipefail
cd "$(dirname "$0")/.."

VENV="${KOOPNAV_VENDOR_VENV:-.venv-vendor}"
PINS=(unitree-sdk2==1.0.1 cyclonedds==0.10.2 lcm==1.5.3)
stamp="$VENV/.koopnav-vendor"

find_python310() {
    local p
    # each candidate must really run 3.10: a pyenv shim exists even where 3.10 is not selected
    for p in ${KOOPNAV_PYTHON310:-} "$(command -v python3.10 || true)" \
             "${PYENV_ROOT:-$HOME/.pyenv}"/versions/3.10.*/bin/python3.10 \
             /root/.pyenv/versions/3.10.*/bin/python3.10; do
        if [ -n "$p" ] && [ -x "$p" ] && "$p" -c 'import sys; assert sys.version_info[:2] == (3, 10)' \
                2>/dev/null; then
            echo "$p"; return 0
        fi
    done
    return 1
}

if [ -x "$VENV/bin/python" ] && [ "$(cat "$stamp" 2>/dev/null)" = "${PINS[*]}" ]; then
    exit 0
fi
if ! py="$(find_python310)"; then
    echo "vendor-venv: no Python 3.10 found (set KOOPNAV_PYTHON310, or install it with pyenv);" \
         "the vendor conformance tests will skip" >&2
    exit 1
fi
echo "vendor-venv: creating $VENV with $py: pip install ${PINS[*]}" >&2
rm -rf "$VENV"
"$py" -m venv "$VENV"
"$VENV/bin/pip" install -q "${PINS[@]}"
echo "${PINS[*]}" >"$stamp"
