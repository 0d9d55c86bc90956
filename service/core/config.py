"""Service settings, read from the environment (prefix ``KOOPNAV_``).

There is deliberately no import-time singleton: ``get_settings()`` is a cached factory used as a
FastAPI dependency, so tests can pass their own ``Settings`` to ``create_app`` or override the
dependency.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Annotated

from pydantic import AliasChoices, Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from service.sessions import LOOP_STEP_S, POOL_LOAD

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
    #: most messages a ROS 2 bag upload may hold, all topics together, counted in the file
    #: before it is read (each is walked, and those of the chosen topics kept, ~150 bytes
    #: each). A 64 MiB bag of 50 Hz odometry + commands holds ~150,000.
    max_bag_messages: int = Field(default=1_000_000, ge=100, le=100_000_000)
    #: most bytes the compressed chunks of an MCAP bag upload may inflate to, all together;
    #: each chunk is inflated with this bound before rosbags reads it (a decompression bomb
    #: stops here). 4x the default upload cap: odometry compresses ~3-5x with zstd.
    max_bag_decompressed_bytes: int = Field(default=256 * MiB, ge=1 * MiB, le=16_384 * MiB)
    #: most logs one fit or sweep may name
    max_logs_per_fit: int = Field(default=1000, ge=1, le=100_000)
    #: worker processes running fits; each holds a full dataset in memory
    max_fit_workers: int = Field(default=1, ge=1, le=64)
    #: niceness added to fit worker processes so they yield the CPU to request handling
    fit_worker_nice: int = Field(default=10, ge=0, le=19)
    #: queued + running jobs above which new submissions get 429
    max_queued_jobs: int = Field(default=16, ge=1, le=10_000)
    #: how many loaded models the predict endpoint keeps in memory
    model_cache_size: int = Field(default=32, ge=1, le=10_000)
    #: largest lifted dimension (Table I count: observables + 3 commands) a fit may ask for;
    #: the dictionary's Gram matrices grow with its square. The paper's largest is 72.
    max_lift_dim: int = Field(default=128, ge=4, le=4096)
    #: wall-clock limit of one fit or sweep job (s); the worker is killed past it and the job
    #: fails. The paper-size sweep takes minutes; a day-long job is a mistake or an attack.
    max_job_seconds: float = Field(default=3600.0, gt=0, le=7 * 86_400)
    #: MLP training cost a spec may ask for, in multiply-adds (epochs x training samples x
    #: network parameters); the paper's 400 epochs x 200k samples x [32, 32] is 1.3e11
    max_mlp_work: float = Field(default=1.5e12, gt=0)
    #: MLP optimiser steps a spec may ask for (epochs x batches per epoch); the per-step Python
    #: overhead dominates tiny batches. The paper's settings take 78k steps.
    max_mlp_steps: int = Field(default=1_000_000, ge=1)
    #: uploaded logs parsed at the same time (each holds ~7x its upload size while parsing);
    #: further uploads wait up to ``upload_wait_s`` for a slot, then get 429
    max_concurrent_uploads: int = Field(default=2, ge=1, le=64)
    upload_wait_s: float = Field(default=10.0, ge=0, le=600)

    #: largest JSON request body (bytes); JSON bodies are parsed in memory, so they get a far
    #: smaller limit than file uploads (``max_upload_bytes``). 413 beyond it.
    max_json_bytes: int = Field(default=1 * MiB, ge=1024, le=256 * MiB)

    # ---- the HTTP server (uvicorn; service/api/server.py)
    #: open connections above which the oldest idle one is closed to make room; a new one is
    #: refused with 503 only when every open connection has a request in flight. Also lowered
    #: to fit the process's file-descriptor limit.
    max_connections: int = Field(default=256, ge=4, le=100_000)
    #: an idle keep-alive connection is closed after this many seconds
    keepalive_timeout_s: float = Field(default=5.0, gt=0, le=3600)
    #: a connection must deliver a complete request head within this many seconds of opening
    #: (or of its previous response); slow or silent clients are cut off, token or not
    header_timeout_s: float = Field(default=10.0, gt=0, le=3600)
    #: longest pause (s) between two chunks of a request body before the request gets 408
    body_timeout_s: float = Field(default=30.0, gt=0, le=3600)
    #: on SIGTERM, requests in flight get this long (s) to finish before they are cancelled
    shutdown_timeout_s: float = Field(default=5.0, ge=0, le=3600)

    # ---- auth (docs/security.md)
    #: bearer tokens, any of which is accepted; empty = auth off. From ``KOOPNAV_TOKEN``, several
    #: separated by commas (NoDecode: the env value is split here, not parsed as JSON). A
    #: ``KOOPNAV_TOKEN`` that is set but holds no token ("", ",", spaces) is refused: it would
    #: silently mean "auth off".
    tokens: Annotated[tuple[str, ...], NoDecode] = Field(
        default=(), validation_alias=AliasChoices("KOOPNAV_TOKEN", "tokens")
    )

    # ---- MPC, planning and sessions: caps so one request cannot take the server down
    #: longest MPC horizon (steps) a request may ask for
    max_horizon: int = Field(default=50, ge=1, le=1000)
    #: most obstacles in one MPC, plan or session request
    max_obstacles: int = Field(default=500, ge=0, le=100_000)
    #: most obstacle vertices in one request, all obstacles together (a circle counts 1, a
    #: segment 2, a box 4); bounds the edge loops of A* and of the MPC's distance rows
    max_obstacle_vertices: int = Field(default=10_000, ge=4, le=10_000_000)
    #: most point-to-edge distance evaluations of one A* occupancy grid (cells near each
    #: obstacle x its edges), checked before any grid is allocated
    max_plan_work: float = Field(default=5e7, ge=1e4)
    #: most distance constraint rows an MPC problem can have (horizon x footprint circles x
    #: obstacles): each is a row of the dense QP
    max_mpc_rows: int = Field(default=2000, ge=1, le=1_000_000)
    #: most circles in a robot footprint
    max_footprint_circles: int = Field(default=8, ge=1, le=64)
    #: most reference waypoints in one MPC request
    max_reference_points: int = Field(default=1000, ge=2, le=100_000)
    #: wall-clock budget handed to the MPC solver per solve, in seconds
    mpc_time_budget_s: float = Field(default=0.5, gt=0, le=60)
    #: most cells of an A* occupancy grid (about 8 bytes of search state each)
    max_grid_cells: int = Field(default=1_000_000, ge=100, le=100_000_000)
    #: grid resolution (m) sessions plan with when the request does not name one
    plan_resolution: float = Field(default=0.05, gt=0, le=10)
    #: live sessions above which creating one answers 429
    max_sessions: int = Field(default=64, ge=1, le=100_000)
    #: a session not touched for this many seconds is dropped
    session_idle_s: float = Field(default=300.0, gt=0, le=7 * 86_400)
    #: a session whose last step took longer than this (ms) steps in a worker thread instead of
    #: on the event loop, which then keeps answering the other sessions (0: every step in a
    #: thread); default service.sessions.LOOP_STEP_S
    session_loop_step_ms: float = Field(default=LOOP_STEP_S * 1e3, ge=0, le=60_000)
    #: child processes that solve the sessions' cheap ticks beside the event loop
    #: (service.solve_pool; single machine only); 0: every solve in this process
    session_workers: int = Field(default=1, ge=0, le=64)
    #: the pool takes the cheap ticks' solves only while the sessions' solves took more than
    #: this fraction of a core lately and several sessions step (0: always); default
    #: service.sessions.POOL_LOAD
    session_pool_load: float = Field(default=POOL_LOAD, ge=0, le=1)

    # ---- beyond one machine (docs/scaling.md); all off by default
    #: Redis holding the sessions and the fit-job queue (RQ) of a cluster of replicas, e.g.
    #: ``redis://10.0.0.5:6379/0``. Unset (the default): sessions in this process's memory,
    #: fits in its own worker processes, the store owned by this one server.
    redis_url: str | None = None
    #: prefix of every Redis key koopnav writes (several deployments can share one Redis)
    redis_prefix: str = Field(default="koopnav", pattern=r"^[A-Za-z0-9_.-]{1,64}$")
    #: seconds a Redis command may take before the request fails with 503
    redis_timeout_s: float = Field(default=2.0, gt=0, le=60)
    #: retries of a fit job whose worker died (killed, out of memory, its machine gone); a
    #: fit that fails by itself (bad data) is not retried: it would fail again
    job_retries: int = Field(default=1, ge=0, le=10)
    #: a queue worker's heartbeat period (s); a job whose worker sent none for 3 periods is
    #: given up (retried or failed) by another worker
    worker_heartbeat_s: int = Field(default=5, ge=1, le=600)
    #: session configurations (obstacles, footprint, path) a replica keeps decoded; they are
    #: immutable, so a replica reads one from Redis once
    session_config_cache: int = Field(default=4096, ge=1, le=1_000_000)

    @field_validator("redis_url")
    @classmethod
    def _redis_scheme(cls, v: str | None) -> str | None:
        v = (v or "").strip()
        if not v:  # KOOPNAV_REDIS_URL="" is "off", as if unset
            return None
        if not v.startswith(("redis://", "rediss://", "unix://")):
            raise ValueError("redis_url must start with redis://, rediss:// or unix://")
        return v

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

    @field_validator("tokens", mode="before")
    @classmethod
    def _split_tokens(cls, v: object) -> object:
        if isinstance(v, str):
            tokens = tuple(t.strip() for t in v.split(",") if t.strip())
            if not tokens:
                # Only an explicit string gets here (the env var is set): "" or "," or "  "
                # would otherwise start the server with auth off, without a word.
                raise ValueError(
                    "KOOPNAV_TOKEN is set but holds no token; unset it to run without auth, "
                    "or give one or more comma-separated tokens of >= 16 characters"
                )
            return tokens
        if isinstance(v, list | tuple):
            return tuple(t.strip() for t in v if isinstance(t, str) and t.strip())
        return v

    @field_validator("tokens")
    @classmethod
    def _tokens_strong_enough(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        # A short token is guessable over a lab network; refuse it rather than run "protected".
        for t in v:
            if len(t) < 16:
                raise ValueError("every token must be at least 16 characters long")
            if not t.isascii() or not t.isprintable() or " " in t:
                raise ValueError("tokens must be printable ASCII without spaces")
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
