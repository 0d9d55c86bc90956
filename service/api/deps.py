"""Dependencies as ``Annotated`` aliases; routes declare what they need by type.

Every dependency is an ``async def`` that only reads ``app.state``: FastAPI runs a plain
``def`` dependency in a worker thread, one thread hop per dependency per request, which cost
more than the work of a session step's route (issue 16). None of them may block.
"""

from __future__ import annotations

from typing import Annotated, TypeVar

from fastapi import Depends, Request

from models_store import Store
from service.api.model_cache import ModelCache
from service.bag_guard import BagLimits
from service.core.config import Settings, get_settings
from service.jobs import JobQueue
from service.logs import ParseSlots
from service.sessions import SessionManager

T = TypeVar("T")


def _state(request: Request, name: str, cls: type[T]) -> T:
    """``request.app.state.<name>``, set by the app's lifespan, checked to be a ``cls``."""
    value = getattr(request.app.state, name, None)
    if not isinstance(value, cls):
        raise RuntimeError(f"app.state.{name} is not a {cls.__name__}: the lifespan did not run")
    return value


async def get_app_settings(request: Request) -> Settings:
    """The settings the app was created with (``create_app``; the environment's by default)."""
    value = getattr(request.app.state, "settings", None)
    return value if isinstance(value, Settings) else get_settings()


async def get_store(request: Request) -> Store:
    """The store opened by the app's lifespan."""
    return _state(request, "store", Store)


async def get_jobs(request: Request) -> JobQueue:
    """The job queue started by the app's lifespan (this machine's workers, or RQ)."""
    return _state(request, "jobs", JobQueue)  # type: ignore[type-abstract]  # a runtime-checkable Protocol


async def get_model_cache(request: Request) -> ModelCache:
    return _state(request, "model_cache", ModelCache)


async def get_sessions(request: Request) -> SessionManager:
    """The in-memory MPC sessions created by the app's lifespan."""
    return _state(request, "sessions", SessionManager)


def bag_limits(settings: Settings) -> BagLimits:
    """The caps a ROS 2 bag upload is checked against, from the settings."""
    return BagLimits(max_samples=settings.max_samples_per_log,
                     max_messages=settings.max_bag_messages,
                     max_decompressed_bytes=settings.max_bag_decompressed_bytes)


async def get_parse_slots(request: Request) -> ParseSlots:
    """The bound on uploads parsed at once."""
    return _state(request, "parse_slots", ParseSlots)


SettingsDep = Annotated[Settings, Depends(get_app_settings)]
StoreDep = Annotated[Store, Depends(get_store)]
JobsDep = Annotated[JobQueue, Depends(get_jobs)]
ModelCacheDep = Annotated[ModelCache, Depends(get_model_cache)]
SessionsDep = Annotated[SessionManager, Depends(get_sessions)]
ParseSlotsDep = Annotated[ParseSlots, Depends(get_parse_slots)]
