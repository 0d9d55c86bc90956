"""Persistence and crashes with real server processes (issue 6).

* SIGKILL the server (and its fit workers) mid-fit, restart on the same store: every earlier
  log and model is intact and served, the interrupted job reads failed with a reason, no
  half-written model is visible.
* A model whose npz has flipped bytes is reported (``corrupt_data``) for that model alone.
* A fit worker SIGKILLed mid-fit fails its job; the server lives on and runs the next fit.
  (The JobManager-level version is ``tests/service/test_jobs.py::
  test_killed_worker_fails_job_and_pool_recovers``.)
* With the queue full, a further fit is refused with 429 and Retry-After.
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path
from typing import Any

import httpx
import pytest

from service.jobs import INTERRUPTED
from tests.helpers import npz_bytes, spawn_server, stop_server, synthetic_trajectory, wait_job

STATE = {"px": 0.0, "py": 0.0, "yaw": 0.0, "vx": 0.1, "vy": 0.0, "wz": 0.0, "phase": 0.5}
#: a job that runs for many seconds on 2 cores: the full Table I sweep with the MLP baselines
#: on 3 x 120 s of logs, every sample a window start
SLOW = {"window_stride": 1}
DEADLINE_S = 60.0


def _wait(predicate: Any, what: str, timeout: float = DEADLINE_S) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def _children(pid: int, solvers: bool = False) -> list[int]:
    """Pids whose parent is ``pid`` (Linux /proc): the spawned fit workers of a server, or with
    ``solvers`` its session solver processes (``python -m service.solve_pool``)."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmd = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid and b"resource_tracker" not in cmd and (
                (b"service.solve_pool" in cmd) == solvers):
            out.append(int(entry.name))
    return out


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def _upload_all(client: httpx.Client, seeds: range, duration: float) -> list[dict[str, Any]]:
    out = []
    for s in seeds:
        data = npz_bytes(synthetic_trajectory(s, duration=duration))
        r = client.post("/v1/logs", files={"file": (f"l{s}.npz", data)})
        assert r.status_code == 201, r.text
        out.append(r.json())
    return out


def _fit(client: httpx.Client, logs: list[str], model: dict[str, Any], **extra: Any) -> str:
    r = client.post("/v1/fits", json={"logs": logs, "model": model, "window": 8, **extra})
    assert r.status_code == 202, r.text
    return str(r.json()["job_id"])


def _start_slow(client: httpx.Client, logs: list[str]) -> str:
    r = client.post("/v1/sweeps", json={"logs": logs, **SLOW})
    assert r.status_code == 202, r.text
    job_id = str(r.json()["job_id"])
    _wait(lambda: client.get(f"/v1/jobs/{job_id}").json()["status"] == "running", "job start")
    return job_id


