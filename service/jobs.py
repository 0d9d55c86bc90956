"""Fit and sweep jobs, run in worker processes so the event loop never does numerical work.

The job record in the store is the single source of truth, and its lifecycle is the store's
(``models_store.JOB_TRANSITIONS``): the HTTP process creates it ``queued``, the worker moves it
to ``running`` (with throttled progress) and ``succeeded``/``failed``; the HTTP process marks it
``failed`` when the worker dies or runs past ``max_job_seconds``, and ``cancelled`` on
``DELETE /v1/jobs/{id}``. Models a job stored but did not finish with are deleted.

One process per job, ``spawn``ed (not forked: the server holds threads and sockets a fork would
copy in an undefined state, and torch is not fork-safe), by one supervisor thread
(:class:`JobManager`) that also watches them; killing a job's process stops exactly that job.
Worker liveness is tied to the server in one place, :func:`_watch_parent` (called first in
every worker): the worker asks the kernel for SIGKILL when its parent dies
(``PR_SET_PDEATHSIG``, Linux) and also watches a pipe whose other end only the server holds;
when the server dies, however it dies, the pipe reads EOF and the worker exits. So no worker
outlives its server to write into a store that a new server has taken over.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import math
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import Any, Protocol, runtime_checkable

from threadpoolctl import threadpool_limits

from models_store import ACTIVE_STATUSES, ObjectNotFound, Store, StoreError, StoreFull
from service.errors import Conflict, InvalidInput, KoopnavError, LimitExceeded, NotFound
from service.koopman.fitting import FitResult, leaderboard, run_fit, run_sweep
from service.koopman.models import label, lift_dim
from service.koopman.models.base import Progress
from service.koopman.models.mlp import parameter_count
from service.koopman.spec import DatasetSpec, ModelSpec
from service.koopman.trajectory import Trajectory
from service.logs import ingest_logs, load_trajectory
from service.robot import RobotProfile, common_profile, stored_profile

log = logging.getLogger("koopnav.jobs")

INTERRUPTED = "interrupted: the server restarted"
STOPPED = "interrupted: the server stopped"
WORKER_DIED = ("internal error: the worker process running this job died (out of memory or "
               "crashed)")
#: how often the supervisor looks at its workers (s) when nothing wakes it earlier
SUPERVISOR_TICK_S = 0.2
#: exit code of a worker whose server went away
_ORPHANED = 70
#: expected seconds to store one model of a sweep (an fsynced npz and sidecar): 54 models took
#: 1.6 s on this project's machine; it weights that stage of the sweep's progress
MODEL_STORE_S = 0.03
#: at most one progress write per this many seconds (each write is an fsynced file replace)
PROGRESS_INTERVAL_S = 0.5


def lower_priority(increment: int) -> None:
    """Worker initializer: fits yield the CPU to the HTTP process.

    On a small machine a fit saturates a core for seconds to minutes; the planner's requests
    (MPC steps at 10 Hz) must not queue behind it. Niceness only lowers priority, so this is
    safe without privileges; it is best-effort where the OS refuses.
    """
    with contextlib.suppress(OSError, AttributeError):
        os.nice(increment)
    # BLAS threads of a worker would otherwise compete with the server for both cores.
    threadpool_limits(1)


def error_message(exc: BaseException) -> str:
    """The text a failed job reports: our own messages (and the store's) verbatim, anything
    else labelled."""
    if isinstance(exc, KoopnavError | StoreError):
        return exc.message
    return f"internal error: {type(exc).__name__}: {exc}"


def model_meta(result: Any, *, job_id: str, log_ids: list[str], dt: float,
               robot: dict[str, Any] | None = None) -> dict[str, Any]:
    """Sidecar metadata of one fitted model (everything GET /v1/models/{id} shows).

    ``robot``: the fit's robot profile (``service.robot``); None (jobs queued before profiles
    existed) leaves it out, and the model then reads as g1."""
    info = dict(result.info() or {})
    meta: dict[str, Any] = {
        "kind": result.spec.kind,
        "label": result.label,
        "spec": result.spec.to_dict(),
        "dataset": result.dataset,
        "metrics": result.metrics,
        "transitions": result.transitions,
        "fit_seconds": result.fit_seconds,
        "lift_dim": result.lift_dim if result.lift_dim is not None else info.get("lift_dim"),
        "state_dim": info.pop("state_dim", None),
        "dt": dt,
        "A": info.pop("A", None),
        "B": info.pop("B", None),
        "eigenvalues": info.pop("eigenvalues", None),
        "clipping": info.pop("clipping", None),
        "job_id": job_id,
        "log_ids": log_ids,
    }
    info.pop("lift_dim", None)
    meta["info"] = info  # whatever else the model reports, kept verbatim
    if robot is not None:
        meta["robot"] = robot
    return meta


def die_with_parent(parent_pid: int) -> None:
    """Ask the kernel for SIGKILL when the parent dies (``PR_SET_PDEATHSIG``, Linux), and exit
    now if it already has. Also used by the queue worker's work horses (service.cluster)."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    if os.getppid() != parent_pid:  # the parent died before the line above ran
        os._exit(_ORPHANED)


