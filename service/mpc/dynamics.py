"""Prediction maps U -> X for the MPC, exact or linearised (paper section IV-B).

Everything here lives in the robot-local frame of the current state (origin at the robot,
heading 0), the frame the models are fitted in (section V-B; ``fitting.predict_world``). For
commands U = [u_0; ...; u_{H-1}] (flattened to 3H, index 3 k + i) a predictor returns the
predicted states X = [x_1 .. x_H], x_k = [px, py, yaw, vx, vy, wz] (local), and the Jacobian
J = dX/dU (H, 6, 3H):

* lifted-linear kinds (koopman, linear, component_linear): phi_k = A^k phi_0 +
  sum_{j<k} A^{k-1-j} B u_j, so with E the projection on the first n lifted entries
  x_k = E A^k phi_0 + sum_j E A^{k-1-j} B u_j is *affine* in U (the condensed form): X = c + G U
  exactly, whatever the linearisation point.
* se2_koopman and integrator: planar composition p_{k+1} = p_k + R(yaw_k) d_k is nonlinear in
  yaw, so X(U) ~ X(U_bar) + J(U_bar) (U - U_bar), J by forward-mode differentiation of the
  recursion (exact derivative, no finite differences).
* any other kind: forward finite differences through ``model.rollout`` (one batched call).
"""

from __future__ import annotations

import numpy as np

from service.errors import InvalidInput
from service.koopman.models.base import DynamicsModel
from service.koopman.models.integrator import IntegratorModel
from service.koopman.models.lifted import LiftedLinearModel
from service.koopman.models.se2 import SE2KoopmanModel


def local_initial_state(model: DynamicsModel, state: np.ndarray) -> np.ndarray:
    """The current world state (7,) in its own frame: pose 0, body velocities kept, phase as
    [sin 2 pi c, cos 2 pi c] for models that use it (as ``fitting.predict_world`` does)."""
    x0 = np.zeros(model.state_dim)
    x0[3:6] = state[3:6]
    if model.uses_phase:
        c = float(state[6])
        if not np.isfinite(c):
            raise InvalidInput("this model uses the gait phase: give state.phase",
                               field="state.phase")
        x0[6], x0[7] = np.sin(2 * np.pi * c), np.cos(2 * np.pi * c)
    return x0


