"""All routers, gathered in one place."""

from __future__ import annotations

from fastapi import APIRouter

from service.api.routes import fits, health, jobs, logs, models, mpc, plan, sessions

api_router = APIRouter()
api_router.include_router(health.router)
api_router.include_router(logs.router)
api_router.include_router(fits.router)
api_router.include_router(jobs.router)
api_router.include_router(models.router)
api_router.include_router(plan.router)
api_router.include_router(mpc.router)
api_router.include_router(sessions.router)
