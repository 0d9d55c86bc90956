"""Fit jobs on RQ (a Redis queue), the replica side: submit, count, cancel, delete.

Why RQ: the jobs need progress, cancellation, retries of a worker that died, and a time limit,
and the cluster already runs Redis for its sessions. RQ runs each job in a forked "work horse"
watched by its worker (a horse killed by the OOM killer is seen at once), stops a running job
on request (``send_stop_job_command``: the worker kills the horse), retries (``Retry``) a job
whose horse died or whose worker stopped sending heartbeats (another worker's maintenance finds
it abandoned), and kills a job past its ``job_timeout``. Celery would add a broker protocol and
acks-late/visibility-timeout tuning for the same four things; Ray a cluster of its own.

The store's job record stays the single source of truth for clients (status, progress, models,
error, ``attempt``): a replica creates it ``queued`` and enqueues an RQ job of the same id;
the worker (:mod:`service.cluster.tasks`) moves it along; :mod:`service.cluster.worker`
records a death (retried or failed, with the reason). Progress goes to the record, not to RQ's
job meta, so ``GET /v1/jobs/{id}`` reads the same thing on every replica and in both modes.

Queue cap (``max_queued_jobs``), cluster-wide and atomic: one Lua script counts RQ's queue,
its intermediate list (jobs a worker has taken but not yet registered as started), its started
and scheduled registries and the reservations of submissions still parsing their
uploads (a sorted set whose entries expire, so a replica that died mid-upload leaks nothing),
and adds a reservation only below the cap. "These logs exist -> a job uses them" against
"no active job uses this log -> delete it" is serialised by a Redis lock (``<p>:refs``)
instead of a thread lock.
"""

from __future__ import annotations

import contextlib
import secrets
import time
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

from models_store import ACTIVE_STATUSES, Store, StoreError, StoreFull
from service.cluster.redis_conn import unavailable
from service.errors import Conflict, LimitExceeded
from service.jobs import delete_unused_log, drop_orphan_models

if TYPE_CHECKING:
    from redis import Redis

__all__ = ["QUEUE", "TASK", "RQJobs"]

#: the RQ queue's name (workers listen on it)
QUEUE = "koopnav"
#: what a worker runs (by name: a replica never imports the worker's code)
TASK = "service.cluster.tasks.run"
ON_FAILURE = "service.cluster.tasks.on_failure"
#: a reservation not released within this long (ms) is dropped: its replica died mid-upload
RESERVATION_MS = 10 * 60 * 1000

# KEYS: queue list, started registry, scheduled registry, reservations, intermediate list.
# ARGV: cap, token, now ms, expiry ms. 1 = reserved, 0 = full.
# A worker takes a job off the queue by LMOVE into "<queue>:intermediate" and only then adds
# its execution ("<job id>:<execution id>") to the started registry (rq.worker: dequeue, then
# prepare_execution, then fork; the horse LREMs it from the intermediate list later). A job in
# the intermediate list whose execution is not registered yet still holds its slot; one in both
# counts once.
_RESERVE = """
redis.call('ZREMRANGEBYSCORE', KEYS[4], '-inf', ARGV[3])
local started = redis.call('ZRANGE', KEYS[2], 0, -1)
local used = redis.call('LLEN', KEYS[1]) + #started
    + redis.call('ZCARD', KEYS[3]) + redis.call('ZCARD', KEYS[4])
local registered = {}
for _, key in ipairs(started) do registered[string.match(key, '^[^:]*')] = true end
for _, id in ipairs(redis.call('LRANGE', KEYS[5], 0, -1)) do
    if not registered[id] then used = used + 1 end
end
if used >= tonumber(ARGV[1]) then return 0 end
redis.call('ZADD', KEYS[4], ARGV[4], ARGV[2])
return 1
"""


