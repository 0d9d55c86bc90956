"""Property-based run of schemathesis against ``openapi/openapi.json`` on a real server.

Bounded: at most ``MAX_EXAMPLES`` generated cases per operation, a fixed seed (reproducible in
CI), no shrinking, a per-request timeout and a hard wall-clock limit on the whole run. Checks:
no 5xx (``not_a_server_error``) and every response conforms to the documented schema
(``response_schema_conformance``). The stateful phase is left out: it chains uploads into fits
and would make the run's duration depend on the fits.

Skipped when schemathesis is not installed (it is a ``dev`` extra).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers import ROOT, npz_bytes, synthetic_trajectory, wait_job

pytest.importorskip("schemathesis")

MAX_EXAMPLES = int(os.environ.get("KOOPNAV_SCHEMATHESIS_EXAMPLES", "25"))
HARD_TIMEOUT_S = 300
SCHEMA = ROOT / "openapi" / "openapi.json"


def test_no_server_errors_and_responses_conform(server: str, tmp_path: Path) -> None:
    import httpx

    # One real log and model, so the fuzzer's GET /v1/models etc. reach real objects too
    # (schemathesis reuses ids it sees in responses).
    r = httpx.post(
        f"{server}/v1/logs",
        files={"file": ("s.npz", npz_bytes(synthetic_trajectory(5, duration=10.0)))},
    )
    assert r.status_code == 201, r.text
    with httpx.Client(base_url=server, timeout=30) as c:
        body = {"logs": [r.json()["id"]], "model": {"kind": "linear"}, "dt": 0.1, "window": 4,
                "validation_fraction": 0}
        job = wait_job(c, c.post("/v1/fits", json=body).json()["job_id"])
        assert job["status"] == "succeeded", job["error"]
    cmd = [
        sys.executable, "-m", "schemathesis.cli", "run", str(SCHEMA),
        "--url", server,
        "--max-examples", str(MAX_EXAMPLES),
        "--phases", "examples,coverage,fuzzing",
        "--checks", "not_a_server_error,response_schema_conformance",
        "--request-timeout", "20",
        "--seed", "20240601",
        "--workers", "1",
        "--no-shrink",
        "--report-dir", str(tmp_path),
    ]
    try:
        proc = subprocess.run(
            cmd, capture_output=True, text=True, timeout=HARD_TIMEOUT_S, cwd=ROOT,
            env={**os.environ, "NO_COLOR": "1"},
        )
    except subprocess.TimeoutExpired as exc:
        out = exc.stdout.decode(errors="replace") if isinstance(exc.stdout, bytes) else exc.stdout
        pytest.fail(f"schemathesis ran past {HARD_TIMEOUT_S} s:\n{(out or '')[-4000:]}")
    assert proc.returncode == 0, proc.stdout[-12000:] + proc.stderr[-2000:]
