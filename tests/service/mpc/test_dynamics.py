from typing import Any

import numpy as np
import pytest

from service.mpc.dynamics import Predictor
from tests.service.mpc.models import fitted

STATE = np.array([3.0, -1.0, 0.7, 0.3, -0.05, 0.2, 0.4])


@pytest.mark.parametrize("kind", ["koopman", "linear", "component_linear", "se2_koopman",
                                  "integrator"])
def test_prediction_and_jacobian_match_the_model(kind: str) -> None:
    model = fitted(kind)
    x0 = model.local_state(STATE)
    H = 6
    pred = Predictor(model, x0, H)
    U = np.random.default_rng(0).uniform(-0.5, 0.5, size=(H, 3))
    X, J = pred.linearize(U)
    np.testing.assert_allclose(X, model.rollout(x0[None], U[None])[0, 1:, :6], atol=1e-10)
    eps = 1e-6
    for col in range(0, 3 * H, 5):
        Up = U.reshape(-1).copy()
        Up[col] += eps
        Um = U.reshape(-1).copy()
        Um[col] -= eps
        fd = (pred.rollout(Up.reshape(H, 3)) - pred.rollout(Um.reshape(H, 3))) / (2 * eps)
        np.testing.assert_allclose(J[:, :, col], fd, atol=1e-6)


def _se2_step_by_step(model: Any, x0: np.ndarray, U: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The SE(2) forward-mode recursion one step at a time (the code the vectorised
    SE2Linearizer replaced, issue 16), as the reference."""
    from service.koopman.frames import rotation_and_derivative

    H, N = U.shape[0], 3 * U.shape[0]
    z = model.lift(np.asarray(x0, dtype=np.float64)[None])[0]
    dz = np.zeros((z.shape[0], N))
    pose, dpose = np.zeros(3), np.zeros((3, N))
    X, J = np.zeros((H, 6)), np.zeros((H, 6, N))
    for k in range(H):
        cols = slice(3 * k, 3 * k + 3)
        d = model.C @ z + model.D @ U[k]
        dd = model.C @ dz
        dd[:, cols] += model.D
        R, dR = rotation_and_derivative(pose[2])
        new_dxy = dpose[:2] + R @ dd[:2] + np.outer(dR @ d[:2], dpose[2])
        pose = pose + np.r_[R @ d[:2], d[2]]
        dpose = np.vstack([new_dxy, dpose[2] + dd[2]])
        z = model.A @ z + model.B @ U[k]
        dz = model.A @ dz
        dz[:, cols] += model.B
        X[k, :3], X[k, 3:] = pose, z[:3]
        J[k, :3], J[k, 3:] = dpose, dz[:3]
    return X, J


@pytest.mark.parametrize("H", [1, 2, 7, 20])
def test_se2_vectorised_linearisation_matches_the_step_by_step_recursion(H: int) -> None:
    model = fitted("se2_koopman")
    x0 = model.local_state(STATE)
    U = np.random.default_rng(H).uniform(-0.8, 0.8, size=(H, 3))
    X_ref, J_ref = _se2_step_by_step(model, x0, U)
    X, J = model.linearize(x0, U)
    np.testing.assert_allclose(X, X_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(J, J_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(model.predict_local(x0, U), X_ref, rtol=0, atol=1e-12)


def test_condensed_form_is_cached_per_horizon_and_matches_the_rollout() -> None:
    model = fitted("koopman")
    x0 = model.local_state(STATE)
    cond = model.condensed(x0, 4)
    assert cond is not None
    c4, G4 = cond
    again = model.condensed(model.local_state(STATE * 0.5), 4)
    assert again is not None and again[1] is G4  # G: no x0 in it
    five = model.condensed(x0, 5)
    assert five is not None and five[1].shape == (5, 6, 15)
    assert not G4.flags.writeable
    U = np.random.default_rng(1).uniform(-0.5, 0.5, size=(4, 3))
    np.testing.assert_allclose(c4 + G4 @ U.reshape(-1),
                               model.rollout(x0[None], U[None])[0, 1:, :6], atol=1e-10)
