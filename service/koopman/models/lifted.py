"""Models linear in a lifted space: Koopman (EDMD), Linear, Component-wise Linear.

phi(x_{t+1}) = A phi(x_t) + B u_t (paper section IV-A); x_t = the first n entries of phi(x_t).

* ``koopman``: phi = the dictionary of section V-C on the whole state (6 or 8 entries).
* ``linear``: phi(x) = x, a linear system in the original state (section V-D).
* ``component_linear``: after Li et al. 2022, each axis (x, y, yaw) is its own block: the
  velocity v_i from its own value and its own command (v_i' = a v_i + b u_i) and the position
  p_i from its own value and velocity (p_i' = c p_i + e v_i). No phase.

All three are fitted from the same EDMD sums (family ``"lifted"``: features [phi(x_k); u_k],
targets phi(x_{k+1})), and their MPC prediction is affine in the commands (the condensed form,
:meth:`LiftedLinearModel.condensed`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any, ClassVar

import numpy as np

from service.arrays import FloatArray
from service.koopman.dataset import WindowSet
from service.koopman.edmd import GramAccumulator, NamedSums
from service.koopman.models.base import (
    COMMAND_NAMES,
    N_COMMANDS,
    N_PHYSICAL,
    STATE_NAMES,
    DynamicsModel,
    Progress,
    Score,
    phase_tag,
)
from service.koopman.models.clipped import ClippedStateModel, clip_state_matrix
from service.koopman.observables import Identity, Lifting, paper_lifting
from service.koopman.spec import ModelSpec
from service.koopman.trajectory import model_state_dim

__all__ = [
    "COMMAND_NAMES",
    "STATE_NAMES",
    "ComponentLinearModel",
    "KoopmanModel",
    "LiftedLinearModel",
    "LinearModel",
    "accumulate_lifted",
]


def dictionary_label(spec: ModelSpec) -> str:
    """``Poly3+Cross+Trig``: the observables of section V-C that ``spec`` selects."""
    parts = [f"Poly{spec.poly_degree}"]
    if spec.cross:
        parts.append("Cross")
    if spec.trig:
        parts.append("Trig")
    return "+".join(parts)


class LiftedLinearModel(ClippedStateModel):
    """phi_{t+1} = A phi_t + B u_t, with A spectrally clipped when the spec asks for it."""

    sums_family: ClassVar[str] = "lifted"

    def __init__(
        self,
        spec: ModelSpec,
        dt: float,
        A: FloatArray,
        B: FloatArray,
        A_raw: FloatArray | None = None,
        clip: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(spec, dt)
        self.lifting = type(self).fit_lifting(spec)
        self._set_state_matrices(A, B, A_raw, clip)

    # ------------------------------------------------------------ the spec

    @classmethod
    def fit_lifting(cls, spec: ModelSpec) -> Lifting:
        """phi(x) = x (Linear, Component-wise Linear; Koopman overrides it)."""
        return Lifting((Identity(),))

    @classmethod
    def lift_dim_for(cls, spec: ModelSpec) -> int | None:
        return cls.fit_lifting(spec).dim(cls.state_dim_for(spec)) + N_COMMANDS

    # ------------------------------------------------------------ fitting

    @classmethod
    def statistics(cls, lifting: Lifting, phase: bool, ws: WindowSet,
                   progress: Progress) -> NamedSums:
        n = model_state_dim(phase)
        names = lifting.feature_names(STATE_NAMES[:n])
        acc = accumulate_lifted(lifting, n, ws.iter_chunks_reporting(progress))
        return NamedSums(acc, [*names, *COMMAND_NAMES], names)

    @classmethod
    def from_statistics(cls, spec: ModelSpec, dt: float, sums: NamedSums,
                        score: Score | None) -> DynamicsModel:
        names = cls.fit_lifting(spec).feature_names(STATE_NAMES[: cls.state_dim_for(spec)])
        K = sums.solve([*names, *COMMAND_NAMES], names, spec.ridge)
        return cls.from_regression(spec, dt, K, len(names), scale=sums.rms(names), score=score)

    @classmethod
    def from_regression(
        cls,
        spec: ModelSpec,
        dt: float,
        K: FloatArray,
        p: int,
        scale: FloatArray | None = None,
        score: Score | None = None,
    ) -> LiftedLinearModel:
        """Split K = [A B], clip A when asked (:func:`clip_state_matrix`), build the model."""
        A_raw, B = K[:, :p], K[:, p:]
        A, clip = clip_state_matrix(spec, A_raw, scale=scale, score=score,
                                    candidate=lambda Ac: cls(spec, dt, Ac, B))
        return cls(spec, dt, A, B, A_raw, clip)

    # ------------------------------------------------------------ prediction

    @property
    def names(self) -> list[str]:
        return self.lifting.feature_names(STATE_NAMES[: self.state_dim])

    def lift(self, x: FloatArray) -> FloatArray:
        return self.lifting.transform(x)

    def rollout(self, x0: FloatArray, U: FloatArray) -> FloatArray:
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

    def condensed(self, x0: FloatArray, horizon: int) -> tuple[FloatArray, FloatArray]:
        """phi_k = A^k phi_0 + sum_{j<k} A^{k-1-j} B u_j, so with E the projection on the first
        6 lifted entries x_k = E A^k phi_0 + sum_j E A^{k-1-j} B u_j: X = c + G U exactly,
        whatever the linearisation point."""
        H = int(horizon)
        phi0 = self.lift(np.asarray(x0, dtype=np.float64)[None])[0]
        # E A^k and the block-Toeplitz G depend only on (A, B, H): cached on the model
        T, G = self.affine_chain("physical", lambda: np.eye(self.A.shape[0])[:N_PHYSICAL], H)
        c = T[1:] @ phi0  # (H, 6)
        return c, G

    def linearize(self, x0: FloatArray, U: FloatArray) -> tuple[FloatArray, FloatArray]:
        c, G = self.condensed(x0, U.shape[0])
        return c + G @ np.asarray(U, dtype=np.float64).reshape(-1), G

    def casadi_initial(self, x0: FloatArray) -> FloatArray:
        """S = phi: the paper's lifted states as decision variables."""
        phi0: FloatArray = self.lift(np.asarray(x0, dtype=np.float64)[None])[0]
        return phi0

    def casadi_step(self, s: Any, u: Any) -> Any:
        import casadi as ca  # optional: only the NLP path needs it

        return ca.mtimes(ca.DM(self.A), s) + ca.mtimes(ca.DM(self.B), u)

    # ------------------------------------------------------------ (de)serialisation

    def params(self) -> dict[str, FloatArray]:
        return {"A": self.A, "B": self.B, "A_raw": self.A_raw}

    @classmethod
    def from_params(
        cls, spec: ModelSpec, dt: float, params: dict[str, FloatArray], extra: dict[str, Any]
    ) -> DynamicsModel:
        return cls(spec, dt, params["A"], params["B"], params.get("A_raw"), extra.get("clipping"))

    def info(self) -> dict[str, Any]:
        return self._matrix_info(self.names)