def _rot(yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """R(yaw) and dR/dyaw."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]]), np.array([[-s, -c], [c, -s]])


class Predictor:
    """X(U) and dX/dU for one model, initial state and horizon."""

    #: True when X is exactly affine in U (one QP suffices without obstacles)
    affine: bool = False

    def __init__(self, model: DynamicsModel, x0: np.ndarray, horizon: int) -> None:
        self.model = model
        self.x0 = np.asarray(x0, dtype=np.float64)
        self.H = int(horizon)

    def rollout(self, U: np.ndarray) -> np.ndarray:
        """True (nonlinear) prediction (H, 6) local states for steps 1..H."""
        traj = self.model.rollout(self.x0[None], np.asarray(U, dtype=np.float64)
                                  .reshape(1, self.H, 3))
        return traj[0, 1:, :6]

    def linearize(self, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(X(U) (H, 6), J = dX/dU (H, 6, 3H)) at U (H, 3)."""
        U = np.asarray(U, dtype=np.float64).reshape(self.H, 3)
        X = self.rollout(U)
        eps = 1e-6
        pert = U.reshape(1, -1) + eps * np.eye(3 * self.H)
        Xp = self.model.rollout(np.repeat(self.x0[None], 3 * self.H, 0),
                                pert.reshape(-1, self.H, 3))[:, 1:, :6]
        J = np.moveaxis((Xp - X[None]) / eps, 0, -1)
        return X, J


class LiftedPredictor(Predictor):
    """Condensed lifted-linear dynamics: X = c + G U exactly."""

    affine = True

    def __init__(self, model: LiftedLinearModel, x0: np.ndarray, horizon: int) -> None:
        super().__init__(model, x0, horizon)
        H = self.H
        phi0 = model.lift(self.x0[None])[0]
        A, B = model.A, model.B
        # T_m = E A^m (6 x p), built by repeated right-multiplication (no matrix powers)
        T = [np.eye(A.shape[0])[:6]]
        for _ in range(H):
            T.append(T[-1] @ A)
        TB = [t @ B for t in T[:H]]  # E A^m B (6 x 3)
        self.c = np.stack([T[k] @ phi0 for k in range(1, H + 1)])  # (H, 6)
        G = np.zeros((H, 6, 3 * H))
        for k in range(1, H + 1):
            for j in range(k):
                G[k - 1, :, 3 * j : 3 * j + 3] = TB[k - 1 - j]
        self.G = G

    def rollout(self, U: np.ndarray) -> np.ndarray:
        return self.c + self.G @ np.asarray(U, dtype=np.float64).reshape(-1)

    def linearize(self, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.rollout(U), self.G


class SE2Predictor(Predictor):
    """z_{k+1} = A z_k + B u_k, d_k = C z_k + D u_k, p_{k+1} = p_k + R(yaw_k) d_k[:2]."""

    def __init__(self, model: SE2KoopmanModel, x0: np.ndarray, horizon: int) -> None:
        super().__init__(model, x0, horizon)
        self.z0 = model.lift(self.x0[None])[0]

    def linearize(self, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m: SE2KoopmanModel = self.model  # type: ignore[assignment]
        H, N = self.H, 3 * self.H
        U = np.asarray(U, dtype=np.float64).reshape(H, 3)
        z, dz = self.z0.copy(), np.zeros((self.z0.shape[0], N))
        pose, dpose = np.zeros(3), np.zeros((3, N))
        X, J = np.zeros((H, 6)), np.zeros((H, 6, N))
        for k in range(H):
            cols = slice(3 * k, 3 * k + 3)
            d = m.C @ z + m.D @ U[k]
            dd = m.C @ dz
            dd[:, cols] += m.D
            R, dR = _rot(pose[2])
            new_dxy = dpose[:2] + R @ dd[:2] + np.outer(dR @ d[:2], dpose[2])
            pose = pose + np.r_[R @ d[:2], d[2]]
            dpose = np.vstack([new_dxy, dpose[2] + dd[2]])
            z = m.A @ z + m.B @ U[k]
            dz = m.A @ dz
            dz[:, cols] += m.B
            X[k, :3], X[k, 3:] = pose, z[:3]
            J[k, :3], J[k, 3:] = dpose, dz[:3]
        return X, J

    def rollout(self, U: np.ndarray) -> np.ndarray:
        return self.linearize(U)[0]


class IntegratorPredictor(Predictor):
    """p_{k+1} = p_k + dt R(yaw_k) v_k, yaw_{k+1} = yaw_k + dt wz_k, v_{k+1} = u_k."""

    def linearize(self, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        H, N, dt = self.H, 3 * self.H, self.model.dt
        U = np.asarray(U, dtype=np.float64).reshape(H, 3)
        pose, dpose = np.zeros(3), np.zeros((3, N))
        v, dv = self.x0[3:6].copy(), np.zeros((3, N))
        X, J = np.zeros((H, 6)), np.zeros((H, 6, N))
        for k in range(H):
            R, dR = _rot(pose[2])
            new_dxy = dpose[:2] + dt * (R @ dv[:2] + np.outer(dR @ v[:2], dpose[2]))
            pose = pose + dt * np.r_[R @ v[:2], v[2]]
            dpose = np.vstack([new_dxy, dpose[2] + dt * dv[2]])
            v = U[k].copy()
            dv = np.zeros((3, N))
            dv[:, 3 * k : 3 * k + 3] = np.eye(3)
            X[k, :3], X[k, 3:] = pose, v
            J[k, :3], J[k, 3:] = dpose, dv
        return X, J

    def rollout(self, U: np.ndarray) -> np.ndarray:
        return self.linearize(U)[0]


def predictor_for(model: DynamicsModel, x0: np.ndarray, horizon: int) -> Predictor:
    """The exact-derivative predictor of ``model``'s kind (finite differences otherwise)."""
    if isinstance(model, LiftedLinearModel):
        return LiftedPredictor(model, x0, horizon)
    if isinstance(model, SE2KoopmanModel):
        return SE2Predictor(model, x0, horizon)
    if isinstance(model, IntegratorModel):
        return IntegratorPredictor(model, x0, horizon)
    return Predictor(model, x0, horizon)
