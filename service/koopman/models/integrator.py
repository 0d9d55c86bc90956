"""The Integrator baseline (paper section V-D): no data needed.

    [px, py]_{t+1} = [px, py]_t + dt R(yaw_t) [vx, vy]_t,  yaw_{t+1} = yaw_t + dt wz_t,
    [vx, vy, wz]_{t+1} = u_t.

The paper writes the position update without R(yaw); body-frame velocities must be rotated
into the (window) frame for the "ideal first-order model" to be ideal, so they are here.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from service.arrays import FloatArray
from service.koopman.dataset import WindowSet
from service.koopman.frames import rotate, rotate_sx, rotation_and_derivative
from service.koopman.models.base import DynamicsModel, Progress, Score
from service.koopman.spec import ModelSpec


class IntegratorModel(DynamicsModel):
    kind = "integrator"
    supports_phase = False

    @classmethod
    def label(cls, spec: ModelSpec) -> str:
        return "Integrator"

    @classmethod
    def fit(cls, spec: ModelSpec, train: WindowSet, *, seed: int, progress: Progress,
            score: Score | None) -> DynamicsModel:
        """Nothing to fit: only the step ``dt`` of the data."""
        return cls(spec, train.dt)

    def rollout(self, x0: FloatArray, U: FloatArray) -> FloatArray:
        x0, U = self._check_inputs(x0, U)
        out = np.empty((x0.shape[0], U.shape[1] + 1, 6))
        out[:, 0] = x = x0
        for k in range(U.shape[1]):
            x = x.copy()
            dx, dy = rotate(x[:, 3], x[:, 4], x[:, 2])
            x[:, 0] += self.dt * dx
            x[:, 1] += self.dt * dy
            x[:, 2] += self.dt * x[:, 5]
            x[:, 3:6] = U[:, k]
            out[:, k + 1] = x
        return out

    def linearize(self, x0: FloatArray, U: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The recursion above differentiated in forward mode (an exact Jacobian)."""
        H, dt = U.shape[0], self.dt
        N = 3 * H
        U = np.asarray(U, dtype=np.float64).reshape(H, 3)
        pose, dpose = np.zeros(3), np.zeros((3, N))
        v, dv = np.asarray(x0, dtype=np.float64)[3:6].copy(), np.zeros((3, N))
        X, J = np.zeros((H, 6)), np.zeros((H, 6, N))
        for k in range(H):
            R, dR = rotation_and_derivative(pose[2])
            new_dxy = dpose[:2] + dt * (R @ dv[:2] + np.outer(dR @ v[:2], dpose[2]))
            pose = pose + dt * np.r_[R @ v[:2], v[2]]
            dpose = np.vstack([new_dxy, dpose[2] + dt * dv[2]])
            v = U[k].copy()
            dv = np.zeros((3, N))
            dv[:, 3 * k : 3 * k + 3] = np.eye(3)
            X[k, :3], X[k, 3:] = pose, v
            J[k, :3], J[k, 3:] = dpose, dv
        return X, J

    def predict_local(self, x0: FloatArray, U: FloatArray) -> FloatArray:
        return self.linearize(x0, U)[0]

    def casadi_step(self, s: Any, u: Any) -> Any:
        import casadi as ca  # optional: only the NLP path needs it

        xy = s[:2] + self.dt * rotate_sx(s[2], s[3:5])
        return ca.vertcat(xy, s[2] + self.dt * s[5], u)

    def params(self) -> dict[str, FloatArray]:
        return {}

    @classmethod
    def from_params(
        cls, spec: ModelSpec, dt: float, params: dict[str, FloatArray], extra: dict[str, Any]
    ) -> DynamicsModel:
        return cls(spec, dt)
