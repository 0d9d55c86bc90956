"""Trajectory logs: upload (CSV or NPZ), list, get, delete."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, File, Response, UploadFile, status

from service.api import convert
from service.api.deps import JobsDep, ParseSlotsDep, SettingsDep, StoreDep
from service.api.routing import JSONRoute
from service.api.schemas import ErrorBody, LogList, LogPublic
from service.logs import ingest_logs

router = APIRouter(prefix="/v1/logs", tags=["logs"], route_class=JSONRoute)

_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorBody},
    413: {"model": ErrorBody},
    422: {"model": ErrorBody, "description": "bad log; the message names the column or row"},
}


@router.post("", status_code=status.HTTP_201_CREATED, response_model=LogPublic, responses=_ERRORS)
def upload_log(
    file: Annotated[UploadFile, File(description="CSV with a header row, or NPZ of columns")],
    store: StoreDep,
    settings: SettingsDep,
    slots: ParseSlotsDep,
) -> LogPublic:
    """Upload one log (``curl -F file=@log.csv``); it is validated fully before it is stored."""
    # Sync route: FastAPI runs it in a thread, so parsing a large CSV never blocks the loop.
    with slots.slot():
        data = file.file.read()
        [meta] = ingest_logs(store, [(data, file.filename)],
                             max_samples=settings.max_samples_per_log)
    return convert.public(LogPublic, meta, "log")


@router.get("", response_model=LogList)
def list_logs(store: StoreDep) -> LogList:
    """All stored logs, oldest first; logs failing their checksum are listed under ``corrupt``."""
    return LogList.model_validate(convert.public_listing(LogPublic, store.list_logs()))


@router.get("/{log_id}", response_model=LogPublic, responses=_ERRORS)
def get_log(log_id: str, store: StoreDep) -> LogPublic:
    return convert.public(LogPublic, store.get_log_meta(log_id), "log")


@router.delete("/{log_id}", status_code=status.HTTP_204_NO_CONTENT,
               responses={**_ERRORS, 409: {"model": ErrorBody,
                                           "description": "a queued or running job uses it"}})
def delete_log(log_id: str, jobs: JobsDep) -> Response:
    """Delete a log; 409 while a queued or running job still needs it."""
    jobs.delete_log(log_id)  # check and delete under the lock job creation takes
    return Response(status_code=status.HTTP_204_NO_CONTENT)
