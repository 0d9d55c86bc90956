"""The interface every forward-model kind implements, and the registry of kinds.

A model maps a batch of window-local states x_0 (N, n) and command sequences U (N, H, 3) to the
predicted states (N, H + 1, n), with n = 6 ([px, py, yaw, vx, vy, wz]) or 8 (with the phase
clock [sin 2 pi c, cos 2 pi c] appended, the paper's "phase augmented" state).

Each kind is one class (after pykoopman's regressors behind ``BaseRegressor``) that owns
everything that differs between kinds, so no caller dispatches on the kind:

* what a :class:`~service.koopman.spec.ModelSpec` of the kind means before any data is read:
  :meth:`~DynamicsModel.uses_phase_for`, :meth:`~DynamicsModel.state_dim_for`,
  :meth:`~DynamicsModel.lift_dim_for` (Table I's count), :meth:`~DynamicsModel.label`;
* fitting: :meth:`~DynamicsModel.fit` on training windows; the closed-form kinds
  (:class:`SumsModel`) fit from EDMD sums (paper eq. 1) that a sweep shares between kinds;
* prediction: :meth:`~DynamicsModel.rollout` (numpy) and, for the MPC, the local initial
  state, an exact or finite-difference Jacobian (:meth:`~DynamicsModel.linearize`), the
  condensed form of the lifted-linear kinds (:meth:`~DynamicsModel.condensed`) and the CasADi
  step of the NLP (:meth:`~DynamicsModel.casadi_step`);
* (de)serialisation: :meth:`~DynamicsModel.params` / :meth:`~DynamicsModel.from_params`.

A new kind is one module with one such class plus one line in
:mod:`service.koopman.models.registry` (and its name in ``spec.ModelKind``, the enum the HTTP
schema publishes).
"""

from __future__ import annotations

import json
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from service.arrays import FloatArray
from service.errors import InvalidInput
from service.koopman.dataset import WindowSet
from service.koopman.edmd import NamedSums
from service.koopman.observables import Lifting
from service.koopman.spec import ModelSpec
from service.koopman.trajectory import PHASE_FEATURES, STATE_COLUMNS, model_state_dim

#: progress callback: (fraction in [0, 1], message)
Progress = Callable[[float, str], None]
#: rates a candidate model (lower is better), e.g. ``metrics.rollout_score`` on training data
Score = Callable[["DynamicsModel"], float]

META_KEY = "__meta__"
#: names of the model-state entries (the first 6, or all 8 with phase)
STATE_NAMES: tuple[str, ...] = (*STATE_COLUMNS, *PHASE_FEATURES)
COMMAND_NAMES: tuple[str, ...] = ("u_vx", "u_vy", "u_wz")
#: command entries counted into the lifted dimension, as Table I does
N_COMMANDS = len(COMMAND_NAMES)
#: physical entries of the model state every MPC prediction reads ([px, py, yaw, vx, vy, wz])
N_PHYSICAL = len(STATE_COLUMNS)


def phase_tag(uses_phase: bool) -> str:
    """Table I's suffix: ``PA`` (phase augmented) or ``NP``."""
    return "PA" if uses_phase else "NP"


