"""All routers, gathered in one place."""

from __future__ import annotations

from fastapi import APIRouter

from service.api.routes import fits, health, jobs, logs, models, mpc, plan, sessions

api_router = APIRouter()
# Hot routes first: FastAPI matches a request against the routes in this order (a regex per
# route, with scope bookkeeping per router), and a session step, the 10 Hz request, used to
# be matched last, after ~50 others: half of the stack's time per step in-process (issue 16,
# benchmarks/profile_http_step.py). The paths do not overlap, so the order changes nothing
# else (but the order of the OpenAPI document's paths).
api_router.include_router(sessions.router)
api_router.include_router(mpc.router)
api_router.include_router(health.router)
api_router.include_router(jobs.router)
api_router.include_router(plan.router)
api_router.include_router(logs.router)
api_router.include_router(fits.router)
api_router.include_router(models.router)
