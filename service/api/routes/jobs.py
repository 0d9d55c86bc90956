"""Fit and sweep jobs: poll their status."""

from __future__ import annotations

from fastapi import APIRouter

from service.api.deps import StoreDep
from service.api.schemas import ErrorBody, JobList, JobPublic

router = APIRouter(prefix="/v1/jobs", tags=["jobs"])


@router.get("", response_model=JobList)
def list_jobs(store: StoreDep) -> JobList:
    listing = store.list_jobs()
    return JobList.model_validate({"items": listing.items, "corrupt": listing.corrupt})


@router.get("/{job_id}", response_model=JobPublic, responses={404: {"model": ErrorBody}})
def get_job(job_id: str, store: StoreDep) -> JobPublic:
    """Status, progress (0..1), and on success ``model_id`` (sweeps: ``model_ids``, leaderboard)."""
    return JobPublic.model_validate(store.get_job(job_id))
