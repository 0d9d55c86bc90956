"""SE(2)-structured Koopman model: heading-independent lifting, exact planar kinematics.

Beyond the paper (see docs/models.md). The paper's dictionary has no cos(yaw) * v
terms, so no linear map in its lifted space can rotate body-frame velocity into the window
frame. Here only the heading-independent part of the state is lifted,

    h_t = [vx, vy, wz(, sin 2 pi c, cos 2 pi c)],   z_t = phi(h_t),

and evolved linearly, z_{t+1} = A z_t + B u_t. The step's displacement in the body frame of its
start is read out linearly, d_t = [dx, dy, dyaw] = C z_t + D u_t, and the pose is composed
exactly:

    p_{t+1} = p_t + R(yaw_t) [dx, dy],   yaw_{t+1} = yaw_t + dyaw.

Everything except R(yaw) is linear and fitted in closed form from one set of EDMD sums, and the
model is equivariant to where the robot stands and which way it faces.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from service.koopman.clipping import eig_pairs, spectral_clip
from service.koopman.edmd import GramAccumulator
from service.koopman.frames import rotate
from service.koopman.models.base import DynamicsModel, register
from service.koopman.observables import Lifting, paper_lifting
from service.koopman.spec import ModelSpec

HEADING_FREE_NAMES: tuple[str, ...] = ("vx", "vy", "wz", "sin_phase", "cos_phase")
DISPLACEMENT_NAMES: tuple[str, ...] = ("dx", "dy", "dyaw")


def se2_lifting(spec: ModelSpec) -> Lifting:
    return paper_lifting(spec.poly_degree, spec.cross, spec.trig)


def body_displacement(x: np.ndarray) -> np.ndarray:
    """d_t = [R(-yaw_t) (p_{t+1} - p_t), yaw_{t+1} - yaw_t] for states x (..., L, >=3)."""
    dp = x[..., 1:, :2] - x[..., :-1, :2]
    yaw = x[..., :-1, 2]
    dx, dy = rotate(dp[..., 0], dp[..., 1], -yaw)
    return np.stack([dx, dy, x[..., 1:, 2] - x[..., :-1, 2]], axis=-1)


@register
class SE2KoopmanModel(DynamicsModel):
    kind = "se2_koopman"

    def __init__(
        self,
        spec: ModelSpec,
        dt: float,
        A: np.ndarray,
        B: np.ndarray,
        C: np.ndarray,
        D: np.ndarray,
        A_raw: np.ndarray | None = None,
        clip: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(spec, dt)
        self.lifting = se2_lifting(spec)
        self.A, self.B, self.C, self.D = (np.asarray(m, dtype=np.float64) for m in (A, B, C, D))
        self.A_raw = self.A if A_raw is None else np.asarray(A_raw, dtype=np.float64)
        self.clip = clip

    @property
    def h_dim(self) -> int:
        return 5 if self.uses_phase else 3

    @property
    def lift_dim(self) -> int | None:
        return self.A.shape[0] + 3

    def lift(self, x: np.ndarray) -> np.ndarray:
        return self.lifting.transform(x[:, 3 : 3 + self.h_dim])

    def rollout(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        x0, U = self._check_inputs(x0, U)
        z = self.lift(x0)
        pose = x0[:, :3].copy()
        out = np.empty((x0.shape[0], U.shape[1] + 1, self.state_dim))
        out[:, 0] = x0
        At, Bt, Ct, Dt = self.A.T, self.B.T, self.C.T, self.D.T
        h = self.h_dim
        for k in range(U.shape[1]):
            u = U[:, k]
            d = z @ Ct + u @ Dt
            ddx, ddy = rotate(d[:, 0], d[:, 1], pose[:, 2])
            pose[:, 0] += ddx
            pose[:, 1] += ddy
            pose[:, 2] += d[:, 2]
            z = z @ At + u @ Bt
            out[:, k + 1, :3] = pose
            out[:, k + 1, 3:] = z[:, :h]
        return out

    def params(self) -> dict[str, np.ndarray]:
        return {"A": self.A, "B": self.B, "C": self.C, "D": self.D, "A_raw": self.A_raw}

    def extra(self) -> dict[str, Any]:
        return {"clipping": self.clip}

    @classmethod
    def from_params(
        cls, spec: ModelSpec, dt: float, params: dict[str, np.ndarray], extra: dict[str, Any]
    ) -> DynamicsModel:
        return cls(spec, dt, params["A"], params["B"], params["C"], params["D"],
                   params.get("A_raw"), extra.get("clipping"))

    def info(self) -> dict[str, Any]:
        return {
            "state_dim": self.state_dim,
            "lift_dim": self.lift_dim,
            "feature_names": self.lifting.feature_names(HEADING_FREE_NAMES[: self.h_dim]),
            "A": self.A.tolist(),
            "B": self.B.tolist(),
            "C": self.C.tolist(),
            "D": self.D.tolist(),
            "eigenvalues": {"before": eig_pairs(self.A_raw), "after": eig_pairs(self.A)},
            "clipping": self.clip,
        }


def accumulate_se2(
    lifting: Lifting, h_dim: int, chunks: Any, acc: GramAccumulator | None = None
) -> GramAccumulator:
    """Sums over transitions: features [z_k; u_k], targets [z_{k+1}; d_k]."""
    q = lifting.dim(h_dim)
    acc = acc or GramAccumulator(q + 3, q + 3)
    for x, u in chunks:
        w, L = x.shape[:2]
        ht = np.ascontiguousarray(np.moveaxis(x[:, :, 3 : 3 + h_dim], 2, 0)).reshape(h_dim, -1)
        z = lifting.transform_t(ht).reshape(q, w, L)
        psi = np.empty((q + 3, w, L - 1))
        psi[:q] = z[:, :, :-1]
        psi[q:] = np.moveaxis(u, 2, 0)
        target = np.empty((q + 3, w, L - 1))
        target[:q] = z[:, :, 1:]
        target[q:] = np.moveaxis(body_displacement(x), 2, 0)
        acc.update_t(psi.reshape(q + 3, -1), target.reshape(q + 3, -1))
    return acc


def finish_se2(
    spec: ModelSpec,
    dt: float,
    K_z: np.ndarray,
    K_d: np.ndarray,
    scale: np.ndarray | None = None,
    score: Callable[[DynamicsModel], float] | None = None,
) -> SE2KoopmanModel:
    """Split the regressions [A B] (z rows) and [C D] (displacement rows); clip A if asked."""
    q = K_z.shape[0]
    A_raw, B = K_z[:, :q], K_z[:, q:]
    C, D = K_d[:, :q], K_d[:, q:]
    A, clip = A_raw, None
    if spec.spectral_clipping:
        rate = None if score is None else (
            lambda Ac: score(SE2KoopmanModel(spec, dt, Ac, B, C, D))
        )
        A, report = spectral_clip(A_raw, scale=scale, score=rate)
        clip = report.to_dict()
    return SE2KoopmanModel(spec, dt, A, B, C, D, A_raw, clip)
