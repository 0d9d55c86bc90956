"""JobManager: restart recovery, dead workers, the queue cap, and worker error reporting."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from models_store import Store
from service.errors import DatasetError, LimitExceeded
from service.jobs import INTERRUPTED, JobManager, error_message, run_job


@pytest.fixture()
def store(tmp_path: Path) -> Store:
    return Store(tmp_path)


def test_restart_fails_jobs_left_queued_or_running(store: Store) -> None:
    queued = store.create_job("fit", {"logs": []})
    running = store.create_job("fit", {"logs": []})
    store.update_job(running["id"], status="running", progress=0.4)
    done = store.create_job("fit", {"logs": []})
    store.update_job(done["id"], status="running")
    store.update_job(done["id"], status="succeeded", progress=1.0, model_id="mdl_0123456789ab")
    manager = JobManager(store)
    assert set(manager.recover_interrupted()) == {queued["id"], running["id"]}
    for job in (queued, running):
        record = store.get_job(job["id"])
        assert record["status"] == "failed" and record["error"] == INTERRUPTED
    assert store.get_job(done["id"])["status"] == "succeeded"


def test_queue_limit_is_429_with_retry_after(store: Store) -> None:
    manager = JobManager(store, max_queued_jobs=1)
    with manager.reservation():  # one submission in flight holds the only slot
        with pytest.raises(LimitExceeded) as info:
            manager.submit("fit", {"logs": []})
        with pytest.raises(LimitExceeded), manager.reservation():
            pass
    assert info.value.retry_after > 0
    assert store.list_jobs().items == []  # refused before anything was stored


def test_concurrent_submissions_never_exceed_the_cap(store: Store) -> None:
    """issue 14: 19 jobs were accepted against a cap of 16 (check, then submit, not atomic)."""
    import threading

    manager = JobManager(store, max_queued_jobs=4)  # not started: jobs stay queued
    barrier = threading.Barrier(12)
    accepted: list[str] = []
    refused: list[int] = []

    def submit() -> None:
        barrier.wait()
        try:
            with manager.reservation():
                accepted.append(manager.submit("fit", {"logs": []}, reserved=True)["id"])
        except LimitExceeded:
            refused.append(1)

    threads = [threading.Thread(target=submit) for _ in range(12)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(accepted) == 4 and len(refused) == 8
    assert len(store.list_jobs().items) == 4


def test_a_job_whose_worker_is_starting_still_holds_its_slot(
        store: Store, monkeypatch: pytest.MonkeyPatch) -> None:
    """CI (stop 24): 5 of 24 concurrent sweeps were accepted against a cap of 4. The
    supervisor had taken a job off the queue and was starting its process (tens of ms), so
    the job was counted neither queued nor running and its slot looked free."""
    import threading

    manager = JobManager(store, max_queued_jobs=1)
    spawning, release = threading.Event(), threading.Event()

    def slow_spawn(job_id: str) -> Any:
        spawning.set()
        release.wait(10)
        raise OSError("no process in this test")

    monkeypatch.setattr(manager, "_spawn", slow_spawn)
    first = manager.submit("fit", {"logs": []})
    starter = threading.Thread(target=manager._start_queued)
    starter.start()
    try:
        assert spawning.wait(10)
        assert manager.active_count() == 1
        with pytest.raises(LimitExceeded):
            manager.submit("fit", {"logs": []})
        with pytest.raises(LimitExceeded), manager.reservation():
            pass
    finally:
        release.set()
        starter.join(10)
    # the failed start frees the slot and fails the job, with the reason
    assert manager.active_count() == 0
    assert store.get_job(first["id"])["status"] == "failed"
    assert "no worker process" in store.get_job(first["id"])["error"]
    assert [j["id"] for j in store.list_jobs().items] == [first["id"]]


def test_worker_reports_missing_log_as_failed_job(store: Store) -> None:
    job = store.create_job("fit", {"logs": ["log_0123456789ab"], "model": {}, "dataset": {}})
    run_job(str(store.root), job["id"])  # in-process: the worker function itself
    record = store.get_job(job["id"])
    assert record["status"] == "failed" and "log_0123456789ab" in record["error"]


def test_error_messages() -> None:
    assert error_message(DatasetError("too short")) == "too short"
    assert error_message(ValueError("x")) == "internal error: ValueError: x"


def test_killed_worker_fails_job_and_next_job_runs(store: Store) -> None:
    """End to end with real processes: SIGKILL the worker mid-fit, then run another job."""
    import time

    from service.jobs import build_request
    from service.logs import store_log
    from tests.helpers import synthetic_trajectory

    ids = [store_log(store, synthetic_trajectory(i, duration=120.0), None)["id"] for i in range(3)]
    request = build_request(
        store, logs=ids, model={"kind": "koopman"}, dataset={"window_stride": 1}, max_logs=10
    )
    manager = JobManager(store)
    manager.start()
    try:
        job = manager.submit("fit", request)
        deadline = time.monotonic() + 60
        while store.get_job(job["id"])["status"] == "queued":
            assert time.monotonic() < deadline, "job never started"
            time.sleep(0.05)
        workers = list(manager._running.values())
        assert workers, "no worker process"
        for worker in workers:
            worker.process.kill()
        while store.get_job(job["id"])["status"] == "running":
            assert time.monotonic() < deadline, "dead worker not noticed"
            time.sleep(0.05)
        record = store.get_job(job["id"])
        assert record["status"] in ("failed", "succeeded")  # it may have won the race
        if record["status"] == "failed":
            assert "worker process" in record["error"]
        # the next job gets its own process and runs (and fails cleanly: no such log)
        bad = manager.submit("fit", {**request, "logs": ["log_0123456789ab"]})
        while store.get_job(bad["id"])["status"] in ("queued", "running"):
            assert time.monotonic() < deadline + 60, "pool did not recover"
            time.sleep(0.05)
        assert "log_0123456789ab" in store.get_job(bad["id"])["error"]
    finally:
        manager.shutdown()


def test_a_sweep_job_reports_weighted_progress_through_storing(
        store: Store, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every progress write of a sweep job, in process: never decreasing, the models' storing
    its last stage ("storing model i/n", weighted MODEL_STORE_S each), ending at 1.0."""
    from service import jobs
    from service.logs import store_log
    from tests.helpers import synthetic_trajectory

    logs = [store_log(store, synthetic_trajectory(s, duration=30.0), None)["id"]
            for s in range(3)]
    job = store.create_job("sweep", {"logs": logs, "model": {"epochs": 2,
                                                            "max_train_samples": 2000},
                                     "dataset": {"window": 13, "window_stride": 5}})
    monkeypatch.setattr(jobs, "PROGRESS_INTERVAL_S", 0.0)  # every report is written
    writes: list[tuple[float, str]] = []
    update = store.update_job

    def recording(job_id: str, **fields: Any) -> dict[str, Any]:
        if "progress" in fields:
            writes.append((float(fields["progress"]), str(fields.get("message"))))
        return update(job_id, **fields)

    monkeypatch.setattr(store, "update_job", recording)
    monkeypatch.setattr(jobs, "Store", lambda root: store)
    run_job(str(store.root), job["id"])
    assert store.get_job(job["id"])["status"] == "succeeded"
    fractions = [f for f, _ in writes]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    storing = [f for f, m in writes if m.startswith("storing model")]
    assert len(storing) == 54 and storing[-1] == 1.0 and storing[0] < 1.0
