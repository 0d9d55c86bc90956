"""Helpers the sim_client tests share: a live service to kill, and a data-free model on it."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import httpx

from tests.helpers import integrator_logs, spawn_server


def start_service(store: Path) -> tuple[subprocess.Popen[bytes], str]:
    """``python -m service`` on 127.0.0.1 with one BLAS thread; the process and its URL."""
    return spawn_server(store, {"OMP_NUM_THREADS": "1"})


def integrator_model(url: str, tmp: Path) -> str:
    """Fit the ``integrator`` kind (it needs a log to exist, not its content); its id."""
    f = integrator_logs(tmp / "integrator_logs") / "syn0.csv"
    with f.open("rb") as fh:
        log_id = httpx.post(url + "/v1/logs", files={"file": ("syn.csv", fh, "text/csv")},
                            timeout=10).json()["id"]
    job = httpx.post(url + "/v1/fits", json={"logs": [log_id], "model": {"kind": "integrator"},
                                              "validation_fraction": 0}, timeout=10).json()
    for _ in range(100):
        j = httpx.get(url + f"/v1/jobs/{job['job_id']}", timeout=5).json()
        if j["status"] in ("succeeded", "failed"):
            break
        time.sleep(0.2)
    assert j["status"] == "succeeded", j
    return str(j["model_id"])
