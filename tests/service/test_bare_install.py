"""A plain ``pip install koopnav`` (no extra) is a working service.

The server runs from ``scripts/bare-venv.sh``'s venv (the package installed as a wheel, from a
directory outside the repository, so nothing of the checkout is imported): logs upload, the
default model kind fits, and ``/v1/mpc`` and a session answer with the default solver without
the client naming one. Skips where the venv is missing, unless ``KOOPNAV_REQUIRE_BARE=1``
(``.ci/run``), which makes a missing venv a failure.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from service.mpc.problem import DEFAULT_SOLVER
from tests.helpers import ROOT, fit_over_http, spawn_server, stop_server

STATE0 = {"px": 0.0, "py": 0.0, "yaw": 0.0, "vx": 0.0, "vy": 0.0, "wz": 0.0, "phase": 0.0}


def _bare_python() -> Path:
    venv = Path(os.environ.get("KOOPNAV_BARE_VENV", ROOT / ".venv-bare"))
    py = venv / "bin" / "python"
    if not py.exists():
        why = f"no bare-install venv at {venv} (create it with scripts/bare-venv.sh)"
        if os.environ.get("KOOPNAV_REQUIRE_BARE") == "1":
            pytest.fail(why + "; KOOPNAV_REQUIRE_BARE=1")
        pytest.skip(why)
    return py


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[httpx.Client]:
    py = _bare_python()
    missing = subprocess.run(
        [str(py), "-c", "import importlib.util as u; print(*[m for m in ('osqp', 'casadi', "
         "'piqp', 'clarabel', 'torch', 'mujoco') if u.find_spec(m)])"],
        capture_output=True, text=True, check=True, cwd=tmp_path_factory.mktemp("cwd"))
    assert missing.stdout.strip() == "", f"not a bare install: {missing.stdout}"
    proc, base = spawn_server(tmp_path_factory.mktemp("store"), python=str(py),
                              cwd=tmp_path_factory.mktemp("run"))
    try:
        with httpx.Client(base_url=base, timeout=60) as c:
            yield c
    finally:
        stop_server(proc)


def test_the_bare_install_runs_the_installed_package(client: httpx.Client) -> None:
    r = client.get("/healthz")
    assert r.status_code == 200 and r.json()["solvers"] == [DEFAULT_SOLVER]


def test_the_bare_install_fits_and_answers_mpc_and_sessions(client: httpx.Client) -> None:
    model_id = fit_over_http(client, {})  # the service's default kind
    r = client.post("/v1/mpc", json={"model_id": model_id, "state": STATE0,
                                     "reference": [[0, 0], [3, 0]], "horizon": 8, "speed": 0.4})
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["solver"] == DEFAULT_SOLVER and out["status"] == "optimal", out
    assert out["commands"][0][0] > 0.05  # it walks toward the reference
    r = client.post("/v1/sessions", json={"model_id": model_id, "bounds": [0, 0, 4, 3],
                                          "goal": [3.5, 1.5], "start": [0.5, 1.5]})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    r = client.post(f"/v1/sessions/{sid}/step", json={"state": {**STATE0, "px": 0.5,
                                                                "py": 1.5}})
    assert r.status_code == 200 and r.json()["solver"] == DEFAULT_SOLVER, r.text
    assert client.delete(f"/v1/sessions/{sid}").status_code == 204
    # a solver of the mpc extra is refused with the command that installs it
    r = client.post("/v1/mpc", json={"model_id": model_id, "state": STATE0,
                                     "reference": [[0, 0], [3, 0]], "solver": "osqp"})
    assert r.status_code == 422 and r.json()["detail"]["field"] == "solver"
    assert "koopnav[mpc]" in r.json()["detail"]["message"], r.text
