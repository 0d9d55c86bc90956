"""Liveness."""

from __future__ import annotations

from fastapi import APIRouter

from service import __version__
from service.api.routing import JSONRoute
from service.api.schemas import Health

router = APIRouter(tags=["health"], route_class=JSONRoute)


@router.get("/healthz", response_model=Health)
def healthz() -> Health:
    """Cheap liveness probe (no store access), used by the Docker HEALTHCHECK."""
    return Health(status="ok", version=__version__)
