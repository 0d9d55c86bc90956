"""``koopnav-worker``: a fit-job worker of a cluster (an RQ worker on the ``koopnav`` queue).

    KOOPNAV_REDIS_URL=redis://10.0.0.5:6379/0 koopnav-worker --store /mnt/koopnav-store

Run one or more per machine, on any machine that reaches the Redis and mounts the shared store
(docs/scaling.md). Each takes the store's *shared* owner lock, so a single-machine server
cannot start on that store (and recover "interrupted" jobs that are in fact running here).

RQ's worker, with koopnav's liveness (:class:`KoopnavWorker`):

* its heartbeat comes every ``KOOPNAV_WORKER_HEARTBEAT_S`` (default 5 s) and a job's execution
  expires after 3 of them without one (RQ adds a fixed 60 s, which would leave a dead machine's
  job "running" for over a minute); its maintenance, which finds those abandoned jobs and
  retries or fails them, runs every heartbeat period;
* a job's death is written into the job's record (:func:`service.cluster.tasks.record_failure`):
  ``queued`` again with the reason when RQ retries it, ``failed`` with the reason when it does
  not; a job stopped on request was already recorded ``cancelled`` by the replica.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from typing import Any

from pydantic import ValidationError

from models_store import Store, StoreLocked
from service.cluster import tasks
from service.cluster.jobs import QUEUE
from service.cluster.redis_conn import connect
from service.core.config import Settings

__all__ = ["main", "worker_class"]

log = logging.getLogger("koopnav.worker")


def worker_class(heartbeat_s: int) -> type[Any]:
    """RQ's forking ``Worker`` with koopnav's liveness (module doc); rq is imported here so
    that nothing but a worker loads it."""
    from rq import Worker
    from rq.job import Job, JobStatus

    class KoopnavWorker(Worker):
        def get_heartbeat_ttl(self, job: Job, working_time: float = 0.0) -> int:
            if job.timeout and job.timeout > 0:
                return int(max(1, min(job.timeout - working_time, heartbeat_s))) + 2 * heartbeat_s
            return 3 * heartbeat_s

        def handle_job_failure(self, job: Job, queue: Any, started_job_registry: Any = None,
                               exc_string: str = "", execution: Any = None) -> None:
            super().handle_job_failure(job, queue, started_job_registry=started_job_registry,
                                       exc_string=exc_string, execution=execution)
            status = job.get_status(refresh=True)
            if status == JobStatus.STOPPED:
                return  # cancelled on request: the replica wrote the record first
            reason = (exc_string or "the job failed").strip().rstrip(";")
            tasks.record_failure(job.id, reason, retrying=status in (JobStatus.QUEUED,
                                                                     JobStatus.SCHEDULED))

    return KoopnavWorker


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="koopnav-worker", description=__doc__.split("\n")[0])
    parser.add_argument("--store", default=None, help="the shared store directory (default "
                        "$KOOPNAV_STORE)")
    parser.add_argument("--redis-url", default=None, help="default $KOOPNAV_REDIS_URL")
    parser.add_argument("--name", default=None, help="worker name (default: RQ's, unique)")
    parser.add_argument("--burst", action="store_true", help="exit when the queue is empty")
    parser.add_argument("--log-level", default="info")
    args = parser.parse_args(argv)
    overrides = {k: v for k, v in (("store", args.store), ("redis_url", args.redis_url))
                 if v is not None}
    try:
        settings = Settings(**overrides)
    except ValidationError as exc:
        parser.error(str(exc))
    if not settings.redis_url:
        parser.error("a queue worker needs KOOPNAV_REDIS_URL (or --redis-url)")
    logging.basicConfig(level=args.log_level.upper(),
                        format="%(levelname)s %(name)s: %(message)s")
    store = Store(settings.store)
    try:
        store.acquire_owner(shared=True)
    except StoreLocked as exc:
        print(f"koopnav-worker: error: {exc.message}", file=sys.stderr)
        return 2
    hb = settings.worker_heartbeat_s
    tasks.configure(str(store.root), nice=settings.fit_worker_nice, heartbeat_s=hb)
    redis = connect(settings.redis_url, max(settings.redis_timeout_s, hb + 15.0))
    from rq import Queue
    from rq.serializers import JSONSerializer

    worker = worker_class(hb)(
        [Queue(QUEUE, connection=redis, serializer=JSONSerializer)], connection=redis,
        name=args.name, job_monitoring_interval=hb, maintenance_interval=hb,
        worker_ttl=hb + 15, serializer=JSONSerializer)
    worker.work(burst=args.burst, logging_level=args.log_level.upper())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
