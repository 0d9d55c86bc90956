"""The learned models: pure math on numpy/scipy (torch only inside MLP training, casadi only in
the NLP's CasADi steps); no fastapi, no pydantic, no I/O.

Logs (:class:`Trajectory`) become windows (``dataset``), windows become EDMD sums (``edmd``,
over the ``observables``), sums become models (``models``: one class per kind behind
``DynamicsModel``), and :mod:`~service.koopman.fitting` is what the service calls.
"""

from service.koopman.fitting import (
    FitResult,
    leaderboard,
    predict_world,
    run_fit,
    run_sweep,
)
from service.koopman.models import DynamicsModel, model_class, model_from_arrays
from service.koopman.spec import MODEL_KINDS, DatasetSpec, ModelKind, ModelSpec
from service.koopman.trajectory import Trajectory

__all__ = [
    "MODEL_KINDS",
    "DatasetSpec",
    "DynamicsModel",
    "FitResult",
    "ModelKind",
    "ModelSpec",
    "Trajectory",
    "leaderboard",
    "model_class",
    "model_from_arrays",
    "predict_world",
    "run_fit",
    "run_sweep",
]
