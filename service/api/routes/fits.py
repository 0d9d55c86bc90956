"""Start fit and sweep jobs, from stored log ids (JSON) or from uploads in the same request.

One request content type per operation, so that client generators (openapi-python-client, ...)
handle every operation:

* ``POST /v1/fits``, ``POST /v1/sweeps``: ``application/json``, a :class:`FitBody`.
* ``POST /v1/fits/upload``, ``POST /v1/sweeps/upload``: ``multipart/form-data``, repeated
  ``file`` fields (CSV, NPZ or ROS 2 bag files, stored first and appended to ``logs``) plus an
  optional ``spec`` field holding the same JSON.

Multipart sent to the JSON paths is still accepted, as before the split, but answered with a
``Deprecation`` header pointing at the upload path (curl scripts written earlier keep working).

The bodies are parsed by hand (to keep the multipart limits and one 422 shape), so the request
schemas are documented through ``openapi_extra``.
"""

from __future__ import annotations

import io
from typing import Any

import numpy as np
from fastapi import APIRouter, Request, Response, status
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError
from starlette.datastructures import UploadFile

from models_store import Store
from service.api import convert
from service.api.deps import JobsDep, ParseSlotsDep, SettingsDep, StoreDep, bag_limits
from service.api.routing import JSONRoute, parse_json
from service.api.schemas import ErrorBody, FitAccepted, FitBody
from service.bag_guard import BagLimits
from service.bags import BagTopics, bag_storage, parse_bag
from service.core.config import Settings
from service.errors import InvalidInput, LogFormatError, UnsupportedContentType
from service.jobs import FitLimits, JobQueue, submit_job
from service.koopman.trajectory import Trajectory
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


def _openapi_json() -> dict[str, Any]:
    ref = {"$ref": "#/components/schemas/FitBody"}
    return {"requestBody": {"required": True, "content": {"application/json": {"schema": ref}}}}