def _watch_parent(conn: Connection, parent_pid: int) -> None:
    """Tie this worker's life to its server's (the one place that does; see the module doc)."""
    die_with_parent(parent_pid)

    def wait_for_eof() -> None:
        with contextlib.suppress(EOFError, OSError):
            conn.recv_bytes()  # the server never sends: this returns only at EOF
        os._exit(_ORPHANED)

    threading.Thread(target=wait_for_eof, name="koopnav-parent-watch", daemon=True).start()


def worker_main(store_root: str, job_id: str, conn: Connection, parent_pid: int,
                nice: int) -> None:
    """Entry point of a job's process (module level, so ``spawn`` can import it)."""
    _watch_parent(conn, parent_pid)
    lower_priority(nice)
    run_job(store_root, job_id)


def run_job(store_root: str, job_id: str, *, retry: bool = False,
            describe: Callable[[BaseException], str] = error_message) -> None:
    """Worker entry point (module level, so it pickles): run one job to completion.

    Never raises for a job-level failure; the outcome is written to the job record.
    ``retry``: the job may be found ``running`` (a queue re-running it after the worker of an
    earlier attempt died); otherwise only a ``queued`` job is run. ``describe`` words the error
    of a failure (a queue's own time-limit exception, say).
    """
    store = Store(store_root)
    attempt: dict[str, Any] = {}
    try:
        _run_job(store, job_id, attempt, retry=retry)
    except Exception as exc:  # any failure belongs to this job, not to the worker
        if not isinstance(exc, KoopnavError | StoreError):
            log.exception("job %s failed", job_id)
        store.update_job(job_id, expect=attempt, status="failed", error=describe(exc),
                         message="failed")


def start_attempt(store: Store, job_id: str, *, retry: bool = False) -> dict[str, Any] | None:
    """Move a job to ``running`` as a new attempt; ``{"attempt": n}`` (what every later write
    of this attempt expects, so that an attempt given up on cannot write), or None when the
    job is not there to be run (finished, cancelled, or taken by another attempt)."""
    record = store.get_job(job_id)
    runnable = ("queued", "running") if retry else ("queued",)
    if record["status"] not in runnable:
        return None  # already failed (e.g. marked interrupted) or picked up twice
    attempt = int(record.get("attempt") or 0) + 1
    new = store.update_job(job_id, expect={"status": record["status"],
                                           "attempt": record.get("attempt")},
                           status="running", attempt=attempt, message="loading logs",
                           progress=0.0)
    if new.get("attempt") != attempt or new.get("status") != "running":
        return None
    return {"attempt": attempt}


