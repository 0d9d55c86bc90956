"""Dependencies as ``Annotated`` aliases; routes declare what they need by type."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from models_store import Store
from service.api.model_cache import ModelCache
from service.core.config import Settings, get_settings
from service.jobs import JobManager
from service.sessions import SessionManager


def get_store(request: Request) -> Store:
    """The store opened by the app's lifespan."""
    return request.app.state.store


def get_jobs(request: Request) -> JobManager:
    """The job manager started by the app's lifespan."""
    return request.app.state.jobs


def get_model_cache(request: Request) -> ModelCache:
    return request.app.state.model_cache


def get_sessions(request: Request) -> SessionManager:
    """The in-memory MPC sessions created by the app's lifespan."""
    return request.app.state.sessions


SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[Store, Depends(get_store)]
JobsDep = Annotated[JobManager, Depends(get_jobs)]
ModelCacheDep = Annotated[ModelCache, Depends(get_model_cache)]
SessionsDep = Annotated[SessionManager, Depends(get_sessions)]
