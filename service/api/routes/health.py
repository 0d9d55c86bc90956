"""Liveness."""

from __future__ import annotations

from fastapi import APIRouter

from service import __version__
from service.api.routing import JSONRoute
from service.api.schemas import Health

router = APIRouter(tags=["health"], route_class=JSONRoute)


@router.get("/healthz", response_model=Health)
async def healthz() -> Health:
    """Cheap liveness probe (no store access), used by the Docker HEALTHCHECK."""
    # async: a sync route costs a hop to a worker thread and back, several times this body
    return Health(status="ok", version=__version__)
