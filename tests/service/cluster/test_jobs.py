"""RQJobs' cluster-wide queue cap against a real redis-server and RQ's own worker code.

A worker takes a job in two steps (``rq.Queue.dequeue_any`` moves it into the queue's
intermediate list, then ``rq.executions.prepare_execution`` registers it as started); the cap
must count the job through both, and once only while it is in both lists."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from models_store import Store
from service.cluster.jobs import RQJobs
from service.cluster.redis_conn import connect
from service.errors import LimitExceeded
from tests.helpers import redis_server


@pytest.fixture()
def jobs(tmp_path: Path) -> Iterator[RQJobs]:
    with redis_server(tmp_path / "redis") as url:
        yield RQJobs(Store(tmp_path / "store"), connect(url), max_queued_jobs=2)


def _reserves(jobs: RQJobs) -> bool:
    try:
        with jobs.reservation():
            return True
    except LimitExceeded:
        return False


def test_a_job_a_worker_has_taken_holds_its_slot_until_it_ends(jobs: RQJobs) -> None:
    from rq import Queue, Worker
    from rq.executions import prepare_execution

    first = jobs.submit("fit", {"logs": []})
    jobs.submit("fit", {"logs": []})
    assert not _reserves(jobs)  # 2 queued, cap 2

    taken = Queue.dequeue_any([jobs.queue], timeout=None, connection=jobs.redis,
                              serializer=jobs.queue.serializer)
    assert taken is not None and taken[0].id == first["id"]
    assert jobs.redis.llen(jobs.queue.key) == 1  # off the queue, not yet started
    assert not _reserves(jobs)

    worker = Worker([jobs.queue], connection=jobs.redis, serializer=jobs.queue.serializer)
    prepare_execution(worker, taken[0])  # now started, and still in the intermediate list
    assert jobs.redis.lrange(jobs.queue.intermediate_queue_key, 0, -1) == [
        first["id"].encode()]
    assert not _reserves(jobs)
    jobs.max_queued_jobs = 3
    assert _reserves(jobs)  # counted once, not twice
