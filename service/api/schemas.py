"""Pydantic request/response models of the HTTP API (the boundary only; the core never sees them).

Split by use: ``*Body`` = what a client sends, ``*Public`` = what the API returns.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from service.koopman.spec import ModelKind

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


class ErrorDetail(BaseModel):
    code: str
    message: str
    field: str | None = None


class ErrorBody(BaseModel):
    detail: ErrorDetail


class CorruptItem(BaseModel):
    id: str
    error: str


# ---------------------------------------------------------------- health


class Health(BaseModel):
    status: Literal["ok"] = "ok"
    version: str


# ---------------------------------------------------------------- logs


class LogPublic(BaseModel):
    id: str
    samples: int
    rate_hz: float
    duration_s: float
    has_phase: bool
    filename: str | None = None
    created_at: str
    sha256: str | None = None


class LogList(BaseModel):
    items: list[LogPublic]
    #: stored logs that failed their checksum (listed so an operator can see them)
    corrupt: list[CorruptItem] = []


# ---------------------------------------------------------------- fits


class ModelBody(BaseModel):
    """Any subset of ``service.koopman.spec.ModelSpec``; omitted fields take its defaults."""

    model_config = ConfigDict(extra="forbid")

    kind: ModelKind | None = None
    poly_degree: int | None = Field(default=None, ge=1, le=3)
    cross: bool | None = None
    trig: bool | None = None
    phase: bool | None = None
    spectral_clipping: bool | None = None
    ridge: FiniteFloat | None = Field(default=None, ge=0)
    hidden: list[Annotated[int, Field(ge=1, le=4096)]] | None = Field(default=None, max_length=8)
    epochs: int | None = Field(default=None, ge=1, le=100_000)
    learning_rate: FiniteFloat | None = Field(default=None, gt=0)
    batch_size: int | None = Field(default=None, ge=1)
    max_train_samples: int | None = Field(default=None, ge=1)


class FitBody(BaseModel):
    """A fit (one model) or sweep (``model`` is then the base of the grid) request."""

    model_config = ConfigDict(extra="forbid")

    logs: list[str] = Field(default_factory=list, description="ids of stored logs")
    model: ModelBody = Field(default_factory=ModelBody)
    dt: FiniteFloat | None = Field(default=None, gt=0, description="model step in seconds")
    window: int | None = Field(default=None, ge=2, description="steps per window")
    window_stride: int | None = Field(default=None, ge=1, description="raw samples between starts")
    validation_fraction: FiniteFloat | None = Field(default=None, ge=0, lt=1)
    seed: int | None = None
    rollout_horizon: int | None = Field(default=None, ge=1, le=1000)


class FitAccepted(BaseModel):
    job_id: str
    log_ids: list[str]
    status: str = "queued"


# ---------------------------------------------------------------- jobs


class JobPublic(BaseModel):
    id: str
    kind: Literal["fit", "sweep"]
    status: Literal["queued", "running", "succeeded", "failed"]
    progress: float
    message: str | None = None
    model_id: str | None = None
    model_ids: list[str] | None = None
    leaderboard: list[dict[str, Any]] | None = None
    error: str | None = None
    created_at: str
    updated_at: str
    request: dict[str, Any]


class JobList(BaseModel):
    items: list[JobPublic]
    corrupt: list[CorruptItem] = []


# ---------------------------------------------------------------- models


class ModelSummary(BaseModel):
    id: str
    kind: str
    label: str | None = None
    spec: dict[str, Any]
    state_dim: int | None = None
    lift_dim: int | None = None
    dt: float
    metrics: dict[str, Any] = {}
    transitions: dict[str, Any] = {}
    fit_seconds: float | None = None
    dataset: dict[str, Any] = {}
    created_at: str
    job_id: str | None = None
    log_ids: list[str] = []


class Eigenvalues(BaseModel):
    before: list[list[float | None]] | None = None
    after: list[list[float | None]] | None = None


class ModelPublic(ModelSummary):
    A: list[list[float | None]] | None = None
    B: list[list[float | None]] | None = None
    eigenvalues: Eigenvalues | None = None
    clipping: dict[str, Any] | None = None
    info: dict[str, Any] = {}


class ModelList(BaseModel):
    items: list[ModelSummary]
    corrupt: list[CorruptItem] = []


class RobotState(BaseModel):
    """Pose in the world frame, velocities in the body frame, optional gait phase in [0, 1)."""

    model_config = ConfigDict(extra="forbid")

    px: FiniteFloat
    py: FiniteFloat
    yaw: FiniteFloat
    vx: FiniteFloat
    vy: FiniteFloat
    wz: FiniteFloat
    phase: FiniteFloat | None = Field(default=None, ge=0, lt=1)


class PredictBody(BaseModel):
    model_config = ConfigDict(extra="forbid")

    state: RobotState
    commands: list[Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)]] = Field(
        min_length=1, max_length=10_000, description="body-frame [vx, vy, wz] per model step"
    )


class PredictedState(BaseModel):
    px: float
    py: float
    yaw: float
    vx: float
    vy: float
    wz: float
    phase: float | None = None


class PredictOut(BaseModel):
    model_id: str
    dt: float
    #: the initial state followed by one state per command (H + 1 entries)
    states: list[PredictedState]
