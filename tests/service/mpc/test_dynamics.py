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
