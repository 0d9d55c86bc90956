"""Liveness."""

from __future__ import annotations

from fastapi import APIRouter

from service import __version__
from service.api.routing import JSONRoute
from service.api.schemas import Health
from service.mpc.solvers import installed

router = APIRouter(tags=["health"], route_class=JSONRoute)


@router.get("/healthz", response_model=Health)
def healthz() -> Health:
    """Cheap liveness probe (no store access), used by the Docker HEALTHCHECK; lists the
    solvers this server can run (found once per process)."""
    return Health(status="ok", version=__version__, solvers=installed())
