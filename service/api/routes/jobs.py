"""Fit and sweep jobs: poll their status, cancel them."""

from __future__ import annotations

from fastapi import APIRouter, Response, status

from service.api import convert
from service.api.deps import JobsDep, StoreDep
from service.api.routing import JSONRoute
from service.api.schemas import ErrorBody, JobList, JobPublic

router = APIRouter(prefix="/v1/jobs", tags=["jobs"], route_class=JSONRoute)


@router.get("", response_model=JobList)
def list_jobs(store: StoreDep) -> JobList:
    return JobList.model_validate(convert.public_listing(JobPublic, store.list_jobs()))


@router.get("/{job_id}", response_model=JobPublic, responses={404: {"model": ErrorBody}})
def get_job(job_id: str, store: StoreDep) -> JobPublic:
    """Status, progress (0..1), and on success ``model_id`` (sweeps: ``model_ids``, leaderboard)."""
    return convert.public(JobPublic, store.get_job(job_id), "job")


@router.post(
    "/{job_id}/cancel",
    response_model=JobPublic,
    responses={404: {"model": ErrorBody},
               409: {"model": ErrorBody, "description": "the job has already finished"}},
)
def cancel_job(job_id: str, jobs: JobsDep) -> JobPublic:
    """Cancel a queued or running job: a running job's worker process is killed at once and
    the models it stored are removed; the record stays, with status ``cancelled``."""
    return convert.public(JobPublic, jobs.cancel(job_id), "job")


@router.delete("/{job_id}", status_code=status.HTTP_204_NO_CONTENT,
               responses={404: {"model": ErrorBody}})
def delete_job(job_id: str, jobs: JobsDep) -> Response:
    """Delete a job's record; a queued or running job is cancelled first (its worker killed).
    The models of a finished job are kept (delete them under ``/v1/models``)."""
    jobs.delete(job_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)
