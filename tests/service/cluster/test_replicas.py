"""Two replicas and two queue workers on one store, behind a real HAProxy, with a real
redis-server (docs/scaling.md); every process on 127.0.0.1, started and stopped here.

* a fit through the balancer runs on a queue worker; every replica reads the same job;
* a queue worker killed mid-job: the job is retried and succeeds (its work horse killed, as by
  the OOM killer; the whole worker killed, as a machine dying: another worker finds the job
  abandoned); killed on every attempt, it fails with a clear message; never lost;
* a running job cancelled through the balancer stops on its worker, which goes on working;
* concurrent uploads and deletes through both replicas leave the store consistent;
* a session stepped on one replica continues on the other once the first is killed;
* a single-machine server refuses a store that cluster processes share.

Bounded: one cluster for the module, every wait has a deadline.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from tests.helpers import (
    ROOT,
    Cluster,
    cluster,
    npz_bytes,
    synthetic_trajectory,
    worker_horse,
)

#: an MLP fit of ~5 s on this machine: long enough to be killed while it runs
SLOW_FIT = {"kind": "mlp", "epochs": 40, "max_train_samples": 20000}
DEADLINE_S = 120.0


@pytest.fixture(scope="module")
def c(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cluster]:
    with cluster(tmp_path_factory.mktemp("cluster")) as running:
        yield running


@pytest.fixture(scope="module")
def log_ids(c: Cluster) -> list[str]:
    ids = []
    with httpx.Client(base_url=c.url, timeout=30) as client:
        for s in (1, 2):
            r = client.post("/v1/logs", files={"file": (f"l{s}.npz", npz_bytes(
                synthetic_trajectory(s, duration=60.0)))})
            assert r.status_code == 201, r.text
            ids.append(r.json()["id"])
    return ids


def _fit(c: Cluster, log_ids: list[str], model: dict[str, Any]) -> str:
    r = httpx.post(f"{c.url}/v1/fits", json={"logs": log_ids, "model": model}, timeout=30)
    assert r.status_code == 202, r.text
    return str(r.json()["job_id"])


def _job(c: Cluster, job_id: str) -> dict[str, Any]:
    r = httpx.get(f"{c.url}/v1/jobs/{job_id}", timeout=10)
    assert r.status_code == 200, r.text
    job: dict[str, Any] = r.json()
    return job


def _wait(c: Cluster, job_id: str, done: Any, what: str) -> dict[str, Any]:
    deadline = time.monotonic() + DEADLINE_S
    while time.monotonic() < deadline:
        job = _job(c, job_id)
        if done(job):
            return job
        time.sleep(0.1)
    pytest.fail(f"job {job_id}: {what} did not happen within {DEADLINE_S} s: {job}")


def _running_worker(c: Cluster, job_id: str) -> subprocess.Popen[bytes]:
    """The worker process running ``job_id`` (RQ records the worker's name: w<i>-...)."""
    from redis import Redis
    from rq.job import Job
    from rq.serializers import JSONSerializer

    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        name = Job.fetch(job_id, connection=Redis.from_url(c.redis_url),
                         serializer=JSONSerializer).worker_name
        if name:
            return c.workers[int(name.split("-")[0][1:]) - 1]
        time.sleep(0.05)
    pytest.fail(f"no worker took job {job_id}")


def _finished(job: dict[str, Any]) -> bool:
    return job["status"] in ("succeeded", "failed", "cancelled")


def test_a_fit_runs_on_a_queue_worker_and_every_replica_reads_it(c: Cluster,
                                                                 log_ids: list[str]) -> None:
    job_id = _fit(c, log_ids, {"kind": "koopman", "poly_degree": 2})
    job = _wait(c, job_id, _finished, "the fit")
    assert job["status"] == "succeeded" and job["attempt"] == 1, job
    for _, base in c.replicas:  # the same record and model from each replica directly
        assert httpx.get(f"{base}/v1/jobs/{job_id}").json()["model_id"] == job["model_id"]
        assert httpx.get(f"{base}/v1/models/{job['model_id']}").status_code == 200


def test_work_horse_killed_mid_job_is_retried(c: Cluster, log_ids: list[str]) -> None:
    job_id = _fit(c, log_ids, SLOW_FIT)
    _wait(c, job_id, lambda j: j["status"] == "running", "running")
    os.kill(worker_horse(_running_worker(c, job_id)), signal.SIGKILL)  # as the OOM killer
    job = _wait(c, job_id, _finished, "the retried fit")
    assert job["status"] == "succeeded" and job["attempt"] == 2, job
    assert job["model_id"] and job["error"] is None


def test_worker_killed_as_a_whole_is_found_by_another_and_retried(c: Cluster,
                                                                  log_ids: list[str]) -> None:
    job_id = _fit(c, log_ids, SLOW_FIT)
    _wait(c, job_id, lambda j: j["status"] == "running", "running")
    victim = _running_worker(c, job_id)
    index = c.workers.index(victim)
    os.killpg(victim.pid, signal.SIGKILL)  # the worker and its horse: a machine gone
    victim.wait(10)
    t0 = time.monotonic()
    requeued = _wait(c, job_id, lambda j: j["attempt"] >= 2 or _finished(j), "the retry")
    job = _wait(c, job_id, _finished, "the retried fit")
    assert job["status"] == "succeeded" and job["attempt"] == 2, (requeued, job)
    assert time.monotonic() - t0 < 60  # 3 missed heartbeats of 1 s + the maintenance tick
    c.replace_worker(index)


def test_killed_on_every_attempt_fails_with_a_clear_message(c: Cluster,
                                                            log_ids: list[str]) -> None:
    job_id = _fit(c, log_ids, SLOW_FIT)
    for attempt in (1, 2):  # KOOPNAV_JOB_RETRIES = 1: two attempts in all
        _wait(c, job_id, lambda j, a=attempt: j["status"] == "running" and j["attempt"] == a,
              f"attempt {attempt} running")
        os.kill(worker_horse(_running_worker(c, job_id)), signal.SIGKILL)
    job = _wait(c, job_id, _finished, "the failure")
    assert job["status"] == "failed" and job["attempt"] == 2, job
    assert "worker process running this job died" in job["error"]
    assert "signal 9" in job["error"] and job["model_id"] is None


def test_cancel_through_the_balancer_stops_the_running_job(c: Cluster,
                                                           log_ids: list[str]) -> None:
    job_id = _fit(c, log_ids, SLOW_FIT)
    _wait(c, job_id, lambda j: j["status"] == "running", "running")
    worker = _running_worker(c, job_id)
    horse = worker_horse(worker)
    r = httpx.post(f"{c.url}/v1/jobs/{job_id}/cancel", timeout=10)
    assert r.status_code == 200 and r.json()["status"] == "cancelled", r.text
    deadline = time.monotonic() + 20
    while os.path.exists(f"/proc/{horse}") and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not os.path.exists(f"/proc/{horse}")  # the fit stopped, not just its record
    assert worker.poll() is None  # the worker lives on and takes the next job
    time.sleep(1.0)
    job = _job(c, job_id)
    assert job["status"] == "cancelled" and job["model_id"] is None
    nxt = _wait(c, _fit(c, log_ids, {"kind": "linear"}), _finished, "the next fit")
    assert nxt["status"] == "succeeded"


def test_concurrent_uploads_and_deletes_keep_the_store_consistent(c: Cluster) -> None:
    bases = [base for _, base in c.replicas]
    data = npz_bytes(synthetic_trajectory(5, duration=5.0))
    created: list[str] = []
    deleted: set[str] = set()
    statuses: list[int] = []
    lock = threading.Lock()

    def work(k: int) -> None:
        with httpx.Client(timeout=30) as client:
            mine = []
            for i in range(8):
                r = client.post(f"{bases[(k + i) % 2]}/v1/logs",
                                files={"file": (f"x{k}-{i}.npz", data)})
                with lock:
                    statuses.append(r.status_code)
                if r.status_code == 201:
                    mine.append(r.json()["id"])
            with lock:
                created.extend(mine)
            for i, log_id in enumerate(mine[::2]):  # half of them, each deleted from BOTH
                for base in (bases[i % 2], bases[(i + 1) % 2]):
                    r = client.delete(f"{base}/v1/logs/{log_id}")
                    with lock:
                        statuses.append(r.status_code)
                with lock:
                    deleted.add(log_id)
            for base in bases:  # listing while others write and delete
                r = client.get(f"{base}/v1/logs")
                with lock:
                    statuses.append(r.status_code)
                assert r.json()["corrupt"] == []

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert set(statuses) <= {200, 201, 204, 404} and 500 not in statuses
    assert len(created) == 32 and statuses.count(204) == len(deleted) == 16
    for base in bases:
        listing = httpx.get(f"{base}/v1/logs").json()
        assert listing["corrupt"] == []
        ids = {item["id"] for item in listing["items"]}
        assert set(created) - deleted <= ids and not (ids & deleted)
    logs = c.store / "logs"
    payloads = {p.name.split(".")[0] for p in logs.glob("log_*.npz")}
    sidecars = {p.name.split(".")[0] for p in logs.glob("log_*.json")}
    assert payloads == sidecars and not list(logs.glob(".*.tmp"))  # no orphan, no temp file


def test_a_single_machine_server_refuses_the_shared_store(c: Cluster) -> None:
    r = subprocess.run([sys.executable, "-m", "service", "--store", str(c.store), "--port",
                        "1"], cwd=ROOT, capture_output=True, text=True, timeout=60,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 2 and "in use by another koopnav server" in r.stderr


def test_a_session_survives_killing_the_replica_that_served_it(c: Cluster,
                                                               log_ids: list[str]) -> None:
    job = _wait(c, _fit(c, log_ids, {"kind": "integrator"}), _finished, "the fit")
    (first, first_url), (_, other_url) = c.replicas
    body = {"model_id": job["model_id"], "bounds": [0, 0, 10, 10], "start": [1, 1],
            "goal": [9, 9], "solver": "daqp"}
    r = httpx.post(f"{first_url}/v1/sessions", json=body, timeout=10)
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    state = {"px": 1.0, "py": 1.0, "yaw": 0.0, "vx": 0.0, "vy": 0.0, "wz": 0.0}
    before = [httpx.post(f"{first_url}/v1/sessions/{sid}/step", json={"state": state},
                         timeout=10).json() for _ in range(3)]
    first.kill()  # SIGKILL: no goodbye
    first.wait(10)
    with httpx.Client(base_url=c.url, timeout=10) as client:
        t0 = time.perf_counter()
        r = client.post(f"/v1/sessions/{sid}/step", json={"state": state})
        first_after_ms = (time.perf_counter() - t0) * 1000
        assert r.status_code == 200, r.text  # the balancer retried the refused connection
        after = [r.json()] + [client.post(f"/v1/sessions/{sid}/step", json={"state": state})
                              .json() for _ in range(3)]
        got = client.get(f"/v1/sessions/{sid}").json()
    assert got["steps"] == 7 and got["last_command"] == after[-1]["commands"][0]
    assert all(a["status"] == b["status"] == "optimal" for a, b in zip(before, after,
                                                                       strict=False))
    assert first_after_ms < 1000, first_after_ms
    # the balancer marks the dead replica down and stops trying it
    assert httpx.get(f"{other_url}/healthz").status_code == 200
