"""A robot laptop's client, generated from openapi/openapi.json with openapi-python-client (the
version the issue used, pinned in the dev extra), imports whole and drives a real server:
upload -> fit (JSON and multipart) -> job -> model -> MPC -> session -> step.

Obstacles are built without their discriminator (``CircleObstacle(center=..., radius=...)``):
the contract gives the one value each tag can take as its default.
"""

from __future__ import annotations

import importlib
import io
import json
import os
import pkgutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from tests.helpers import ROOT, npz_bytes, running_server, synthetic_trajectory

GENERATOR = Path(sys.executable).with_name("openapi-python-client")
PACKAGE = "koopnav_generated_client"


@pytest.fixture(scope="module")
def gen(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ModuleType]:
    """The generated package, imported from a temporary directory."""
    if not GENERATOR.exists():
        pytest.skip("openapi-python-client is not installed (pip install -e '.[dev]')")
    out = tmp_path_factory.mktemp("client")
    # the generator formats its output with ruff, found on PATH (the venv's bin)
    env = {**os.environ, "PATH": f"{GENERATOR.parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    r = subprocess.run(
        [str(GENERATOR), "generate", "--path", str(ROOT / "openapi" / "openapi.json"),
         "--meta", "none", "--output-path", str(out / PACKAGE)],
        env=env, capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Warning" not in r.stdout, r.stdout  # the generator understood every operation
    sys.path.insert(0, str(out))
    try:
        yield importlib.import_module(PACKAGE)
    finally:
        sys.path.remove(str(out))
        for name in [m for m in sys.modules if m == PACKAGE or m.startswith(PACKAGE + ".")]:
            del sys.modules[name]


def _mod(gen: ModuleType, name: str) -> Any:
    return importlib.import_module(f"{gen.__name__}.{name}")


def test_every_generated_module_imports(gen: ModuleType) -> None:
    names = [m.name for m in pkgutil.walk_packages(gen.__path__, gen.__name__ + ".")]
    assert f"{gen.__name__}.api.fits.start_fit_upload" in names
    for name in names:
        importlib.import_module(name)  # NameError 'Unset' before the split


def _wait(gen: ModuleType, client: Any, job_id: str) -> Any:
    get_job = _mod(gen, "api.jobs.get_job")
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        job = get_job.sync(client=client, job_id=job_id)
        if str(job.status) in ("succeeded", "failed"):
            return job
        time.sleep(0.25)
    pytest.fail(f"job {job_id} did not finish")


def test_upload_fit_mpc_session_with_the_generated_client(gen: ModuleType,
                                                          tmp_path: Path) -> None:
    m = _mod(gen, "models")
    File = _mod(gen, "types").File
    with running_server(tmp_path / "store") as base:
        client = gen.Client(base_url=base, raise_on_unexpected_status=True, timeout=60.0)
        assert _mod(gen, "api.health.healthz").sync(client=client).status == "ok"

        upload = _mod(gen, "api.logs.upload_log")
        ids = []
        for seed in (90, 91):
            payload = io.BytesIO(npz_bytes(synthetic_trajectory(seed, duration=20.0)))
            log = upload.sync(client=client, body=m.BodyUploadLog(
                file=File(payload=payload, file_name=f"g{seed}.npz")))
            assert isinstance(log, m.LogPublic), log
            ids.append(log.id)

        fit = _mod(gen, "api.fits.start_fit").sync(client=client, body=m.FitBody(
            logs=ids, model=m.ModelBody(kind=m.ModelBodyKindType0.SE2_KOOPMAN), window=8,
            validation_fraction=0.5))
        assert isinstance(fit, m.FitAccepted), fit
        job = _wait(gen, client, fit.job_id)
        assert str(job.status) == "succeeded", job.error
        model_id = job.model_id

        files = [File(payload=io.BytesIO(npz_bytes(synthetic_trajectory(s, duration=20.0))),
                      file_name=f"u{s}.npz") for s in (92, 93)]
        spec = json.dumps({"model": {"kind": "linear"}, "window": 8})
        up = _mod(gen, "api.fits.start_fit_upload").sync(
            client=client, body=m.StartFitUploadFitUpload(file=files, spec=spec))
        assert isinstance(up, m.FitAccepted) and len(up.log_ids) == 2, up
        assert str(_wait(gen, client, up.job_id).status) == "succeeded"

        model = _mod(gen, "api.models.get_model").sync(client=client, model_id=model_id)
        assert model.kind == "se2_koopman"

        state = m.RobotState(px=0.0, py=0.0, yaw=0.0, vx=0.0, vy=0.0, wz=0.0, phase=0.25)
        wall = m.CircleObstacle(center=[1.0, 0.6], radius=0.2)  # no type_ passed
        out = _mod(gen, "api.mpc.mpc").sync(client=client, body=m.MPCBody(
            model_id=model_id, state=state, reference=[[0.0, 0.0], [2.0, 0.0]],
            obstacles=[wall], solver="osqp", horizon=4))
        assert isinstance(out, m.MPCOut), out
        assert str(out.status) == "optimal" and len(out.commands) == 4, out.message

        created = _mod(gen, "api.sessions.create_session").sync(client=client, body=m.SessionBody(
            model_id=model_id, bounds=[-1.0, -1.0, 3.0, 2.0], goal=[2.0, 0.0], start=[0.0, 0.0],
            obstacles=[wall, m.BoxObstacle(center=[1.0, -0.8], size=[0.4, 0.2])]))
        assert isinstance(created, m.SessionCreated), created
        step = _mod(gen, "api.sessions.step_session").sync(
            client=client, session_id=created.id, body=m.StepBody(state=state))
        assert isinstance(step, m.StepOut), step
        assert str(step.status) == "optimal" and step.distance_to_goal > 1.5
        _mod(gen, "api.sessions.delete_session").sync_detailed(client=client,
                                                               session_id=created.id)
