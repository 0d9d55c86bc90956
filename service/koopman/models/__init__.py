"""Forward-model kinds, one module each, behind :class:`DynamicsModel` (the interface, in
``base.py``) and registered in ``registry.py``."""

from service.koopman.models.base import DynamicsModel, SumsModel
from service.koopman.models.integrator import IntegratorModel
from service.koopman.models.lifted import (
    ComponentLinearModel,
    KoopmanModel,
    LiftedLinearModel,
    LinearModel,
)
from service.koopman.models.mlp import MLPModel
from service.koopman.models.registry import (
    MODEL_CLASSES,
    label,
    lift_dim,
    model_class,
    model_from_arrays,
    uses_phase,
)
from service.koopman.models.se2 import SE2KoopmanModel

__all__ = [
    "MODEL_CLASSES",
    "ComponentLinearModel",
    "DynamicsModel",
    "IntegratorModel",
    "KoopmanModel",
    "LiftedLinearModel",
    "LinearModel",
    "MLPModel",
    "SE2KoopmanModel",
    "SumsModel",
    "label",
    "lift_dim",
    "model_class",
    "model_from_arrays",
    "uses_phase",
]
