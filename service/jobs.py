"""Fit and sweep jobs, run in worker processes so the event loop never does numerical work.

The job record in the store is the single source of truth: the HTTP process creates it
(``queued``), the worker moves it through ``running`` (with throttled progress) to
``succeeded``/``failed``, and the HTTP process marks it failed itself if the worker dies.
Workers are ``spawn``ed (not forked): the server process holds threads and sockets that a fork
would copy in an undefined state, and torch (MLP training) is not fork-safe.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import multiprocessing
import os
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import replace
from typing import Any

from threadpoolctl import threadpool_limits

from models_store import ObjectNotFound, Store, StoreError
from service.errors import InvalidInput, KoopnavError, LimitExceeded, NotFound
from service.koopman.fitting import leaderboard, run_fit, run_sweep
from service.koopman.models import label, lift_dim
from service.koopman.spec import DatasetSpec, ModelSpec
from service.logs import ingest_logs, load_trajectory

log = logging.getLogger("koopnav.jobs")

ACTIVE_STATUSES = frozenset({"queued", "running"})
INTERRUPTED = "interrupted: the server restarted"
#: at most one progress write per this many seconds (each write is an fsynced file replace)
PROGRESS_INTERVAL_S = 0.5


def _lower_priority(increment: int) -> None:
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


def model_meta(result: Any, *, job_id: str, log_ids: list[str], dt: float) -> dict[str, Any]:
    """Sidecar metadata of one fitted model (everything GET /v1/models/{id} shows)."""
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
    return meta


def run_job(store_root: str, job_id: str) -> None:
    """Worker entry point (module level, so it pickles): run one job to completion.

    Never raises for a job-level failure; the outcome is written to the job record.
    """
    store = Store(store_root)
    try:
        _run_job(store, job_id)
    except Exception as exc:  # any failure belongs to this job, not to the pool
        if not isinstance(exc, KoopnavError | StoreError):
            log.exception("job %s failed", job_id)
        store.update_job(job_id, status="failed", error=error_message(exc), message="failed")


def _run_job(store: Store, job_id: str) -> None:
    record = store.get_job(job_id)
    if record["status"] != "queued":
        return  # already failed (e.g. marked interrupted) or picked up twice
    request = record["request"]
    store.update_job(job_id, status="running", message="loading logs", progress=0.0)
    log_ids: list[str] = list(request["logs"])
    trajs = [load_trajectory(store, i) for i in log_ids]
    dataset = DatasetSpec(**request.get("dataset", {}))

    last = 0.0

    def progress(fraction: float, message: str) -> None:
        nonlocal last
        now = time.monotonic()
        if now - last < PROGRESS_INTERVAL_S:
            return
        last = now
        store.update_job(job_id, progress=max(0.0, min(1.0, float(fraction))), message=message)

    if record["kind"] == "fit":
        spec = ModelSpec.from_dict(request.get("model") or {})
        result = run_fit(trajs, spec, dataset, progress=progress)
        meta = store.put_model(
            result.model.to_arrays(),
            model_meta(result, job_id=job_id, log_ids=log_ids, dt=dataset.dt),
        )
        store.update_job(
            job_id,
            status="succeeded",
            progress=1.0,
            message="done",
            model_id=meta["id"],
            model_ids=[meta["id"]],
        )
        return

    base = ModelSpec.from_dict(request["model"]) if request.get("model") else None
    results = run_sweep(trajs, dataset, base=base, progress=progress)
    ids = [
        store.put_model(
            r.model.to_arrays(), model_meta(r, job_id=job_id, log_ids=log_ids, dt=dataset.dt)
        )["id"]
        for r in results
    ]
    rows = leaderboard(results)
    if len(rows) == len(ids):
        # leaderboard() keeps the order of its input (sorted by rmse_phys)
        for row, mid in zip(rows, ids, strict=True):
            row.setdefault("model_id", mid)
    store.update_job(
        job_id,
        status="succeeded",
        progress=1.0,
        message="done",
        model_id=ids[0] if ids else None,
        model_ids=ids,
        leaderboard=rows,
    )


class JobManager:
    """Owns the worker pool; submits jobs and repairs the records of jobs whose worker died."""

    def __init__(
        self,
        store: Store,
        *,
        max_workers: int = 1,
        max_queued_jobs: int = 16,
        worker_nice: int = 10,
    ) -> None:
        self.store = store
        self.max_workers = max_workers
        self.worker_nice = worker_nice
        self.max_queued_jobs = max_queued_jobs
        self._pool: ProcessPoolExecutor | None = None
        self._futures: dict[str, Future[None]] = {}
        #: dispatches per job; a job is redispatched after a pool break at most once, so a
        #: pool that cannot even start its workers fails the jobs instead of looping forever
        self._attempts: dict[str, int] = {}
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Fail jobs a previous server left behind, then start the pool (lazily spawned)."""
        self.recover_interrupted()
        with self._lock:
            if self._pool is None:
                self._pool = self._new_pool()

    def shutdown(self) -> None:
        """Stop the pool; running jobs are abandoned and will read as interrupted on restart."""
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            # Kill what is still running instead of letting a long fit keep the process alive
            # (the executor forgets its processes on shutdown, so take them first).
            procs = list((getattr(pool, "_processes", None) or {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for proc in procs:
                if proc.is_alive():
                    proc.terminate()
            for proc in procs:
                proc.join(timeout=5)

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            max_workers=self.max_workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_lower_priority,
            initargs=(self.worker_nice,),
        )

    def recover_interrupted(self) -> list[str]:
        """Mark every queued or running job failed; used once at start-up."""
        failed = []
        for record in self.store.list_jobs().items:
            if record.get("status") in ACTIVE_STATUSES:
                self.store.update_job(
                    record["id"], status="failed", error=INTERRUPTED, message="failed"
                )
                failed.append(record["id"])
        if failed:
            log.warning("marked %d interrupted job(s) failed: %s", len(failed), ", ".join(failed))
        return failed

    # ------------------------------------------------------------------ submission

    def active_count(self) -> int:
        with self._lock:
            return sum(1 for f in self._futures.values() if not f.done())

    def jobs_using_log(self, log_id: str) -> list[str]:
        """Ids of queued or running jobs whose request names ``log_id``."""
        return [
            r["id"]
            for r in self.store.list_jobs().items
            if r.get("status") in ACTIVE_STATUSES
            and log_id in (r.get("request") or {}).get("logs", [])
        ]

    def check_capacity(self) -> None:
        """Raise LimitExceeded when the queue is full (call before storing anything)."""
        if self.active_count() >= self.max_queued_jobs:
            raise LimitExceeded(
                f"{self.max_queued_jobs} jobs are already queued or running; retry later",
                retry_after=10,
            )

    def submit(self, kind: str, request: dict[str, Any]) -> dict[str, Any]:
        """Persist a queued job and hand it to a worker; returns the job record."""
        self.check_capacity()
        record = self.store.create_job(kind, request)
        self._dispatch(record["id"])
        return record

    def _dispatch(self, job_id: str) -> None:
        with self._lock:
            if self._pool is None:
                self._pool = self._new_pool()
            pool = self._pool
            try:
                fut = pool.submit(run_job, str(self.store.root), job_id)
            except BrokenProcessPool:
                self._pool = self._new_pool()
                fut = self._pool.submit(run_job, str(self.store.root), job_id)
            self._futures[job_id] = fut
            self._attempts[job_id] = self._attempts.get(job_id, 0) + 1
        fut.add_done_callback(functools.partial(self._on_done, job_id))

    def _on_done(self, job_id: str, fut: Future[None]) -> None:
        with self._lock:
            self._futures.pop(job_id, None)
            attempts = self._attempts.get(job_id, 0)
            broken = not fut.cancelled() and isinstance(fut.exception(), BrokenProcessPool)
            if not broken:
                self._attempts.pop(job_id, None)
        if fut.cancelled():
            return  # shutdown: left queued, failed as interrupted at next start
        exc = fut.exception()
        if exc is None:
            return
        if broken:
            self._handle_broken_pool(job_id, attempts)
        else:  # run_job catches everything, so this is a pickling or pool error
            self.store.update_job(
                job_id, status="failed", error=error_message(exc), message="failed"
            )

    def _handle_broken_pool(self, job_id: str, attempts: int = 1) -> None:
        """A worker died (OOM kill, segfault): fail its job, replace the pool, requeue the rest."""
        record = self.store.get_job(job_id)
        if record.get("status") != "queued" or attempts >= 2:
            with self._lock:
                self._attempts.pop(job_id, None)
        if record.get("status") == "running":
            self.store.update_job(
                job_id,
                status="failed",
                message="failed",
                error="internal error: the worker process running this job died "
                "(out of memory or crashed)",
            )
            return
        if record.get("status") != "queued":
            return
        if attempts >= 2:
            self.store.update_job(
                job_id,
                status="failed",
                message="failed",
                error="internal error: no worker process could be started for this job",
            )
            return
        # The job never started: it only shared the broken pool. Give it a fresh one.
        with self._lock:
            if self._pool is not None and getattr(self._pool, "_broken", False):
                self._pool = self._new_pool()
        try:
            self._dispatch(job_id)
        except Exception as exc:
            self.store.update_job(
                job_id, status="failed", error=error_message(exc), message="failed"
            )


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
) -> dict[str, Any]:
    """Validate a fit/sweep request against the core's specs and the store; return it as JSON.

    Raises InvalidInput naming the field (``model.poly_degree``, ``logs``), or NotFound naming
    the first unknown log (``logs[2]``), before anything is queued.
    """
    model_spec = ModelSpec.from_dict(model)  # raises InvalidInput(field="model.<name>")
    dataset_spec = DatasetSpec(**dataset)
    if max_lift_dim is not None:
        check_lift_dim(model_spec, kind, max_lift_dim)
    if require_logs and not logs:
        raise InvalidInput("at least one log is needed: give log ids or upload files", field="logs")
    if len(logs) > max_logs:
        raise InvalidInput(f"at most {max_logs} logs per fit, got {len(logs)}", field="logs")
    seen: dict[str, int] = {}
    for i, log_id in enumerate(logs):
        if log_id in seen:
            raise InvalidInput(
                f"log {log_id!r} is listed twice (logs[{seen[log_id]}] and logs[{i}])",
                field=f"logs[{i}]",
            )
        seen[log_id] = i
        try:
            store.get_log_meta(log_id)
        except ObjectNotFound:
            raise NotFound(
                f"logs[{i}]: no log with id {log_id[:80]!r}", field=f"logs[{i}]"
            ) from None
    # A sweep without model fields passes base=None so the core picks its own grid defaults.
    stored_model = model_spec.to_dict() if (model or kind == "fit") else None
    return {"logs": list(logs), "model": stored_model, "dataset": dataset_spec.to_dict()}


def submit_job(
    store: Store,
    jobs: JobManager,
    *,
    kind: str,
    logs: list[str],
    model: dict[str, Any],
    dataset: dict[str, Any],
    uploads: list[tuple[bytes, str | None]],
    max_logs: int,
    max_samples: int,
    max_lift_dim: int | None = None,
) -> dict[str, Any]:
    """Validate a fit/sweep, store its uploaded logs, queue it; returns the job record.

    Order matters for "a refused request stores nothing": specs, counts, named log ids and
    queue capacity are checked first; all uploads are parsed before any is stored; and if
    queueing still fails, the uploads just stored are deleted again.
    """
    if len(logs) + len(uploads) > max_logs:
        raise InvalidInput(
            f"at most {max_logs} logs per fit, got {len(logs) + len(uploads)}", field="logs"
        )
    build_request(
        store,
        logs=logs,
        model=model,
        dataset=dataset,
        max_logs=max_logs,
        require_logs=not uploads,
        kind=kind,
        max_lift_dim=max_lift_dim,
    )
    jobs.check_capacity()
    new_ids = [m["id"] for m in ingest_logs(store, uploads, max_samples=max_samples)]
    try:
        request = build_request(
            store,
            logs=[*logs, *new_ids],
            model=model,
            dataset=dataset,
            max_logs=max_logs,
            kind=kind,
        )
        return jobs.submit(kind, request)
    except BaseException:
        for log_id in new_ids:
            with contextlib.suppress(Exception):
                store.delete_log(log_id)
        raise