def _openapi_upload(kind: str) -> dict[str, Any]:
    return {
        "requestBody": {
            "required": True,
            "content": {
                "multipart/form-data": {
                    "schema": {
                        "title": f"{kind.capitalize()}Upload",
                        "type": "object",
                        "required": ["file"],
                        "properties": {
                            "file": {
                                "type": "array",
                                "items": {"type": "string", "format": "binary"},
                                "description": "log files (CSV, NPZ, or ROS 2 bags: .mcap / "
                                ".db3 with one Odometry and one Twist(Stamped) topic); repeat "
                                "the field",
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
    415: {"model": ErrorBody, "description": "the other operation's content type"},
    422: {"model": ErrorBody, "description": "bad request or bad log; field names the culprit"},
    429: {"model": ErrorBody, "description": "job queue full; see Retry-After"},
}


def _parse_body(raw: Any) -> FitBody:
    try:
        return FitBody.model_validate(raw)
    except ValidationError as exc:
        # Same 422 shape (and field path) as FastAPI's own body validation.
        raise RequestValidationError(exc.errors()) from None


Uploads = list[tuple[bytes, str | None]]


async def _read_request(request: Request, *, multipart: bool) -> tuple[FitBody, Uploads]:
    """The body of a JSON (``multipart=False``) or upload operation; the other content type
    is refused with 415 naming the operation to use (multipart on a JSON path is the one
    exception, kept for scripts written before the split)."""
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if multipart and ctype != "multipart/form-data":
        raise UnsupportedContentType(
            f"send multipart/form-data (file, spec) here; for a JSON body use "
            f"{request.url.path.removesuffix('/upload')}", field="content-type")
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
        f"unsupported content type {ctype!r}; send application/json here, or multipart/form-data "
        f"to {request.url.path}/upload",
        field="content-type",
    )


def _bags_as_npz(uploads: Uploads, limits: BagLimits) -> Uploads:
    """ROS 2 bag uploads (default topic mapping) converted to NPZ bytes of the same columns,
    so the fit's upload path (CSV/NPZ) stores them like any log; other files pass as they are.
    """
    out: Uploads = []
    for i, (data, filename) in enumerate(uploads):
        if bag_storage(data) is None:
            out.append((data, filename))
            continue
        try:
            traj = parse_bag(data, BagTopics(), limits)
        except LogFormatError as exc:
            name = f" ({filename})" if filename else ""
            raise LogFormatError(f"file[{i}]{name}: {exc.message}",
                                 field=f"file[{i}].{exc.field}") from None
        out.append((_npz_bytes(traj), filename))
    return out


def _npz_bytes(traj: Trajectory) -> bytes:
    buf = io.BytesIO()
    # numpy's stub types **kwds against its allow_pickle keyword; the columns are arrays
    savez: Any = np.savez
    savez(buf, **traj.to_arrays())
    return buf.getvalue()


def _validation_split(body: FitBody, n_logs: int) -> tuple[FitBody, list[str]]:
    """A held-out split needs two logs. With one log and ``validation_fraction`` left to its
    default, fit on all of it (the model's metrics then say ``"split": "train"``) and say so
    in the answer; with one log and a fraction asked for explicitly, refuse now (422) rather
    than fail in the worker later."""
    if n_logs != 1:
        return body, []
    if body.validation_fraction is None:
        note = ("one log: fitted without a validation split (validation_fraction 0), so the "
                "model's metrics are on its training data; upload two or more logs for "
                "held-out metrics")
        return body.model_copy(update={"validation_fraction": 0.0}), [note]
    if body.validation_fraction > 0:
        raise InvalidInput(
            f"one log cannot be split into training and validation (validation_fraction "
            f"{body.validation_fraction:g}); upload a second log, or set validation_fraction "
            "to 0 to fit on all of it", field="validation_fraction")
    return body, []


def _submit(
    kind: str,
    body: FitBody,
    uploads: list[tuple[bytes, str | None]],
    store: Store,
    jobs: JobQueue,
    settings: Settings,
    slots: ParseSlots,
) -> FitAccepted:
    body, notes = _validation_split(body, len(body.logs) + len(uploads))
    if any(bag_storage(data) is not None for data, _ in uploads):
        with slots.slot():
            uploads = _bags_as_npz(uploads, bag_limits(settings))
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
        robot=convert.robot_profile(body.robot),
    )
    return FitAccepted(job_id=record["id"], log_ids=record["request"]["logs"], status="queued",
                       notes=notes)


_DEPRECATED = {"Deprecation": "true"}


def _deprecated(response: Response, uploads: Uploads, path: str) -> None:
    if uploads:
        response.headers.update(_DEPRECATED)
        response.headers["Link"] = f'<{path}/upload>; rel="alternate"'


@router.post(
    "/fits",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=FitAccepted,
    responses=_RESPONSES,
    openapi_extra=_openapi_json(),
)
async def start_fit(
    request: Request, response: Response, store: StoreDep, jobs: JobsDep,
    settings: SettingsDep, slots: ParseSlotsDep,
) -> FitAccepted:
    """Queue a fit of one model from stored logs; poll ``GET /v1/jobs/{job_id}``, cancel with
    ``DELETE /v1/jobs/{job_id}``."""
    body, uploads = await _read_request(request, multipart=False)
    _deprecated(response, uploads, "/v1/fits")
    return await run_in_threadpool(_submit, "fit", body, uploads, store, jobs, settings,
                                  slots)


@router.post(
    "/fits/upload",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=FitAccepted,
    responses=_RESPONSES,
    openapi_extra=_openapi_upload("fit"),
)
async def start_fit_upload(
    request: Request, store: StoreDep, jobs: JobsDep, settings: SettingsDep, slots: ParseSlotsDep
) -> FitAccepted:
    """Upload logs and queue a fit of them in one request (``curl -F file=@a.csv -F
    file=@b.csv -F 'spec={...}'``); poll ``GET /v1/jobs/{job_id}``."""
    body, uploads = await _read_request(request, multipart=True)
    return await run_in_threadpool(_submit, "fit", body, uploads, store, jobs, settings,
                                  slots)


@router.post(
    "/sweeps",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=FitAccepted,
    responses=_RESPONSES,
    openapi_extra=_openapi_json(),
)
async def start_sweep(
    request: Request, response: Response, store: StoreDep, jobs: JobsDep,
    settings: SettingsDep, slots: ParseSlotsDep,
) -> FitAccepted:
    """Queue the Table I sweep (grid + baselines on one split); the job returns a leaderboard."""
    body, uploads = await _read_request(request, multipart=False)
    _deprecated(response, uploads, "/v1/sweeps")
    return await run_in_threadpool(_submit, "sweep", body, uploads, store, jobs, settings,
                                  slots)


@router.post(
    "/sweeps/upload",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=FitAccepted,
    responses=_RESPONSES,
    openapi_extra=_openapi_upload("sweep"),
)
async def start_sweep_upload(
    request: Request, store: StoreDep, jobs: JobsDep, settings: SettingsDep, slots: ParseSlotsDep
) -> FitAccepted:
    """Upload logs and queue the Table I sweep over them in one request."""
    body, uploads = await _read_request(request, multipart=True)
    return await run_in_threadpool(_submit, "sweep", body, uploads, store, jobs, settings,
                                  slots)
