import numpy as np
import pytest

from service.mpc.nlp import Shooting
from tests.service.mpc.models import fitted


@pytest.mark.parametrize("kind", ["koopman", "se2_koopman", "integrator", "mlp"])
def test_casadi_dynamics_match_the_numpy_model(kind: str) -> None:
    model = fitted(kind)
    x0 = model.local_state(np.array([0, 0, 0, 0.2, -0.1, 0.3, 0.6]))
    U = np.random.default_rng(4).uniform(-0.5, 0.5, size=(5, 3))
    S = Shooting(model, x0).rollout(U)
    np.testing.assert_allclose(S[:, :6], model.rollout(x0[None], U[None])[0, 1:, :6], atol=1e-9)
