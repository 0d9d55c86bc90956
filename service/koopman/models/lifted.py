"""Models linear in a lifted space: Koopman (EDMD), Linear, Component-wise Linear.

phi(x_{t+1}) = A phi(x_t) + B u_t (paper section IV-A); x_t = the first n entries of phi(x_t).

* ``koopman``: phi = the dictionary of section V-C on the whole state (6 or 8 entries).
* ``linear``: phi(x) = x, a linear system in the original state (section V-D).
* ``component_linear``: after Li et al. 2022, each axis (x, y, yaw) is its own block: the
  velocity v_i from its own value and its own command (v_i' = a v_i + b u_i) and the position
  p_i from its own value and velocity (p_i' = c p_i + e v_i). No phase.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from service.koopman.clipping import ClipReport, eig_pairs, spectral_clip
from service.koopman.edmd import GramAccumulator
from service.koopman.models.base import DynamicsModel, register
from service.koopman.observables import Identity, Lifting, paper_lifting
from service.koopman.spec import ModelSpec

STATE_NAMES: tuple[str, ...] = ("px", "py", "yaw", "vx", "vy", "wz", "sin_phase", "cos_phase")
COMMAND_NAMES: tuple[str, ...] = ("u_vx", "u_vy", "u_wz")


def lifting_for(spec: ModelSpec) -> Lifting:
    if spec.kind == "koopman":
        return paper_lifting(spec.poly_degree, spec.cross, spec.trig)
    return Lifting((Identity(),))


class LiftedLinearModel(DynamicsModel):
    """phi_{t+1} = A phi_t + B u_t, with A spectrally clipped when the spec asks for it."""

    def __init__(
        self,
        spec: ModelSpec,
        dt: float,
        A: np.ndarray,
        B: np.ndarray,
        A_raw: np.ndarray | None = None,
        clip: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(spec, dt)
        self.lifting = lifting_for(spec)
        self.A = np.asarray(A, dtype=np.float64)
        self.B = np.asarray(B, dtype=np.float64)
        self.A_raw = self.A if A_raw is None else np.asarray(A_raw, dtype=np.float64)
        self.clip = clip

    @property
    def names(self) -> list[str]:
        return self.lifting.feature_names(STATE_NAMES[: self.state_dim])

    @property
    def lift_dim(self) -> int | None:
        return self.A.shape[0] + 3

    def lift(self, x: np.ndarray) -> np.ndarray:
        return self.lifting.transform(x)

    def rollout(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        x0, U = self._check_inputs(x0, U)
        n = self.state_dim
        phi = self.lift(x0)
        out = np.empty((x0.shape[0], U.shape[1] + 1, n))
        out[:, 0] = x0
        At, Bt = self.A.T, self.B.T
        for k in range(U.shape[1]):
            phi = phi @ At + U[:, k] @ Bt
            out[:, k + 1] = phi[:, :n]
        return out

    def params(self) -> dict[str, np.ndarray]:
        return {"A": self.A, "B": self.B, "A_raw": self.A_raw}

    def extra(self) -> dict[str, Any]:
        return {"clipping": self.clip}

    @classmethod
    def from_params(
        cls, spec: ModelSpec, dt: float, params: dict[str, np.ndarray], extra: dict[str, Any]
    ) -> DynamicsModel:
        return cls(spec, dt, params["A"], params["B"], params.get("A_raw"), extra.get("clipping"))

    def info(self) -> dict[str, Any]:
        return {
            "state_dim": self.state_dim,
            "lift_dim": self.lift_dim,
            "feature_names": self.names,
            "A": self.A.tolist(),
            "B": self.B.tolist(),
            "eigenvalues": {"before": eig_pairs(self.A_raw), "after": eig_pairs(self.A)},
            "clipping": self.clip,
        }


def finish_linear(
    cls: type[LiftedLinearModel],
    spec: ModelSpec,
    dt: float,
    K: np.ndarray,
    p: int,
    scale: np.ndarray | None = None,
    score: Callable[[DynamicsModel], float] | None = None,
) -> LiftedLinearModel:
    """Split K = [A B], clip A when asked, build the model.

    ``scale`` and ``score`` are passed to :func:`spectral_clip` (``score`` rates a candidate
    *model*; lower is better).
    """
    A_raw, B = K[:, :p], K[:, p:]
    report: ClipReport | None = None
    A = A_raw
    if spec.spectral_clipping:
        rate = None if score is None else (lambda Ac: score(cls(spec, dt, Ac, B)))
        A, report = spectral_clip(A_raw, scale=scale, score=rate)
    return cls(spec, dt, A, B, A_raw, None if report is None else report.to_dict())


@register
class KoopmanModel(LiftedLinearModel):
    kind = "koopman"


@register
class LinearModel(LiftedLinearModel):
    kind = "linear"


@register
class ComponentLinearModel(LiftedLinearModel):
    kind = "component_linear"

    @property
    def uses_phase(self) -> bool:
        return False


def accumulate_lifted(
    lifting: Lifting, n: int, chunks: Any, acc: GramAccumulator | None = None
) -> GramAccumulator:
    """Sums for EDMD over window chunks: features [phi(x_k); u_k], targets phi(x_{k+1})."""
    p = lifting.dim(n)
    acc = acc or GramAccumulator(p + 3, p)
    for x, u in chunks:
        w, L = x.shape[:2]
        # feature-major: (n, w, L) states -> (p, w, L) features, contiguous per feature
        xt = np.ascontiguousarray(np.moveaxis(x[:, :, :n], 2, 0)).reshape(n, w * L)
        phi = lifting.transform_t(xt).reshape(p, w, L)
        psi = np.empty((p + 3, w, L - 1))
        psi[:p] = phi[:, :, :-1]
        psi[p:] = np.moveaxis(u, 2, 0)
        acc.update_t(psi.reshape(p + 3, -1), phi[:, :, 1:].reshape(p, -1))
    return acc


def solve_component_linear(
    solve: Callable[[list[str], list[str]], np.ndarray], spec: ModelSpec, dt: float
) -> LiftedLinearModel:
    """Block-structured least squares; ``solve(features, targets)`` regresses by feature name."""
    A = np.zeros((6, 6))
    B = np.zeros((6, 3))
    for axis in range(3):
        p_name, v_name, u_name = STATE_NAMES[axis], STATE_NAMES[axis + 3], COMMAND_NAMES[axis]
        kp = solve([p_name, v_name], [p_name])
        A[axis, axis], A[axis, axis + 3] = kp[0]
        kv = solve([v_name, u_name], [v_name])
        A[axis + 3, axis + 3], B[axis + 3, axis] = kv[0]
    return finish_linear(ComponentLinearModel, spec, dt, np.hstack([A, B]), 6)