class DynamicsModel(ABC):
    """A learned (or analytic) discrete-time forward model with step ``dt``."""

    kind: ClassVar[str]
    #: the kind can append the gait clock to its state (``spec.phase`` is ignored otherwise)
    supports_phase: ClassVar[bool] = True
    #: only the NLP path (IPOPT) can use the kind in the MPC: its dynamics are not linear in a
    #: lifted space and have no exact Jacobian for the sequential QPs
    nlp_only: ClassVar[bool] = False

    def __init__(self, spec: ModelSpec, dt: float) -> None:
        self.spec = spec
        self.dt = float(dt)

    # ------------------------------------------------------------ the spec, before any data

    @classmethod
    def uses_phase_for(cls, spec: ModelSpec) -> bool:
        return spec.phase and cls.supports_phase

    @classmethod
    def state_dim_for(cls, spec: ModelSpec) -> int:
        return model_state_dim(cls.uses_phase_for(spec))

    @classmethod
    def lift_dim_for(cls, spec: ModelSpec) -> int | None:
        """Dimension of [phi(x); u] as Table I counts it, from the spec alone (so an oversized
        fit is refused before any data is read), or None for kinds that lift nothing."""
        return None

    @classmethod
    @abstractmethod
    def label(cls, spec: ModelSpec) -> str:
        """Table I style name, e.g. ``Koopman-PA (Poly3+Cross+Trig)``."""

    # ------------------------------------------------------------ fitting

    @classmethod
    @abstractmethod
    def fit(cls, spec: ModelSpec, train: WindowSet, *, seed: int, progress: Progress,
            score: Score | None) -> DynamicsModel:
        """Fit on the training windows; ``score`` may choose between candidate fits."""

    # ------------------------------------------------------------ the fitted model

    @property
    def uses_phase(self) -> bool:
        return type(self).uses_phase_for(self.spec)

    @property
    def state_dim(self) -> int:
        return type(self).state_dim_for(self.spec)

    @property
    def lift_dim(self) -> int | None:
        """Dimension of [phi(x); u] as Table I counts it, or None for non-lifted models."""
        return None

    @abstractmethod
    def rollout(self, x0: FloatArray, U: FloatArray) -> FloatArray:
        """Predict (N, H + 1, n) states from x0 (N, n) under commands U (N, H, 3)."""

    def local_state(self, state: FloatArray) -> FloatArray:
        """The world state (7,: px, py, yaw, vx, vy, wz, phase) in its own frame: pose 0, body
        velocities kept, phase as [sin 2 pi c, cos 2 pi c] when the model uses it (section
        V-B: the frame the model was fitted in). Raises InvalidInput for a missing phase."""
        x0 = np.zeros(self.state_dim)
        x0[3:6] = state[3:6]
        if self.uses_phase:
            c = float(state[6])
            if not np.isfinite(c):
                raise InvalidInput("this model uses the gait phase: give state.phase",
                                   field="state.phase")
            x0[6], x0[7] = np.sin(2 * np.pi * c), np.cos(2 * np.pi * c)
        return x0

    # ------------------------------------------------------------ the MPC's view

    def local_rollout(self, x0: FloatArray, U: FloatArray) -> FloatArray:
        """Physical states x_1..x_H (H, 6) from one local state x0 (n,) under U (H, 3)."""
        H = U.shape[0]
        return self.rollout(x0[None], np.asarray(U, dtype=np.float64).reshape(1, H, 3))[
            0, 1:, :N_PHYSICAL]

    def predict_local(self, x0: FloatArray, U: FloatArray) -> FloatArray:
        """The MPC's true prediction X (H, 6); kinds with their own recursion override it so
        that X and :meth:`linearize`'s Jacobian come from the same arithmetic."""
        return self.local_rollout(x0, U)

    def linearize(self, x0: FloatArray, U: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(X (H, 6), J = dX/dU (H, 6, 3H)) at U (H, 3); here by forward differences through
        one batched rollout (kinds with an exact Jacobian override it)."""
        U = np.asarray(U, dtype=np.float64)
        H = U.shape[0]
        X = self.predict_local(x0, U)
        eps = 1e-6
        pert = U.reshape(1, -1) + eps * np.eye(3 * H)
        Xp = self.rollout(np.repeat(x0[None], 3 * H, 0),
                          pert.reshape(-1, H, 3))[:, 1:, :N_PHYSICAL]
        J = np.moveaxis((Xp - X[None]) / eps, 0, -1)
        return X, J

    def condensed(self, x0: FloatArray, horizon: int) -> tuple[FloatArray, FloatArray] | None:
        """(c (H, 6), G (H, 6, 3H)) with X = c + G U exactly, for kinds whose prediction is
        affine in the commands; None otherwise."""
        return None

    def local_linearizer(self, x0: FloatArray, horizon: int) -> LocalLinearizer:
        """X(U) and (X, dX/dU) from one local state x0 over ``horizon`` steps, with what
        depends only on (x0, horizon) computed once (an MPC solve evaluates many U)."""
        return LocalLinearizer(self, x0, horizon)

    def casadi_initial(self, x0: FloatArray) -> FloatArray:
        """The NLP's initial shooting state S_0 for the local state x0 (here x0 itself)."""
        return np.asarray(x0, dtype=np.float64).copy()

    @abstractmethod
    def casadi_step(self, s: Any, u: Any) -> Any:
        """S_{k+1} = f(S_k, u_k) as CasADi expressions (``casadi.SX``; casadi is imported only
        by the NLP path); S[:6] must be [px, py, yaw, vx, vy, wz]."""

    # ------------------------------------------------------------ (de)serialisation

    @abstractmethod
    def params(self) -> dict[str, FloatArray]:
        """The numeric parameters, enough to rebuild the model with :meth:`from_params`."""

    @classmethod
    @abstractmethod
    def from_params(
        cls, spec: ModelSpec, dt: float, params: dict[str, FloatArray], extra: dict[str, Any]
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

    def to_arrays(self) -> dict[str, NDArray[Any]]:
        """Everything as plain numeric/str arrays (``np.savez``-able, loads without pickle)."""
        meta = {"kind": self.kind, "spec": self.spec.to_dict(), "dt": self.dt,
                "extra": self.extra()}
        out: dict[str, NDArray[Any]] = {
            k: np.asarray(v, dtype=np.float64) for k, v in self.params().items()
        }
        out[META_KEY] = np.array(json.dumps(meta))
        return out

    def _check_inputs(self, x0: FloatArray, U: FloatArray) -> tuple[FloatArray, FloatArray]:
        x0 = np.asarray(x0, dtype=np.float64)
        U = np.asarray(U, dtype=np.float64)
        if x0.ndim != 2 or x0.shape[1] != self.state_dim:
            raise ValueError(f"x0 must be (N, {self.state_dim}), got {x0.shape}")
        if U.ndim != 3 or U.shape[0] != x0.shape[0] or U.shape[2] != 3:
            raise ValueError(f"U must be (N, H, 3), got {U.shape}")
        return x0, U


class SumsModel(DynamicsModel):
    """A kind fitted in closed form from EDMD sums (paper eq. 1).

    Kinds of one ``sums_family`` solve from the same sums: a smaller dictionary's features are
    a subset of a larger one's, and the NP state is a subset of the PA state, so a sweep
    accumulates the family's largest dictionary once and solves every grid point from it.
    """

    #: kinds with the same family solve from the same :meth:`statistics`
    sums_family: ClassVar[str]

    @classmethod
    @abstractmethod
    def fit_lifting(cls, spec: ModelSpec) -> Lifting:
        """The dictionary a single fit of ``spec`` accumulates."""

    @classmethod
    @abstractmethod
    def statistics(cls, lifting: Lifting, phase: bool, ws: WindowSet,
                   progress: Progress) -> NamedSums:
        """One streaming pass over ``ws``: the named sums of the family for ``lifting``."""

    @classmethod
    @abstractmethod
    def from_statistics(cls, spec: ModelSpec, dt: float, sums: NamedSums,
                        score: Score | None) -> DynamicsModel:
        """Solve ``spec``'s regression from (possibly larger) sums of the family."""

    @classmethod
    def fit(cls, spec: ModelSpec, train: WindowSet, *, seed: int, progress: Progress,
            score: Score | None) -> DynamicsModel:
        sums = cls.statistics(cls.fit_lifting(spec), cls.uses_phase_for(spec), train, progress)
        return cls.from_statistics(spec, train.dt, sums, score)


class LocalLinearizer:
    """:meth:`DynamicsModel.predict_local` and :meth:`DynamicsModel.linearize` at a fixed x0;
    kinds that can precompute part of the map for (x0, H) return a subclass."""

    def __init__(self, model: DynamicsModel, x0: FloatArray, horizon: int) -> None:
        self.model = model
        self.x0 = np.asarray(x0, dtype=np.float64)
        self.H = int(horizon)

    def predict(self, U: FloatArray) -> FloatArray:
        """X (H, 6) for U (H, 3) or (3H,)."""
        return self.model.predict_local(self.x0, np.asarray(U, dtype=np.float64)
                                        .reshape(self.H, 3))

    def linearize(self, U: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(X (H, 6), J (H, 6, 3H)) at U (H, 3) or (3H,)."""
        return self.model.linearize(self.x0, np.asarray(U, dtype=np.float64)
                                    .reshape(self.H, 3))
