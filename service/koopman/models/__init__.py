"""Forward-model kinds, one module each, behind :class:`DynamicsModel`."""

from service.koopman.models.base import DynamicsModel, model_class, model_from_arrays
from service.koopman.models.integrator import IntegratorModel
from service.koopman.models.lifted import (
    ComponentLinearModel,
    KoopmanModel,
    LiftedLinearModel,
    LinearModel,
)
from service.koopman.models.mlp import MLPModel
from service.koopman.models.se2 import SE2KoopmanModel

__all__ = [
    "ComponentLinearModel",
    "DynamicsModel",
    "IntegratorModel",
    "KoopmanModel",
    "LiftedLinearModel",
    "LinearModel",
    "MLPModel",
    "SE2KoopmanModel",
    "model_class",
    "model_from_arrays",
]
