# Sourced by scripts/test.sh, demo.sh and serve.sh (not run on its own).
#
#   koopnav_venv WHO EXTRAS
#
# makes sure the venv $KOOPNAV_VENV (default .venv) exists and holds koopnav, editable, with
# the pip extras EXTRAS (comma-separated, e.g. "dev" or "sim,mpc"), whatever ran before it: a
# venv another script made with other extras gets the missing ones, and says so. What each
# extra brings is recorded in $VENV/.koopnav-extras with the hash of pyproject.toml, so an
# edited pyproject.toml installs again. torch comes from pip's usual places (here: the local CPU
# wheel); on other machines set KOOPNAV_TORCH_INDEX=https://download.pytorch.org/whl/cpu to get
# the CPU build (~200 MB) instead of PyPI's CUDA one (several GB of nvidia packages).
#
# Also resolves KOOPNAV_G1_ASSETS to an absolute path once, before the script changes directory
# (a relative path given on the command line means relative to where it was typed).

koopnav_assets_absolute() {
    if [ -n "${KOOPNAV_G1_ASSETS:-}" ]; then
        KOOPNAV_G1_ASSETS="$(cd "$KOOPNAV_G1_ASSETS" 2>/dev/null && pwd || realpath -m "$KOOPNAV_G1_ASSETS")"
        export KOOPNAV_G1_ASSETS
    fi
}

koopnav_venv() {
    local who="$1" extras="$2"
    VENV="${KOOPNAV_VENV:-.venv}"
    local stamp="$VENV/.koopnav-extras" hash missing="" extra
    hash="$(sha256sum pyproject.toml | cut -c1-16)"
    if [ ! -x "$VENV/bin/python" ]; then
        echo "$who: creating the virtual environment $VENV (${PYTHON:-python3.11})" >&2
        "${PYTHON:-python3.11}" -m venv "$VENV"
    fi
    for extra in ${extras//,/ }; do
        grep -qx "$extra $hash" "$stamp" 2>/dev/null || missing="$missing${missing:+,}$extra"
    done
    # koopnav itself, installed editable from this checkout (not only importable from the cwd)
    if ! "$VENV/bin/python" - 2>/dev/null <<'PY'
import importlib.metadata as m, json, pathlib, sys
url = json.loads(m.distribution("koopnav").read_text("direct_url.json") or "{}").get("url", "")
sys.exit(0 if pathlib.Path(url.removeprefix("file://")).resolve() == pathlib.Path.cwd() else 1)
PY
    then
        missing="${missing:-$extras}"
    fi
    [ -z "$missing" ] && return 0
    echo "$who: installing koopnav into $VENV with the extras [$missing]:" \
         "pip install -e '.[$missing]' (first time for these extras; a minute or two)" >&2
    if [ -n "${KOOPNAV_TORCH_INDEX:-}" ] && needs_torch "$missing" \
            && ! "$VENV/bin/python" -c "import torch" 2>/dev/null; then
        local torch_req
        torch_req="$("$VENV/bin/python" -c 'import tomllib; d = tomllib.load(open("pyproject.toml", "rb")); print(next(r for r in d["project"]["optional-dependencies"]["sim"] if r.startswith("torch")))')"
        echo "$who: torch first, the CPU build: pip install '$torch_req' --index-url $KOOPNAV_TORCH_INDEX" >&2
        "$VENV/bin/pip" install "$torch_req" --index-url "$KOOPNAV_TORCH_INDEX"
    fi
    "$VENV/bin/pip" install -e ".[$missing]"
    for extra in ${missing//,/ }; do
        echo "$extra $hash" >>"$stamp"
    done
}

needs_torch() {
    case ",$1," in *,dev,*|*,sim,*|*,mlp,*) return 0 ;; esac
    return 1
}