def test_sigkill_mid_fit_then_restart(tmp_path: Path) -> None:
    store = tmp_path / "store"
    proc, base = spawn_server(store)
    try:
        with httpx.Client(base_url=base, timeout=30) as c:
            logs = _upload_all(c, range(3), 120.0)
            ids = [m["id"] for m in logs]
            models = []
            for model in ({"kind": "linear"}, {"kind": "se2_koopman", "poly_degree": 1}):
                job = wait_job(c, _fit(c, ids, model))
                assert job["status"] == "succeeded", job["error"]
                models.append(c.get(f"/v1/models/{job['model_id']}").json())
            slow = _start_slow(c, ids)
            assert _children(proc.pid), "no fit worker running"
        os.killpg(proc.pid, signal.SIGKILL)  # the server and every worker, no clean-up at all
        proc.wait(timeout=10)
        _wait(lambda: not _group_alive(proc.pid), "the workers to die", timeout=10)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()

    # What a crash mid-commit would leave: a payload without its sidecar and a temp file.
    (store / "models" / "mdl_0123456789ab.npz").write_bytes(b"half a model")
    (store / "models" / ".mdl_0123456789ab.json.x.tmp").write_bytes(b"{")

    proc, base = spawn_server(store)
    try:
        with httpx.Client(base_url=base, timeout=30) as c:
            job = c.get(f"/v1/jobs/{slow}").json()
            assert job["status"] == "failed" and job["error"] == INTERRUPTED
            listed = c.get("/v1/logs").json()
            assert listed["corrupt"] == []
            assert {m["id"]: m["sha256"] for m in listed["items"]} == {
                m["id"]: m["sha256"] for m in logs
            }
            listing = c.get("/v1/models").json()
            assert listing["corrupt"] == []
            assert sorted(m["id"] for m in listing["items"]) == sorted(m["id"] for m in models)
            for before in models:
                after = c.get(f"/v1/models/{before['id']}").json()
                assert after == before  # every field, A and B included
                r = c.post(f"/v1/models/{before['id']}/predict",
                           json={"state": STATE, "commands": [[0.3, 0.0, 0.1]] * 4})
                assert r.status_code == 200, r.text
            assert c.get("/v1/models/mdl_0123456789ab").status_code == 404
            leftovers = [p.name for p in (store / "models").iterdir() if p.name.endswith(".tmp")]
            assert leftovers == [] and not (store / "models" / "mdl_0123456789ab.npz").exists()

            # flip bytes in one model's npz: that model alone is reported, the rest served
            bad, good = models[1]["id"], models[0]["id"]
            path = store / "models" / f"{bad}.npz"
            raw = bytearray(path.read_bytes())
            for i in range(40, 60):
                raw[i] ^= 0xFF
            path.write_bytes(bytes(raw))
            for r in (
                c.get(f"/v1/models/{bad}"),
                c.get(f"/v1/models/{bad}/download"),
                c.post(f"/v1/models/{bad}/predict",
                       json={"state": STATE, "commands": [[0.0, 0.0, 0.0]]}),
            ):
                assert r.status_code == 500, r.text
                assert r.json()["detail"]["code"] == "corrupt_data"
                assert bad in r.json()["detail"]["message"]
            listing = c.get("/v1/models").json()
            assert [m["id"] for m in listing["items"]] == [good]
            assert [x["id"] for x in listing["corrupt"]] == [bad]
            assert "checksum" in listing["corrupt"][0]["error"]
            assert c.get(f"/v1/models/{good}").status_code == 200
            assert c.get("/healthz").status_code == 200
    finally:
        stop_server(proc)


def test_killed_worker_fails_its_job_and_server_lives_on(tmp_path: Path) -> None:
    proc, base = spawn_server(tmp_path / "store", env={"KOOPNAV_MAX_QUEUED_JOBS": "1"})
    try:
        with httpx.Client(base_url=base, timeout=30) as c:
            ids = [m["id"] for m in _upload_all(c, range(3), 120.0)]
            slow = _start_slow(c, ids)

            # the queue (1) is full: refused, with a hint when to retry, nothing stored
            jobs_before = len(c.get("/v1/jobs").json()["items"])
            r = c.post("/v1/fits", json={"logs": ids[:1], "model": {"kind": "linear"}})
            assert r.status_code == 429, r.text
            assert int(r.headers["retry-after"]) > 0
            assert r.json()["detail"]["code"] == "limit_exceeded"
            assert len(c.get("/v1/jobs").json()["items"]) == jobs_before

            workers = _children(proc.pid)
            assert workers, "no fit worker running"
            for pid in workers:
                os.kill(pid, signal.SIGKILL)
            _wait(lambda: c.get(f"/v1/jobs/{slow}").json()["status"] == "failed", "job failure")
            job = c.get(f"/v1/jobs/{slow}").json()
            assert "worker process" in job["error"], job
            assert proc.poll() is None and c.get("/healthz").status_code == 200

            # the pool is replaced: the next fit runs to completion
            job = wait_job(c, _fit(c, ids, {"kind": "linear"}))
            assert job["status"] == "succeeded", job["error"]
            assert c.get(f"/v1/models/{job['model_id']}").status_code == 200
    finally:
        stop_server(proc)
        if _group_alive(proc.pid):
            os.killpg(proc.pid, signal.SIGKILL)


@pytest.mark.parametrize("payload", [b"", b"not json", json.dumps({"id": "x"}).encode()])
def test_corrupt_job_record_is_listed_not_fatal(tmp_path: Path, payload: bytes) -> None:
    """A damaged job record is reported under ``corrupt``; the server still starts and serves."""
    store = tmp_path / "store"
    (store / "jobs").mkdir(parents=True)
    (store / "jobs" / "job_0123456789ab.json").write_bytes(payload)
    proc, base = spawn_server(store)
    try:
        r = httpx.get(f"{base}/v1/jobs")
        assert r.status_code == 200, r.text
        assert [x["id"] for x in r.json()["corrupt"]] == ["job_0123456789ab"]
        r = httpx.get(f"{base}/v1/jobs/job_0123456789ab")
        assert r.status_code == 500 and r.json()["detail"]["code"] == "corrupt_data"
    finally:
        stop_server(proc)