def _run_job(store: Store, job_id: str, attempt: dict[str, Any], *, retry: bool = False) -> None:
    started = start_attempt(store, job_id, retry=retry)
    if started is None:
        return
    attempt.update(started)
    record = store.get_job(job_id)
    request, kind = record["request"], record["kind"]
    log_ids: list[str] = list(request["logs"])
    trajs = [load_trajectory(store, i) for i in log_ids]
    dataset = DatasetSpec(**request.get("dataset", {}))

    last = 0.0
    shown = [0.0]  # the last fraction reported, written or not

    def progress(fraction: float, message: str) -> None:
        nonlocal last
        shown[0] = fraction
        now = time.monotonic()
        if now - last < PROGRESS_INTERVAL_S:
            return
        last = now
        with contextlib.suppress(StoreFull):  # progress is optional; the result is not
            store.update_job(job_id, expect=attempt,
                             progress=max(0.0, min(1.0, float(fraction))), message=message)

    if kind == "fit":
        _finish_fit(store, job_id, attempt, trajs, request, dataset, progress)
    else:
        _finish_sweep(store, job_id, attempt, trajs, request, dataset, progress, shown)


def _finish_fit(store: Store, job_id: str, attempt: dict[str, Any], trajs: list[Trajectory],
                request: dict[str, Any], dataset: DatasetSpec, progress: Progress) -> None:
    """One fit: fit, store the model, mark the job succeeded (fenced by ``attempt``)."""
    spec = ModelSpec.from_dict(request.get("model") or {})
    result = run_fit(trajs, spec, dataset, progress=progress)
    _succeed(store, job_id, attempt, [_put_model(store, job_id, request, dataset, result)])


def _put_model(store: Store, job_id: str, request: dict[str, Any], dataset: DatasetSpec,
               result: FitResult) -> str:
    """Store one fitted model with its record; its id."""
    meta = model_meta(result, job_id=job_id, log_ids=list(request["logs"]), dt=dataset.dt,
                      robot=request.get("robot"))
    return str(store.put_model(result.model.to_arrays(), meta)["id"])


def _succeed(store: Store, job_id: str, attempt: dict[str, Any], ids: list[str],
             **extra: Any) -> None:
    """Mark the job succeeded with its models (fenced by ``attempt``)."""
    store.update_job(job_id, expect=attempt, status="succeeded", progress=1.0, message="done",
                     model_id=ids[0] if ids else None, model_ids=ids, **extra)


def _finish_sweep(store: Store, job_id: str, attempt: dict[str, Any], trajs: list[Trajectory],
                  request: dict[str, Any], dataset: DatasetSpec, progress: Progress,
                  shown: list[float]) -> None:
    """A sweep: fit every family member, store each model (the progress's last stage), then
    mark the job succeeded with the leaderboard (fenced by ``attempt``)."""
    base = ModelSpec.from_dict(request["model"]) if request.get("model") else None
    # storing the models is the sweep's last stage of the progress (MODEL_STORE_S each)
    results = run_sweep(trajs, dataset, base=base, progress=progress, after_each=MODEL_STORE_S)
    start, ids = shown[0], []
    for i, r in enumerate(results):
        ids.append(_put_model(store, job_id, request, dataset, r))
        progress(start + (1.0 - start) * (i + 1) / len(results),
                 f"storing model {i + 1}/{len(results)}")
    rows = leaderboard(results)
    if len(rows) == len(ids):
        # leaderboard() keeps the order of its input (sorted by rmse_phys)
        for row, mid in zip(rows, ids, strict=True):
            row.setdefault("model_id", mid)
    _succeed(store, job_id, attempt, ids, leaderboard=rows)


@runtime_checkable
class JobQueue(Protocol):
    """What the routes ask of the jobs: :class:`JobManager` (this machine's worker processes)
    or :class:`service.cluster.jobs.RQJobs` (a distributed queue)."""

    def start(self) -> None: ...

    def shutdown(self) -> None: ...

    def reservation(self) -> contextlib.AbstractContextManager[None]: ...

    def submit(self, kind: str, request: dict[str, Any] | Callable[[], dict[str, Any]],
               *, reserved: bool = False) -> dict[str, Any]: ...

    def delete_log(self, log_id: str) -> None: ...

    def cancel(self, job_id: str) -> dict[str, Any]: ...

    def delete(self, job_id: str) -> None: ...


