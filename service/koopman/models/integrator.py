"""The Integrator baseline (paper section V-D): no data needed.

    [px, py]_{t+1} = [px, py]_t + dt R(yaw_t) [vx, vy]_t,  yaw_{t+1} = yaw_t + dt wz_t,
    [vx, vy, wz]_{t+1} = u_t.

The paper writes the position update without R(yaw); body-frame velocities must be rotated
into the (window) frame for the "ideal first-order model" to be ideal, so they are here.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from service.koopman.frames import rotate
from service.koopman.models.base import DynamicsModel, register
from service.koopman.spec import ModelSpec


@register
class IntegratorModel(DynamicsModel):
    kind = "integrator"

    @property
    def uses_phase(self) -> bool:
        return False

    def rollout(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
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

    def params(self) -> dict[str, np.ndarray]:
        return {}

    @classmethod
    def from_params(
        cls, spec: ModelSpec, dt: float, params: dict[str, np.ndarray], extra: dict[str, Any]
    ) -> DynamicsModel:
        return cls(spec, dt)