class RQJobs:
    """:class:`service.jobs.JobQueue` on an RQ queue (module doc)."""

    def __init__(self, store: Store, redis: Redis, *, prefix: str = "koopnav",
                 max_queued_jobs: int = 16, max_job_seconds: float = 3600.0,
                 retries: int = 1) -> None:
        from rq import Queue
        from rq.registry import ScheduledJobRegistry, StartedJobRegistry
        from rq.serializers import JSONSerializer

        self.store = store
        self.redis = redis
        self.max_queued_jobs = max_queued_jobs
        self.max_job_seconds = max_job_seconds
        self.retries = retries
        # JSON, not RQ's default pickle: what a replica reads back from Redis is data only
        self.queue = Queue(QUEUE, connection=redis, serializer=JSONSerializer)
        self._counted = [self.queue.key, StartedJobRegistry(queue=self.queue).key,
                         ScheduledJobRegistry(queue=self.queue).key,  # type: ignore[no-untyped-call]  # rq leaves it unannotated
                         f"{prefix}:reservations", self.queue.intermediate_queue_key]
        self._reserve = redis.register_script(_RESERVE)
        self._refs_key = f"{prefix}:refs"

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Nothing to recover: RQ finds jobs whose worker died (see the module doc)."""
        self.store.ensure_reserve()

    def shutdown(self) -> None:
        """Jobs belong to the queue's workers, not to this replica: they run on."""

    # ------------------------------------------------------------------ submission

    def _full(self) -> LimitExceeded:
        return LimitExceeded(f"{self.max_queued_jobs} jobs are already queued or running in "
                             "the cluster; retry later", retry_after=10)

    @contextlib.contextmanager
    def reservation(self) -> Iterator[None]:
        """Hold one cluster-wide queue slot while a submission stores its uploads."""
        token = secrets.token_hex(8)
        now = int(time.time() * 1000)
        with unavailable("reserving a job slot"):
            ok = self._reserve(keys=self._counted, args=[self.max_queued_jobs, token, now,
                                                         now + RESERVATION_MS])
        if not ok:
            raise self._full()
        try:
            yield
        finally:
            with contextlib.suppress(Exception), unavailable("releasing a job slot"):
                self.redis.zrem(self._counted[3], token)

    @contextlib.contextmanager
    def _refs(self) -> Iterator[None]:
        """The cluster-wide lock between job creation and log deletion (redis-py's Lock: a
        token checked on release, and a timeout, so a replica that died holding it frees it)."""
        with unavailable("taking the job lock"):
            lock = self.redis.lock(self._refs_key, timeout=30, blocking_timeout=15)
            if not lock.acquire():
                raise Conflict("the cluster's job lock is busy; retry", field=None)
        try:
            yield
        finally:
            with contextlib.suppress(Exception):
                lock.release()

    def submit(self, kind: str, request: dict[str, Any] | Callable[[], dict[str, Any]],
               *, reserved: bool = False) -> dict[str, Any]:
        """Persist a queued job record and enqueue it on RQ; returns the record."""
        slot = contextlib.nullcontext() if reserved else self.reservation()
        with slot, self._refs():
            req = request() if callable(request) else request
            if not self.store.ensure_reserve():
                raise StoreFull("the store's disk is full: no job can be queued until space "
                                "is freed on the store's disk")
            record = self.store.create_job(kind, req)
            try:
                self._enqueue(record["id"])
            except BaseException:
                with contextlib.suppress(StoreError):
                    self.store.delete_job(record["id"])
                raise
        return record

    def _enqueue(self, job_id: str) -> None:
        from rq import Callback, Retry

        with unavailable("queueing the job"):
            self.queue.enqueue(
                TASK, job_id, job_id=job_id, description=f"koopnav {job_id}",
                job_timeout=max(1, int(self.max_job_seconds)),
                retry=Retry(max=self.retries) if self.retries else None,
                on_failure=Callback(ON_FAILURE), result_ttl=3600, failure_ttl=7 * 86_400)

    # ------------------------------------------------------------------ logs, cancel, delete

    def jobs_using_log(self, log_id: str) -> list[str]:
        """Active jobs (any replica's: their records are in the shared store) naming the log."""
        return [r["id"] for r in self.store.list_jobs().items
                if r.get("status") in ACTIVE_STATUSES
                and log_id in ((r.get("request") or {}).get("logs") or [])]

    def delete_log(self, log_id: str) -> None:
        with self._refs():
            delete_unused_log(self.store, log_id, self.jobs_using_log)

    def cancel(self, job_id: str) -> dict[str, Any]:
        """The record first (``cancelled``: the store then refuses the worker's writes), then
        RQ: a queued job is cancelled, a running one's work horse killed by its worker."""
        from rq.command import send_stop_job_command
        from rq.exceptions import InvalidJobOperation, NoSuchJobError
        from rq.job import Job, JobStatus
        from rq.serializers import JSONSerializer

        record = self.store.get_job(job_id)
        if record.get("status") not in ACTIVE_STATUSES:
            raise Conflict(f"job {job_id} has already {record['status']}; only queued or "
                           "running jobs can be cancelled", field="id")
        record = self.store.update_job(job_id, status="cancelled", message="cancelled",
                                       error="cancelled by request")
        if record["status"] != "cancelled":
            raise Conflict(f"job {job_id} has already {record['status']}; only queued or "
                           "running jobs can be cancelled", field="id")
        with unavailable("cancelling the job"):
            try:
                job = Job.fetch(job_id, connection=self.redis, serializer=JSONSerializer)
                if job.get_status() == JobStatus.STARTED:
                    send_stop_job_command(self.redis, job_id, serializer=JSONSerializer)
                else:
                    job.cancel()
            except (NoSuchJobError, InvalidJobOperation):
                pass  # already gone from the queue: the record is what counts
        drop_orphan_models(self.store, job_id)
        return record

    def delete(self, job_id: str) -> None:
        record = self.store.get_job(job_id)
        if record.get("status") in ACTIVE_STATUSES:
            with contextlib.suppress(Conflict):
                self.cancel(job_id)
        self.store.delete_job(job_id)
