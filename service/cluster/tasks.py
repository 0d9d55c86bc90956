"""What a queue worker runs (:func:`run`, in RQ's work horse), and how a job's worker dying is
written into the job's record (:func:`record_failure`, :func:`on_failure`).

A job is the same :func:`service.jobs.run_job` as on a single machine; here it may find its
record ``running`` (a retry after the worker of an earlier attempt died) and starts a new
attempt. Every write of an attempt names it (``expect={"attempt": n}``), so an earlier attempt
that is somehow still alive (a partitioned machine) can write nothing. A work horse also asks
the kernel to kill it with its worker (``PR_SET_PDEATHSIG``): a worker killed as a whole
takes its job with it, and the retry is the only copy that runs.

:func:`configure` is called once by ``koopnav-worker`` before it forks any horse: the store
path is the worker's own (its machine may mount the shared store elsewhere than the replicas).
"""

from __future__ import annotations

import contextlib
import logging
import os
from typing import TYPE_CHECKING, Any

from models_store import ACTIVE_STATUSES, Store, StoreError
from service.jobs import WORKER_DIED, die_with_parent, drop_orphan_models, lower_priority
from service.jobs import error_message as _error_message
from service.jobs import run_job as _run_job

if TYPE_CHECKING:
    from redis import Redis
    from rq.job import Job

__all__ = ["configure", "on_failure", "record_failure", "run"]

log = logging.getLogger("koopnav.worker")

_CONFIG: dict[str, Any] = {"store": None, "nice": 10, "heartbeat_s": 5.0, "worker_pid": None}


def configure(store_root: str, *, nice: int = 10, heartbeat_s: float = 5.0) -> None:
    """Where this worker's store is, how nice its horses are, its heartbeat period (called in
    the worker process, whose pid its horses then watch)."""
    _CONFIG.update(store=store_root, nice=nice, heartbeat_s=heartbeat_s,
                   worker_pid=os.getpid())


def _store() -> Store:
    root = _CONFIG["store"]
    if root is None:
        raise RuntimeError("service.cluster.tasks.configure() was not called: run jobs with "
                           "koopnav-worker")
    return Store(root)


def _describe(exc: BaseException) -> str:
    from rq.timeouts import JobTimeoutException

    if isinstance(exc, JobTimeoutException):
        return ("the job ran past its time limit (KOOPNAV_MAX_JOB_SECONDS) and was stopped")
    return _error_message(exc)


def run(job_id: str) -> None:
    """The RQ task: run the job whose record is ``job_id`` (in a work horse)."""
    die_with_parent(int(_CONFIG["worker_pid"] or os.getppid()))  # the worker that forked us
    lower_priority(int(_CONFIG["nice"]))
    store = _store()
    _run_job(str(store.root), job_id, retry=True, describe=_describe)
    with contextlib.suppress(StoreError):
        if store.get_job(job_id).get("status") != "succeeded":
            drop_orphan_models(store, job_id)  # cancelled while it stored a model, say


def record_failure(job_id: str, reason: str, *, retrying: bool) -> None:
    """Write a worker's death into the job's record: back to ``queued`` (a retry follows) or
    ``failed`` with ``reason``; a record that has finished meanwhile (cancelled) is kept."""
    store = _store()
    try:
        record = store.get_job(job_id)
        if record.get("status") not in ACTIVE_STATUSES:
            return
        expect = {"attempt": record.get("attempt")}
        if retrying:
            store.update_job(job_id, expect=expect, status="queued", progress=0.0,
                             message=f"retrying: attempt {record.get('attempt') or 1} "
                             f"failed ({reason})")
        else:
            store.update_job(job_id, expect=expect, status="failed", message="failed",
                             error=f"{WORKER_DIED}: {reason}")
            drop_orphan_models(store, job_id)
    except StoreError:
        log.exception("could not record the failure of job %s", job_id)


def on_failure(job: Job, connection: Redis, exc_type: type[BaseException] | None,
               value: BaseException | None, tb: Any) -> None:
    """RQ's failure callback. It runs when a worker's maintenance finds a job abandoned (its
    worker sent no heartbeat: killed as a whole, or its machine gone), before RQ retries it;
    and in the horse when the task raised (it never does for a job-level failure: those are
    written to the record)."""
    from rq.exceptions import AbandonedJobError

    if exc_type is not None and issubclass(exc_type, AbandonedJobError):
        reason = (f"its worker sent no heartbeat for {3 * float(_CONFIG['heartbeat_s']):g} s "
                  "(the worker was killed or its machine is gone)")
    else:
        reason = f"{getattr(exc_type, '__name__', 'error')}: {value}"
    record_failure(job.id, reason, retrying=bool(job.retries_left))
