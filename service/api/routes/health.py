"""Liveness."""

from __future__ import annotations

import functools

from fastapi import APIRouter, Request

from service import __version__
from service.api.routing import JSONRoute
from service.api.schemas import Health, SolverProcesses
from service.mpc.solvers import installed

router = APIRouter(tags=["health"], route_class=JSONRoute)


@functools.cache
def _solvers() -> tuple[str, ...]:
    """:func:`installed`, found once per process (it looks for CasADi on the import path)."""
    return tuple(installed())


@router.get("/healthz", response_model=Health)
async def healthz(request: Request) -> Health:
    """Cheap liveness probe (no store access), used by the Docker HEALTHCHECK; lists the
    solvers this server can run (found once per process) and its solver processes."""
    # async: a sync route costs a hop to a worker thread and back, several times this body
    sessions = getattr(request.app.state, "sessions", None)
    pool = getattr(sessions, "pool", None)
    procs = None if pool is None else SolverProcesses(configured=pool.workers,
                                                      ready=pool.ready)
    return Health(status="ok", version=__version__, solvers=list(_solvers()),
                  solver_processes=procs)
