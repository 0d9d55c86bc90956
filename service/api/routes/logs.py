"""Trajectory logs: upload (CSV or NPZ), list, get, delete."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, File, Response, UploadFile, status

from service.api.deps import JobsDep, SettingsDep, StoreDep
from service.api.schemas import ErrorBody, LogList, LogPublic
from service.errors import Conflict
from service.logs import ingest_logs

router = APIRouter(prefix="/v1/logs", tags=["logs"])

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
) -> LogPublic:
    """Upload one log (``curl -F file=@log.csv``); it is validated fully before it is stored."""
    # Sync route: FastAPI runs it in a thread, so parsing a large CSV never blocks the loop.
    data = file.file.read()
    [meta] = ingest_logs(store, [(data, file.filename)], max_samples=settings.max_samples_per_log)
    return LogPublic.model_validate(meta)


@router.get("", response_model=LogList)
def list_logs(store: StoreDep) -> LogList:
    """All stored logs, oldest first; logs failing their checksum are listed under ``corrupt``."""
    listing = store.list_logs()
    return LogList.model_validate({"items": listing.items, "corrupt": listing.corrupt})


@router.get("/{log_id}", response_model=LogPublic, responses=_ERRORS)
def get_log(log_id: str, store: StoreDep) -> LogPublic:
    return LogPublic.model_validate(store.get_log_meta(log_id))


@router.delete("/{log_id}", status_code=status.HTTP_204_NO_CONTENT, responses=_ERRORS)
def delete_log(log_id: str, store: StoreDep, jobs: JobsDep) -> Response:
    """Delete a log; 409 while a queued or running job still needs it."""
    store.get_log_meta(log_id)  # 404 first, before the job scan
    busy = jobs.jobs_using_log(log_id)
    if busy:
        raise Conflict(f"log {log_id} is used by active job {busy[0]}", field="id")
    store.delete_log(log_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)
