"""Tiny fitted models for the MPC tests (one fit per kind per test session, cached)."""

from __future__ import annotations

from functools import cache, lru_cache

from service.koopman.fitting import run_fit
from service.koopman.models.base import DynamicsModel
from service.koopman.spec import DatasetSpec, ModelSpec
from tests.helpers import synthetic_trajectory

DS = DatasetSpec(dt=0.5, window=8, window_stride=10, validation_fraction=0.0, seed=0,
                 rollout_horizon=4)


@lru_cache(maxsize=1)
def _trajs() -> tuple:
    return tuple(synthetic_trajectory(i, duration=40.0) for i in range(4))


@cache
def fitted(kind: str, poly_degree: int = 2, cross: bool = False, trig: bool = False,
           phase: bool = True) -> DynamicsModel:
    """A small model of ``kind`` fitted on synthetic walking data (MLP: 2 epochs)."""
    spec = ModelSpec(kind=kind, poly_degree=poly_degree, cross=cross, trig=trig, phase=phase,
                     epochs=2, max_train_samples=2000)
    return run_fit(list(_trajs()), spec, DS).model