class KoopmanModel(LiftedLinearModel):
    kind = "koopman"

    @classmethod
    def fit_lifting(cls, spec: ModelSpec) -> Lifting:
        """The dictionary of section V-C on the whole state."""
        return paper_lifting(spec.poly_degree, spec.cross, spec.trig)

    @classmethod
    def label(cls, spec: ModelSpec) -> str:
        return f"Koopman-{phase_tag(cls.uses_phase_for(spec))} ({dictionary_label(spec)})"


class LinearModel(LiftedLinearModel):
    kind = "linear"

    @classmethod
    def label(cls, spec: ModelSpec) -> str:
        return f"Linear-{phase_tag(cls.uses_phase_for(spec))}"


class ComponentLinearModel(LiftedLinearModel):
    kind = "component_linear"
    supports_phase = False

    @classmethod
    def lift_dim_for(cls, spec: ModelSpec) -> int | None:
        """None: Table I counts no lifted dimension for it (the fitted model reports 9)."""
        return None

    @classmethod
    def label(cls, spec: ModelSpec) -> str:
        return "Component-Wise Linear"

    @classmethod
    def from_statistics(cls, spec: ModelSpec, dt: float, sums: NamedSums,
                        score: Score | None) -> DynamicsModel:
        """Block-structured least squares, one named regression per axis block."""

        def solve(features: list[str], targets: list[str]) -> FloatArray:
            return sums.solve(features, targets, spec.ridge)

        return solve_component_linear(solve, spec, dt)


def accumulate_lifted(
    lifting: Lifting, n: int, chunks: Iterable[tuple[FloatArray, FloatArray]],
    acc: GramAccumulator | None = None,
) -> GramAccumulator:
    """Sums for EDMD over window chunks: features [phi(x_k); u_k], targets phi(x_{k+1}).

    Each chunk is lifted straight into one feature-major buffer [phi(x_k); u_k] for all k of
    its windows (u = 0 at the last step, which has no command), reused while the chunk size
    stays the same, and :meth:`GramAccumulator.update_windows` forms both sums from it in place.
    """
    p = lifting.dim(n)
    acc = acc or GramAccumulator(p + 3, p)
    buf: FloatArray | None = None
    for x, u in chunks:
        w, L = x.shape[:2]
        if w == 0:
            continue
        if buf is None or buf.shape[1] != w * L:
            buf = np.empty((p + 3, w * L))
        # feature-major: (n, w, L) states -> (p, w * L) features, contiguous per feature
        xt = np.ascontiguousarray(np.moveaxis(x[:, :, :n], 2, 0)).reshape(n, w * L)
        lifting.transform_t(xt, out=buf[:p])
        cmd = buf[p:].reshape(3, w, L)
        cmd[:, :, :-1] = np.moveaxis(u, 2, 0)
        cmd[:, :, -1] = 0.0
        acc.update_windows(buf, L)
    return acc


def solve_component_linear(
    solve: Callable[[list[str], list[str]], FloatArray], spec: ModelSpec, dt: float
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
    return ComponentLinearModel.from_regression(spec, dt, np.hstack([A, B]), 6)
