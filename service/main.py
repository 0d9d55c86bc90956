"""Build the FastAPI app: lifespan, middleware, routers, error handlers. Nothing else."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI

from models_store import Store
from service import __version__
from service.api.auth import BearerAuth
from service.api.convert import load_model
from service.api.errors import install_error_handlers
from service.api.main import api_router
from service.api.middleware import BodySizeLimit, CatchAll
from service.api.model_cache import ModelCache
from service.api.openapi import install_openapi
from service.cluster.jobs import RQJobs
from service.cluster.redis_conn import connect
from service.cluster.sessions import RedisSessions
from service.core.config import Settings, get_settings
from service.jobs import JobManager, JobQueue
from service.logs import ParseSlots
from service.mpc.problem import DEFAULT_SOLVER
from service.mpc.solvers import INSTALL_HINT, available
from service.sessions import SessionManager
from service.solve_pool import SolvePool

log = logging.getLogger("koopnav")

#: a shared store's leftovers younger than this may be another replica's write in progress
SHARED_CLEANUP_AGE_S = 3600.0


def create_app(settings: Settings | None = None) -> FastAPI:
    """The koopnav service; ``settings`` defaults to the environment's (``KOOPNAV_*``)."""
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        store = Store(settings.store)
        model_cache = ModelCache(settings.model_cache_size)
        jobs, sessions = (_cluster(settings, store, model_cache) if settings.redis_url
                          else _single_machine(settings, store))
        if DEFAULT_SOLVER not in available():  # a broken install, not a request's fault
            log.error("the default QP solver %r is not installed: /v1/mpc and sessions that "
                      "name no solver will answer 422; install it with %s", DEFAULT_SOLVER,
                      INSTALL_HINT)
        if not settings.tokens:
            log.warning("auth is off (KOOPNAV_TOKEN unset): every client on %s can use the "
                        "API; see docs/security.md", settings.host)
        app.state.store = store
        app.state.jobs = jobs
        app.state.parse_slots = ParseSlots(settings.max_concurrent_uploads,
                                           settings.upload_wait_s)
        app.state.model_cache = model_cache
        app.state.sessions = sessions
        pool = None
        if settings.session_workers > 0 and not settings.redis_url:
            # a cluster's steps wait on Redis in worker threads: no pool there
            pool = SolvePool(settings.session_workers,
                             reply_timeout_s=max(5.0, 2 * settings.mpc_time_budget_s + 2))
            pool.start()
            sessions.pool = pool
        try:
            yield
        finally:
            if pool is not None:
                sessions.pool = None
                pool.close()
            jobs.shutdown()
            store.release_owner()

    app = FastAPI(
        title="koopnav",
        version=__version__,
        description="Koopman/EDMD forward models of a walking humanoid base: upload trajectory "
        "logs, fit models (with spectral clipping), inspect and roll them out; plan waypoints (A*) "
        "and track them with a lifted linear MPC around obstacles, per request or per session.",
        lifespan=lifespan,
        # operationId = the route function's name (``start_fit``, ``upload_log``): what client
        # generators name their functions after
        generate_unique_id_function=lambda route: route.name,
    )
    # read by service.api.deps.get_app_settings (a dependency override would make FastAPI
    # re-resolve every route's dependencies on every request)
    app.state.settings = settings
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_upload_bytes,
                       max_json_bytes=settings.max_json_bytes, timeout_s=settings.body_timeout_s)
    # Added after = outside: a request without a valid token is refused before anything
    # else (even the size check) looks at it.
    app.add_middleware(BearerAuth, tokens=settings.tokens)
    # Outermost: whatever goes wrong inside becomes a 500 that keeps the connection usable.
    app.add_middleware(CatchAll)
    install_error_handlers(app)
    app.include_router(api_router)
    install_openapi(app)
    return app


def _sessions(settings: Settings) -> SessionManager:
    return SessionManager(settings.max_sessions, settings.session_idle_s,
                          max_grid_cells=settings.max_grid_cells,
                          max_plan_work=settings.max_plan_work,
                          loop_step_s=settings.session_loop_step_ms / 1e3,
                          pool_load=settings.session_pool_load)


def _single_machine(settings: Settings, store: Store) -> tuple[JobQueue, SessionManager]:
    """The default: this server owns the store, runs fits in its own worker processes and
    keeps sessions in its memory."""
    store.acquire_owner()  # StoreLocked when another server runs on this store
    try:
        store.cleanup()  # we own the store: safe to drop half-written leftovers
        jobs = JobManager(
            store,
            max_workers=settings.max_fit_workers,
            max_queued_jobs=settings.max_queued_jobs,
            worker_nice=settings.fit_worker_nice,
            max_job_seconds=settings.max_job_seconds,
        )
        jobs.start()  # fails jobs a previous server process left queued or running
    except BaseException:
        store.release_owner()
        raise
    return jobs, _sessions(settings)


def _cluster(settings: Settings, store: Store, cache: ModelCache
             ) -> tuple[JobQueue, SessionManager]:
    """One replica of many (``KOOPNAV_REDIS_URL``, docs/scaling.md): the store is shared,
    sessions are in Redis, fits go to the RQ queue and its ``koopnav-worker`` processes."""
    assert settings.redis_url is not None
    store.acquire_owner(shared=True)  # StoreLocked while a single-machine server owns it
    try:
        store.cleanup(min_age_s=SHARED_CLEANUP_AGE_S)  # younger: another replica's write
        redis = connect(settings.redis_url, settings.redis_timeout_s)
        jobs = RQJobs(store, redis, prefix=settings.redis_prefix,
                      max_queued_jobs=settings.max_queued_jobs,
                      max_job_seconds=settings.max_job_seconds, retries=settings.job_retries)
        jobs.start()
        sessions = RedisSessions(
            redis, lambda model_id: load_model(store, cache, model_id),
            settings.max_sessions, settings.session_idle_s, prefix=settings.redis_prefix,
            config_cache=settings.session_config_cache,
            max_grid_cells=settings.max_grid_cells, max_plan_work=settings.max_plan_work)
    except BaseException:
        store.release_owner()
        raise
    return jobs, sessions