@dataclass
class _Worker:
    """A running job's process, the server's end of its parent pipe, and its start time."""

    process: BaseProcess
    pipe: Connection
    started: float


class JobManager:
    """Queues jobs, runs each in its own process, watches, times out and cancels them.

    All bookkeeping is in memory under one lock and mirrors the store: ``_queue`` (queued job
    ids, FIFO), ``_starting`` (taken off the queue, worker process starting), ``_running``
    (job id -> worker), ``_reserved`` (slots held by submissions still
    storing their uploads) and ``_logs`` (active job -> its log ids, for the delete guard).
    The store's owner lock (``Store.acquire_owner``) makes this process the only one that
    queues, so the in-memory view is complete.
    """

    def __init__(
        self,
        store: Store,
        *,
        max_workers: int = 1,
        max_queued_jobs: int = 16,
        worker_nice: int = 10,
        max_job_seconds: float = 3600.0,
    ) -> None:
        self.store = store
        self.max_workers = max_workers
        self.worker_nice = worker_nice
        self.max_queued_jobs = max_queued_jobs
        self.max_job_seconds = max_job_seconds
        self._ctx = multiprocessing.get_context("spawn")
        self._queue: deque[str] = deque()
        self._running: dict[str, _Worker] = {}
        self._logs: dict[str, list[str]] = {}
        self._reserved = 0
        #: jobs taken off ``_queue`` whose worker process is being started (not yet in
        #: ``_running``); they still hold their slot
        self._starting: set[str] = set()
        #: jobs whose failure could not be written yet (full disk): retried every tick
        self._unwritten: dict[str, str] = {}
        self._lock = threading.Lock()
        #: serialises "these logs exist -> a job uses them" against "unused -> delete the log"
        self._refs = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Fail jobs a previous server left behind, then start the supervisor thread."""
        self.recover_interrupted()
        self.store.ensure_reserve()
        if self._thread is None:
            self._stop.clear()
            # Processes are started from this one long-lived thread only: PR_SET_PDEATHSIG
            # fires when the *thread* that started a child exits, and request threads come
            # and go.
            self._thread = threading.Thread(target=self._supervise, name="koopnav-jobs",
                                            daemon=True)
            self._thread.start()

    def shutdown(self) -> None:
        """Stop the supervisor and kill every worker; their jobs are marked interrupted."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
            self._thread = None
        with self._lock:
            running, self._running = self._running, {}
            queued = list(self._queue)
            self._queue.clear()
        for worker in running.values():
            _kill(worker)
        for job_id in [*running, *queued]:
            with contextlib.suppress(StoreError):
                self.store.update_job(job_id, status="failed", error=STOPPED, message="failed")
                self._drop_orphan_models(job_id)

    def recover_interrupted(self) -> list[str]:
        """Mark every queued or running job failed; used once at start-up."""
        failed = []
        for record in self.store.list_jobs().items:
            if record.get("status") in ACTIVE_STATUSES:
                self.store.update_job(
                    record["id"], status="failed", error=INTERRUPTED, message="failed"
                )
                self._drop_orphan_models(record["id"])
                failed.append(record["id"])
        if failed:
            log.warning("marked %d interrupted job(s) failed: %s", len(failed), ", ".join(failed))
        return failed

    # ------------------------------------------------------------------ submission

    def active_count(self) -> int:
        """Queued + running jobs, plus slots held by submissions in progress."""
        with self._lock:
            return self._used()

    def _used(self) -> int:
        """Slots in use (the caller holds ``_lock``): a job counts from its submission until
        it is reaped, including while its worker process starts (a process start takes tens of
        milliseconds, and a submission in that gap once went over the cap)."""
        return len(self._queue) + len(self._starting) + len(self._running) + self._reserved

    def jobs_using_log(self, log_id: str) -> list[str]:
        """Ids of queued or running jobs whose request names ``log_id`` (a job whose record
        has finished no longer counts, even while its process is still exiting)."""
        with self._lock:
            candidates = [j for j, logs in self._logs.items() if log_id in logs]
        out = []
        for job_id in candidates:
            with contextlib.suppress(StoreError):
                if self.store.get_job(job_id).get("status") not in ACTIVE_STATUSES:
                    continue
            out.append(job_id)
        return out

    def check_capacity(self) -> None:
        """Raise LimitExceeded when the queue is full (a hint; :meth:`reservation` decides)."""
        if self.active_count() >= self.max_queued_jobs:
            raise self._full()

    def _full(self) -> LimitExceeded:
        return LimitExceeded(
            f"{self.max_queued_jobs} jobs are already queued or running; retry later",
            retry_after=10,
        )

    @contextlib.contextmanager
    def reservation(self) -> Iterator[None]:
        """Hold one queue slot while a submission stores its uploads (atomic with the count,
        so concurrent submissions can never exceed ``max_queued_jobs``)."""
        with self._lock:
            if self._used() >= self.max_queued_jobs:
                raise self._full()
            self._reserved += 1
        try:
            yield
        finally:
            with self._lock:
                self._reserved -= 1

    def submit(self, kind: str, request: dict[str, Any] | Callable[[], dict[str, Any]],
               *, reserved: bool = False) -> dict[str, Any]:
        """Persist a queued job and queue it; returns the job record.

        ``request`` may be a function that validates and builds the request (checking that its
        logs exist): it then runs under the same lock as :meth:`delete_log`, so no log can
        disappear between that check and the job's creation. ``reserved``: the caller holds a
        :meth:`reservation`, which this job takes over.
        """
        with self._refs:
            req = request() if callable(request) else request
            with self._lock:
                if self._used() - (1 if reserved else 0) >= self.max_queued_jobs:
                    raise self._full()
            if not self.store.ensure_reserve():
                raise StoreFull("the store's disk is full: no job can be queued until space "
                                "is freed on the store's disk")
            record = self.store.create_job(kind, req)
            with self._lock:
                self._queue.append(record["id"])
                self._logs[record["id"]] = list(req.get("logs") or [])
        self._wake.set()
        return record

    def delete_log(self, log_id: str) -> None:
        """Delete a stored log unless a queued or running job needs it (Conflict, 409)."""
        with self._refs:
            delete_unused_log(self.store, log_id, self.jobs_using_log)

    def cancel(self, job_id: str) -> dict[str, Any]:
        """Cancel a queued or running job (a running one's process is killed); returns the
        record. Conflict (409) when the job has already finished."""
        record = self.store.get_job(job_id)  # 404 for an unknown id
        if record.get("status") not in ACTIVE_STATUSES:
            raise Conflict(f"job {job_id} has already {record['status']}; only queued or "
                           "running jobs can be cancelled", field="id")
        with self._lock:
            queued = job_id in self._queue
            if queued:
                self._queue.remove(job_id)
            worker = self._running.pop(job_id, None)
        # The record first: once it reads "cancelled", the store refuses the worker's writes.
        record = self.store.update_job(job_id, status="cancelled", message="cancelled",
                                       error="cancelled by request")
        if worker is not None:
            _kill(worker)
        with self._lock:
            self._logs.pop(job_id, None)
        if record["status"] != "cancelled":
            raise Conflict(f"job {job_id} has already {record['status']}; only queued or "
                           "running jobs can be cancelled", field="id")
        self._drop_orphan_models(job_id)
        self._wake.set()
        return record

    def delete(self, job_id: str) -> None:
        """Remove a job's record; a queued or running job is cancelled first (its worker is
        killed), so nothing writes to a record that is gone. Models it finished are kept."""
        record = self.store.get_job(job_id)
        if record.get("status") in ACTIVE_STATUSES:
            with contextlib.suppress(Conflict):  # it may finish meanwhile: then just delete
                self.cancel(job_id)
        self.store.delete_job(job_id)

    # ------------------------------------------------------------------ the supervisor

    def _supervise(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(SUPERVISOR_TICK_S)
            self._wake.clear()
            if self._stop.is_set():
                return
            try:
                self._reap()
                self._start_queued()
                self._write_pending()
            except Exception:  # the supervisor must outlive any one job's trouble
                log.exception("job supervisor error")

    def _reap(self) -> None:
        """Finish jobs whose worker exited; kill and fail those past the time limit."""
        now = time.monotonic()
        with self._lock:
            items = list(self._running.items())
        for job_id, worker in items:
            over = now - worker.started > self.max_job_seconds
            if worker.process.is_alive() and not over:
                continue
            if over:
                _kill(worker)
            else:
                worker.process.join(timeout=1)
                worker.pipe.close()
            with self._lock:
                self._running.pop(job_id, None)
                self._logs.pop(job_id, None)
            if over:
                reason = (f"the job ran past its time limit of {self.max_job_seconds:g} s "
                          "(KOOPNAV_MAX_JOB_SECONDS) and was stopped")
            else:
                reason = f"{WORKER_DIED} (exit code {worker.process.exitcode})"
            self._fail_if_active(job_id, reason)

    def _fail_if_active(self, job_id: str, reason: str) -> None:
        try:
            record = self.store.get_job(job_id)
            if record.get("status") in ACTIVE_STATUSES:
                self.store.update_job(job_id, status="failed", error=reason, message="failed")
            if self.store.get_job(job_id).get("status") != "succeeded":
                self._drop_orphan_models(job_id)
        except StoreFull:
            self._unwritten[job_id] = reason  # retried every tick until the disk has room
        except StoreError:
            log.exception("could not finish job %s", job_id)

    def _write_pending(self) -> None:
        for job_id, reason in list(self._unwritten.items()):
            del self._unwritten[job_id]
            self._fail_if_active(job_id, reason)

    def _start_queued(self) -> None:
        while True:
            with self._lock:
                if len(self._running) >= self.max_workers or not self._queue:
                    return
                job_id = self._queue.popleft()
                self._starting.add(job_id)
            try:
                worker = self._spawn(job_id)
            except Exception as exc:
                log.exception("could not start a worker for job %s", job_id)
                with self._lock:
                    self._starting.discard(job_id)
                    self._logs.pop(job_id, None)
                self._fail_if_active(job_id, "internal error: no worker process could be "
                                     f"started for this job ({type(exc).__name__})")
                continue
            with self._lock:
                self._starting.discard(job_id)
                if job_id in self._logs:  # not cancelled while it started
                    self._running[job_id] = worker
                    continue
            _kill(worker)

    def _spawn(self, job_id: str) -> _Worker:
        theirs, ours = self._ctx.Pipe(duplex=False)
        proc = self._ctx.Process(
            target=worker_main,
            args=(str(self.store.root), job_id, theirs, os.getpid(), self.worker_nice),
            name=f"koopnav-{job_id}",
            daemon=True,
        )
        proc.start()
        theirs.close()  # only the worker holds the read end; EOF on it = the server is gone
        return _Worker(proc, ours, time.monotonic())

    def _drop_orphan_models(self, job_id: str) -> None:
        drop_orphan_models(self.store, job_id)


def delete_unused_log(store: Store, log_id: str, jobs_using: Callable[[str], list[str]]
                      ) -> None:
    """Delete a log (404 if there is none) unless ``jobs_using(log_id)`` names an active job
    (Conflict, 409). The caller holds the lock job creation takes."""
    store.get_log_meta(log_id)  # 404 first
    busy = jobs_using(log_id)
    if busy:
        raise Conflict(f"log {log_id} is used by active job {busy[0]}", field="id")
    store.delete_log(log_id)


def drop_orphan_models(store: Store, job_id: str) -> None:
    """Delete models a job stored without finishing (killed mid-sweep, cancelled)."""
    try:
        keep = set(store.get_job(job_id).get("model_ids") or [])
        if store.get_job(job_id).get("status") == "succeeded":
            return
        for meta in store.list_models().items:
            if meta.get("job_id") == job_id and meta["id"] not in keep:
                with contextlib.suppress(StoreError):
                    store.delete_model(meta["id"])
    except StoreError:
        log.exception("could not remove the models of job %s", job_id)


def _kill(worker: _Worker) -> None:
    """SIGKILL a worker and reap it (a fit in C code would not see a gentler signal soon)."""
    if worker.process.is_alive():
        with contextlib.suppress(OSError, AttributeError):
            worker.process.kill()
    worker.process.join(timeout=10)
    worker.pipe.close()


def check_lift_dim(spec: ModelSpec, kind: str, max_lift_dim: int) -> None:
    """Refuse a fit (or a sweep, whose largest grid member is Poly3+Cross+Trig with phase)
    whose lifted dimension would exceed ``max_lift_dim``; the field is ``model.poly_degree``,
    the knob that moves the dimension most."""
    if kind == "sweep":
        spec = replace(spec, kind="koopman", poly_degree=3, cross=True, trig=True, phase=True)
    dim = lift_dim(spec)
    if dim is not None and dim > max_lift_dim:
        what = "the sweep's largest model" if kind == "sweep" else "this model"
        raise InvalidInput(
            f"{what} ({label(spec)}) has lifted dimension {dim}, above the limit of "
            f"{max_lift_dim} (KOOPNAV_MAX_LIFT_DIM); lower poly_degree or drop cross/trig",
            field="model.poly_degree",
        )


@dataclass(frozen=True)
class FitLimits:
    """What one fit or sweep spec may ask for (``Settings.max_lift_dim``, ``max_mlp_*``)."""

    max_lift_dim: int | None = None
    max_mlp_work: float = math.inf
    max_mlp_steps: float = math.inf


def mlp_parameters(spec: ModelSpec, state_dim: int = 9, outputs: int = 6) -> int:
    """Weights and biases of the MLP baseline for ``spec`` (inputs: state + phase + commands)."""
    return parameter_count(spec, state_dim + 3, outputs)


def check_mlp_work(spec: ModelSpec, kind: str, limits: FitLimits) -> None:
    """Refuse MLP training a worker would hold for hours: epochs x training samples x
    parameters above ``max_mlp_work`` multiply-adds, or epochs x batches above
    ``max_mlp_steps`` optimiser steps. Checked from the spec alone (the training set is at most
    ``max_train_samples``), so before anything is queued. A sweep trains the MLP too."""
    if spec.kind != "mlp" and kind != "sweep":
        return
    work = float(spec.epochs) * spec.max_train_samples * mlp_parameters(spec)
    if work > limits.max_mlp_work:
        raise InvalidInput(
            f"MLP training of {spec.epochs} epochs x {spec.max_train_samples} samples x "
            f"{mlp_parameters(spec)} parameters ({work:.3g} multiply-adds) exceeds the cap of "
            f"{limits.max_mlp_work:.3g} (KOOPNAV_MAX_MLP_WORK); lower epochs, "
            "max_train_samples or hidden", field="model.epochs")
    steps = float(spec.epochs) * math.ceil(spec.max_train_samples / spec.batch_size)
    if steps > limits.max_mlp_steps:
        raise InvalidInput(
            f"MLP training of {spec.epochs} epochs x "
            f"{math.ceil(spec.max_train_samples / spec.batch_size)} batches ({steps:.3g} "
            f"optimiser steps) exceeds the cap of {limits.max_mlp_steps:.3g} "
            "(KOOPNAV_MAX_MLP_STEPS); raise batch_size or lower epochs", field="model.batch_size")


def build_request(
    store: Store,
    *,
    logs: list[str],
    model: dict[str, Any],
    dataset: dict[str, Any],
    max_logs: int,
    require_logs: bool = True,
    kind: str = "fit",
    max_lift_dim: int | None = None,
    limits: FitLimits | None = None,
    robot: RobotProfile | None = None,
) -> dict[str, Any]:
    """Validate a fit/sweep request against the core's specs and the store; return it as JSON.

    ``robot``: the fit's robot profile; None: the one profile of its logs
    (:func:`service.robot.common_profile`, g1 for logs stored without one).

    Raises InvalidInput naming the field (``model.poly_degree``, ``logs``), or NotFound naming
    the first unknown log (``logs[2]``), before anything is queued.
    """
    model_spec = ModelSpec.from_dict(model)  # raises InvalidInput(field="model.<name>")
    dataset_spec = DatasetSpec(**dataset)
    limits = limits or FitLimits(max_lift_dim=max_lift_dim)
    if limits.max_lift_dim is not None:
        check_lift_dim(model_spec, kind, limits.max_lift_dim)
    check_mlp_work(model_spec, kind, limits)
    if require_logs and not logs:
        raise InvalidInput("at least one log is needed: give log ids or upload files", field="logs")
    if len(logs) > max_logs:
        raise InvalidInput(f"at most {max_logs} logs per fit, got {len(logs)}", field="logs")
    seen: dict[str, int] = {}
    profiles: list[RobotProfile] = []
    for i, log_id in enumerate(logs):
        if log_id in seen:
            raise InvalidInput(
                f"log {log_id!r} is listed twice (logs[{seen[log_id]}] and logs[{i}])",
                field=f"logs[{i}]",
            )
        seen[log_id] = i
        try:
            profiles.append(stored_profile(store.get_log_meta(log_id)))
        except ObjectNotFound:
            raise NotFound(
                f"logs[{i}]: no log with id {log_id[:80]!r}", field=f"logs[{i}]"
            ) from None
    if robot is None:
        robot = common_profile(profiles)
    # A sweep without model fields passes base=None so the core picks its own grid defaults.
    stored_model = model_spec.to_dict() if (model or kind == "fit") else None
    return {"logs": list(logs), "model": stored_model, "dataset": dataset_spec.to_dict(),
            "robot": robot.stored()}


def submit_job(
    store: Store,
    jobs: JobQueue,
    *,
    kind: str,
    logs: list[str],
    model: dict[str, Any],
    dataset: dict[str, Any],
    uploads: list[tuple[bytes, str | None]],
    max_logs: int,
    max_samples: int,
    max_lift_dim: int | None = None,
    limits: FitLimits | None = None,
    parse_slot: Callable[[], contextlib.AbstractContextManager[None]] | None = None,
    robot: RobotProfile | None = None,
) -> dict[str, Any]:
    """Validate a fit/sweep, store its uploaded logs, queue it; returns the job record.

    Order matters for "a refused request stores nothing": specs, counts and named log ids are
    checked first; a queue slot is reserved (atomically: concurrent submissions cannot exceed
    the cap); all uploads are parsed before any is stored; the job is created under the lock
    that log deletion takes, after checking once more that every log exists; and if queueing
    still fails, the uploads just stored are deleted again.
    """
    if len(logs) + len(uploads) > max_logs:
        raise InvalidInput(
            f"at most {max_logs} logs per fit, got {len(logs) + len(uploads)}", field="logs"
        )
    limits = limits or FitLimits(max_lift_dim=max_lift_dim)
    args: dict[str, Any] = {"model": model, "dataset": dataset, "max_logs": max_logs,
                            "kind": kind, "limits": limits, "robot": robot}
    build_request(store, logs=logs, require_logs=not uploads, **args)
    with jobs.reservation():
        slot = parse_slot() if parse_slot is not None and uploads else contextlib.nullcontext()
        with slot:
            # uploads in a fit request were recorded on the fit's robot
            new_ids = [m["id"] for m in ingest_logs(
                store, uploads, max_samples=max_samples,
                robot=None if robot is None else robot.stored())]
        try:
            return jobs.submit(
                kind, lambda: build_request(store, logs=[*logs, *new_ids], **args),
                reserved=True,
            )
        except BaseException:
            for log_id in new_ids:
                with contextlib.suppress(Exception):
                    store.delete_log(log_id)
            raise
