"""Service settings, read from the environment (prefix ``KOOPNAV_``).

There is deliberately no import-time singleton: ``get_settings()`` is a cached factory used as a
FastAPI dependency, so tests can pass their own ``Settings`` to ``create_app`` or override the
dependency.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

MiB = 1024 * 1024


class Settings(BaseSettings):
    """Everything the service can be configured with; validators refuse unsafe values."""

    model_config = SettingsConfigDict(env_prefix="KOOPNAV_", extra="ignore")

    #: root directory of the on-disk store (logs, models, jobs)
    store: Path = Field(default=Path("./koopnav-store"))
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=1, le=65535)

    #: largest accepted upload (one file) in bytes; larger requests get 413
    max_upload_bytes: int = Field(default=64 * MiB, ge=1024, le=4096 * MiB)
    #: largest accepted log, in samples (2e6 samples = 11 h at 50 Hz)
    max_samples_per_log: int = Field(default=2_000_000, ge=2, le=50_000_000)
    #: most logs one fit or sweep may name
    max_logs_per_fit: int = Field(default=1000, ge=1, le=100_000)
    #: worker processes running fits; each holds a full dataset in memory
    max_fit_workers: int = Field(default=1, ge=1, le=64)
    #: queued + running jobs above which new submissions get 429
    max_queued_jobs: int = Field(default=16, ge=1, le=10_000)
    #: how many loaded models the predict endpoint keeps in memory
    model_cache_size: int = Field(default=32, ge=1, le=10_000)

    @field_validator("store", mode="before")
    @classmethod
    def _store_not_empty(cls, v: object) -> object:
        # Path("") is ".", so an empty KOOPNAV_STORE would silently mean the working directory.
        if isinstance(v, str) and not v.strip():
            raise ValueError("store must not be empty")
        return v

    @field_validator("store")
    @classmethod
    def _store_not_root(cls, v: Path) -> Path:
        # Refuse the filesystem root or an empty path: the store creates and deletes files
        # under it, which must never be "/" by accident (e.g. KOOPNAV_STORE="").
        if v.resolve() == Path(v.resolve().anchor):
            raise ValueError("store must be a directory other than the filesystem root")
        return v

    @field_validator("host")
    @classmethod
    def _host_nonempty(cls, v: str) -> str:
        if not v.strip():
            raise ValueError("host must not be empty")
        return v.strip()


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings, read from the environment on first use."""
    return Settings()
