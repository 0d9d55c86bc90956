"""The interface every forward model implements, and its (de)serialisation.

A model maps a batch of window-local states x_0 (N, n) and command sequences U (N, H, 3) to the
predicted states (N, H + 1, n), with n = 6 ([px, py, yaw, vx, vy, wz]) or 8 (with the phase
clock [sin 2 pi c, cos 2 pi c] appended, the paper's "phase augmented" state).
"""

from __future__ import annotations

import json
from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np

from service.errors import CorruptData
from service.koopman.spec import ModelSpec

META_KEY = "__meta__"


class DynamicsModel(ABC):
    """A learned (or analytic) discrete-time forward model with step ``dt``."""

    kind: ClassVar[str]

    def __init__(self, spec: ModelSpec, dt: float) -> None:
        self.spec = spec
        self.dt = float(dt)

    @property
    def uses_phase(self) -> bool:
        return self.spec.uses_phase

    @property
    def state_dim(self) -> int:
        return 8 if self.uses_phase else 6

    @property
    def lift_dim(self) -> int | None:
        """Dimension of [phi(x); u] as Table I counts it, or None for non-lifted models."""
        return None

    @abstractmethod
    def rollout(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Predict (N, H + 1, n) states from x0 (N, n) under commands U (N, H, 3)."""

    @abstractmethod
    def params(self) -> dict[str, np.ndarray]:
        """The numeric parameters, enough to rebuild the model with :meth:`from_params`."""

    @classmethod
    @abstractmethod
    def from_params(
        cls, spec: ModelSpec, dt: float, params: dict[str, np.ndarray], extra: dict[str, Any]
    ) -> DynamicsModel: ...

    def extra(self) -> dict[str, Any]:
        """JSON-able metadata stored beside the parameters (e.g. the clipping report)."""
        return {}

    def info(self) -> dict[str, Any]:
        """JSON-able description for the API: matrices, eigenvalues, clipping."""
        return {
            "state_dim": self.state_dim,
            "lift_dim": self.lift_dim,
            "A": None,
            "B": None,
            "eigenvalues": None,
            "clipping": None,
        }

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Everything as plain numeric/str arrays (``np.savez``-able, loads without pickle)."""
        meta = {"kind": self.kind, "spec": self.spec.to_dict(), "dt": self.dt,
                "extra": self.extra()}
        out = {k: np.asarray(v, dtype=np.float64) for k, v in self.params().items()}
        out[META_KEY] = np.array(json.dumps(meta))
        return out

    def _check_inputs(self, x0: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x0 = np.asarray(x0, dtype=np.float64)
        U = np.asarray(U, dtype=np.float64)
        if x0.ndim != 2 or x0.shape[1] != self.state_dim:
            raise ValueError(f"x0 must be (N, {self.state_dim}), got {x0.shape}")
        if U.ndim != 3 or U.shape[0] != x0.shape[0] or U.shape[2] != 3:
            raise ValueError(f"U must be (N, H, 3), got {U.shape}")
        return x0, U


_REGISTRY: dict[str, type[DynamicsModel]] = {}


def register(cls: type[DynamicsModel]) -> type[DynamicsModel]:
    _REGISTRY[cls.kind] = cls
    return cls


def model_class(kind: str) -> type[DynamicsModel]:
    try:
        return _REGISTRY[kind]
    except KeyError:
        raise CorruptData(
            f"unknown model kind {kind!r}; known: {', '.join(sorted(_REGISTRY))}"
        ) from None


def model_from_arrays(arrays: dict[str, np.ndarray]) -> DynamicsModel:
    """Rebuild a model from :meth:`DynamicsModel.to_arrays` output."""
    try:
        meta = json.loads(str(arrays[META_KEY][()]))
        spec = ModelSpec.from_dict(meta["spec"])
        params = {k: np.asarray(v) for k, v in arrays.items() if k != META_KEY}
        return model_class(meta["kind"]).from_params(spec, meta["dt"], params, meta["extra"])
    except CorruptData:
        raise
    except (KeyError, ValueError, TypeError) as exc:
        raise CorruptData(f"model arrays cannot be decoded: {exc}") from exc
