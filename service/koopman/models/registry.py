"""The registry of model kinds: kind name -> class, and what a spec means for its kind.

One line per kind in :data:`MODEL_CLASSES`; the names must be those of ``spec.ModelKind`` (the
enum the HTTP schema publishes), in the same order: this module refuses to import otherwise.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.errors import CorruptData, InvalidInput
from service.koopman.models.base import META_KEY, DynamicsModel
from service.koopman.models.integrator import IntegratorModel
from service.koopman.models.lifted import ComponentLinearModel, KoopmanModel, LinearModel
from service.koopman.models.mlp import MLPModel
from service.koopman.models.se2 import SE2KoopmanModel
from service.koopman.spec import MODEL_KINDS, ModelSpec

MODEL_CLASSES: dict[str, type[DynamicsModel]] = {
    cls.kind: cls
    for cls in (
        KoopmanModel,
        LinearModel,
        ComponentLinearModel,
        MLPModel,
        IntegratorModel,
        SE2KoopmanModel,
    )
}
if tuple(MODEL_CLASSES) != MODEL_KINDS:  # pragma: no cover - a programming error
    raise RuntimeError(
        f"model classes {tuple(MODEL_CLASSES)} do not match spec.ModelKind {MODEL_KINDS}"
    )


def model_class(kind: str) -> type[DynamicsModel]:
    """The class of ``kind``; InvalidInput(field="model.kind") listing the valid kinds."""
    try:
        return MODEL_CLASSES[kind]
    except KeyError:
        raise InvalidInput(
            f"unknown model kind {kind!r}; valid kinds: {', '.join(MODEL_CLASSES)}",
            field="model.kind",
        ) from None


def uses_phase(spec: ModelSpec) -> bool:
    """Whether a model of ``spec`` appends the gait clock to its state (phase asked for and
    the kind supports it)."""
    return model_class(spec.kind).uses_phase_for(spec)


def lift_dim(spec: ModelSpec) -> int | None:
    """Lifted dimension of ``spec`` counted as Table I does (observables + 3 commands), or None
    for kinds that lift nothing; from the spec alone, before any data is read."""
    return model_class(spec.kind).lift_dim_for(spec)


def label(spec: ModelSpec) -> str:
    """Table I style name of ``spec``, e.g. ``Koopman-PA (Poly3+Cross+Trig)``."""
    return model_class(spec.kind).label(spec)


def model_from_arrays(arrays: dict[str, NDArray[Any]]) -> DynamicsModel:
    """Rebuild a model from :meth:`DynamicsModel.to_arrays` output; CorruptData if it cannot."""
    try:
        meta = json.loads(str(arrays[META_KEY][()]))
        cls = MODEL_CLASSES.get(meta["kind"])
        if cls is None:
            raise CorruptData(
                f"unknown model kind {meta['kind']!r}; known: {', '.join(sorted(MODEL_CLASSES))}"
            )
        spec = ModelSpec.from_dict(meta["spec"])
        params = {k: np.asarray(v) for k, v in arrays.items() if k != META_KEY}
        return cls.from_params(spec, meta["dt"], params, meta["extra"])
    except CorruptData:
        raise
    except (KeyError, ValueError, TypeError) as exc:
        raise CorruptData(f"model arrays cannot be decoded: {exc}") from exc
