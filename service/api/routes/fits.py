"""Start fit and sweep jobs, from stored log ids (JSON) or from uploads in the same request.

Two content types on one path, so one curl command can upload and fit:

* ``application/json``: a :class:`FitBody`.
* ``multipart/form-data``: repeated ``file`` fields (logs, stored first and appended to
  ``logs``) plus an optional ``spec`` field holding the same JSON.

The body is parsed by hand (FastAPI cannot bind one parameter to either content type), so the
request schema is documented through ``openapi_extra``.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request, status
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError
from starlette.datastructures import UploadFile

from models_store import Store
from service.api.deps import JobsDep, ParseSlotsDep, SettingsDep, StoreDep
from service.api.routing import JSONRoute, parse_json
from service.api.schemas import ErrorBody, FitAccepted, FitBody
from service.core.config import Settings
from service.errors import InvalidInput
from service.jobs import FitLimits, JobQueue, submit_job
from service.logs import ParseSlots

router = APIRouter(prefix="/v1", tags=["fits"], route_class=JSONRoute)

_DATASET_FIELDS = (
    "dt",
    "window",
    "window_stride",
    "validation_fraction",
    "seed",
    "rollout_horizon",
)


def _openapi(kind: str) -> dict[str, Any]:
    ref = {"$ref": "#/components/schemas/FitBody"}
    return {
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {"schema": ref},
                "multipart/form-data": {
                    "schema": {
                        "type": "object",
                        "properties": {
                            "file": {
                                "type": "array",
                                "items": {"type": "string", "format": "binary"},
                                "description": "log files (CSV or NPZ); repeat the field",
                            },
                            "spec": {
                                "type": "string",
                                "description": f"the {kind} request as JSON (FitBody); its "
                                "`logs` may be empty, the uploaded files are appended",
                            },
                        },
                    },
                    "encoding": {"spec": {"contentType": "application/json"}},
                },
            },
        }
    }


_RESPONSES: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorBody, "description": "unknown log id; field names it (`logs[2]`)"},
    413: {"model": ErrorBody},
    422: {"model": ErrorBody, "description": "bad request or bad log; field names the culprit"},
    429: {"model": ErrorBody, "description": "job queue full; see Retry-After"},
}


def _parse_body(raw: Any) -> FitBody:
    try:
        return FitBody.model_validate(raw)
    except ValidationError as exc:
        # Same 422 shape (and field path) as FastAPI's own body validation.
        raise RequestValidationError(exc.errors()) from None


async def _read_request(request: Request) -> tuple[FitBody, list[tuple[bytes, str | None]]]:
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if ctype == "multipart/form-data":
        # The context manager closes the spooled temp files of the uploads when done.
        async with request.form(max_files=10_000, max_fields=100) as form:
            spec_raw = form.get("spec")
            if isinstance(spec_raw, UploadFile):  # `-F spec=@spec.json` sends it as a file
                spec_raw = (await spec_raw.read()).decode("utf-8", errors="replace")
            spec = (await run_in_threadpool(parse_json, spec_raw, "spec")
                    if spec_raw and spec_raw.strip() else {})
            body = _parse_body(spec)
            uploads = []
            for i, item in enumerate(form.getlist("file")):
                if not isinstance(item, UploadFile):
                    raise InvalidInput(f"file[{i}] must be a file upload", field=f"file[{i}]")
                uploads.append((await item.read(), item.filename))
        return body, uploads
    if ctype in ("application/json", ""):
        raw = await request.body()
        data = await run_in_threadpool(parse_json, raw) if raw else {}
        return _parse_body(data), []
    raise InvalidInput(
        f"unsupported content type {ctype!r}; send application/json or multipart/form-data",
        field="content-type",
    )


def _submit(
    kind: str,
    body: FitBody,
    uploads: list[tuple[bytes, str | None]],
    store: Store,
    jobs: JobQueue,
    settings: Settings,
    slots: ParseSlots,
) -> FitAccepted:
    record = submit_job(
        store,
        jobs,
        kind=kind,
        logs=body.logs,
        model=body.model.model_dump(exclude_none=True),
        dataset={k: v for k in _DATASET_FIELDS if (v := getattr(body, k)) is not None},
        uploads=uploads,
        max_logs=settings.max_logs_per_fit,
        max_samples=settings.max_samples_per_log,
        limits=FitLimits(settings.max_lift_dim, settings.max_mlp_work, settings.max_mlp_steps),
        parse_slot=slots.slot,
    )
    return FitAccepted(job_id=record["id"], log_ids=record["request"]["logs"], status="queued")


@router.post(
    "/fits",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=FitAccepted,
    responses=_RESPONSES,
    openapi_extra=_openapi("fit"),
)
async def start_fit(
    request: Request, store: StoreDep, jobs: JobsDep, settings: SettingsDep, slots: ParseSlotsDep
) -> FitAccepted:
    """Queue a fit of one model; poll ``GET /v1/jobs/{job_id}``, cancel with
    ``DELETE /v1/jobs/{job_id}``."""
    body, uploads = await _read_request(request)
    return await run_in_threadpool(_submit, "fit", body, uploads, store, jobs, settings, slots)


@router.post(
    "/sweeps",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=FitAccepted,
    responses=_RESPONSES,
    openapi_extra=_openapi("sweep"),
)
async def start_sweep(
    request: Request, store: StoreDep, jobs: JobsDep, settings: SettingsDep, slots: ParseSlotsDep
) -> FitAccepted:
    """Queue the Table I sweep (grid + baselines on one split); the job returns a leaderboard."""
    body, uploads = await _read_request(request)
    return await run_in_threadpool(_submit, "sweep", body, uploads, store, jobs, settings, slots)
