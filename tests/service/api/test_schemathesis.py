"""Schemathesis against ``openapi/openapi.json`` on a real server with auth on, every check.

Checks: ``--checks all`` (no 5xx; status codes, content types, headers and bodies as
documented; invalid data rejected, valid data accepted; auth not ignored; unsupported methods
405; a deleted resource is gone and a created one is there), in the examples, coverage,
fuzzing and stateful phases (the stateful phase follows the document's links: upload -> get /
delete the log, fit -> get / cancel / delete the job, session -> step / get / delete).

One relaxation, in ``schemathesis.toml`` at the repository root: schema-valid bodies may get 422
from the operations whose inputs have rules JSON Schema cannot state (a file that is no log, a
start inside an obstacle, a cost cap of horizon x circles x obstacles). Those answers are still
checked for their documented shape by the other checks.

Bounded: ``MAX_EXAMPLES`` cases per operation and phase (default 20; 24 operations x 4 phases,
about 2,000 requests in all), a fixed seed, no shrinking, a per-request timeout and a hard
wall-clock limit. ``KOOPNAV_SCHEMATHESIS_EXAMPLES=200`` for a longer run.

Skipped when schemathesis is not installed (it is a ``dev`` extra).
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.helpers import ROOT, npz_bytes, running_server, synthetic_trajectory, wait_job

pytest.importorskip("schemathesis")

MAX_EXAMPLES = int(os.environ.get("KOOPNAV_SCHEMATHESIS_EXAMPLES", "20"))
HARD_TIMEOUT_S = 480
SCHEMA = ROOT / "openapi" / "openapi.json"
CONFIG = ROOT / "schemathesis.toml"
TOKEN = "schemathesis-token-0123456789abcdef"


@pytest.fixture(scope="module")
def auth_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    env = {"KOOPNAV_TOKEN": TOKEN, "KOOPNAV_MAX_JOB_SECONDS": "60"}
    with running_server(tmp_path_factory.mktemp("store"), env) as base:
        yield base


def test_schemathesis_all_checks_with_auth(auth_server: str, tmp_path: Path) -> None:
    headers = {"Authorization": f"Bearer {TOKEN}"}
    # One real log and model, so the fuzzer's requests reach real objects too (schemathesis
    # reuses ids it sees in responses).
    with httpx.Client(base_url=auth_server, timeout=30, headers=headers) as c:
        r = c.post("/v1/logs", files={"file": ("s.npz", npz_bytes(
            synthetic_trajectory(5, duration=10.0)))})
        assert r.status_code == 201, r.text
        body = {"logs": [r.json()["id"]], "model": {"kind": "linear"}, "dt": 0.1, "window": 4,
                "validation_fraction": 0}
        job = wait_job(c, c.post("/v1/fits", json=body).json()["job_id"])
        assert job["status"] == "succeeded", job["error"]
    cmd = [
        sys.executable, "-m", "schemathesis.cli", "--config-file", str(CONFIG), "run",
        str(SCHEMA),
        "--url", auth_server,
        "--header", f"Authorization: Bearer {TOKEN}",
        "--max-examples", str(MAX_EXAMPLES),
        "--phases", "examples,coverage,fuzzing,stateful",
        "--checks", "all",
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
    print(proc.stdout[-1500:])  # the summary: cases generated, checks passed
