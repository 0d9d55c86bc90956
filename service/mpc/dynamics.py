"""Prediction maps U -> X for the MPC, exact or linearised (paper section IV-B).

Everything here lives in the robot-local frame of the current state (origin at the robot,
heading 0), the frame the models are fitted in (section V-B; ``fitting.predict_world``). For
commands U = [u_0; ...; u_{H-1}] (flattened to 3H, index 3 k + i) a predictor returns the
predicted states X = [x_1 .. x_H], x_k = [px, py, yaw, vx, vy, wz] (local), and the Jacobian
J = dX/dU (H, 6, 3H). The model supplies the map (see ``DynamicsModel``):

* kinds whose prediction is affine in U (the lifted-linear kinds: koopman, linear,
  component_linear) give the condensed form X = c + G U (``model.condensed``), computed once per
  MPC solve and exact whatever the linearisation point;
* other kinds give X(U_bar) and J(U_bar) (``model.linearize``): se2_koopman and integrator
  differentiate their planar composition in forward mode (exact), any other kind falls back to
  forward finite differences through its rollout.
"""

from __future__ import annotations

import numpy as np

from service.arrays import FloatArray
from service.koopman.models.base import DynamicsModel


class Predictor:
    """X(U) and dX/dU for one model, initial local state and horizon."""

    def __init__(self, model: DynamicsModel, x0: FloatArray, horizon: int) -> None:
        self.model = model
        self.x0 = np.asarray(x0, dtype=np.float64)
        self.H = int(horizon)
        cond = model.condensed(self.x0, self.H)
        #: True when X is exactly affine in U (one QP suffices without obstacles)
        self.affine = cond is not None
        self.c: FloatArray | None = None if cond is None else cond[0]
        self.G: FloatArray | None = None if cond is None else cond[1]
        # nonlinear kinds: whatever depends only on (x0, H) is computed once per solve
        self._lin = None if cond is not None else model.local_linearizer(self.x0, self.H)

    def rollout(self, U: FloatArray) -> FloatArray:
        """True prediction (H, 6) local states for steps 1..H."""
        if self.c is not None and self.G is not None:
            return self.c + self.G @ np.asarray(U, dtype=np.float64).reshape(-1)
        assert self._lin is not None
        return self._lin.predict(U)

    def linearize(self, U: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(X(U) (H, 6), J = dX/dU (H, 6, 3H)) at U (H, 3)."""
        if self.G is not None:
            return self.rollout(U), self.G
        assert self._lin is not None
        return self._lin.linearize(U)

