"""A* waypoints: ``POST /v1/plan``."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from service.api import convert
from service.api.deps import SettingsDep
from service.api.routing import JSONRoute
from service.api.schemas import ErrorBody, PlanBody, PlanOut
from service.planning import plan_path

router = APIRouter(prefix="/v1", tags=["planning"], route_class=JSONRoute)

_ERRORS: dict[int | str, dict[str, Any]] = {
    422: {"model": ErrorBody, "description": "bad input, or no path (`code` = `no_path`); "
          "`field` names the culprit (`start`, `goal`, `obstacles[2].radius`, `resolution`)"},
}


@router.post("/plan", response_model=PlanOut, responses=_ERRORS)
def plan(body: PlanBody, settings: SettingsDep) -> PlanOut:
    """Sparse waypoints from ``start`` to ``goal`` keeping ``clearance`` from every obstacle.

    A* on an occupancy grid of ``resolution`` inflated by ``clearance``, 8-connected, then
    shortened by exact line-of-sight checks (see docs/planning.md).
    """
    # Sync route: FastAPI runs it in a thread, so a large grid never blocks the event loop.
    waypoints, length = plan_path(
        body.bounds,
        convert.obstacles(body.obstacles, settings),
        body.start,
        body.goal,
        body.clearance,
        body.resolution,
        max_cells=settings.max_grid_cells,
        max_work=settings.max_plan_work,
    )
    return PlanOut(waypoints=waypoints.tolist(), length=length)
