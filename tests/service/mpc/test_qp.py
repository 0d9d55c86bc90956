import numpy as np
import pytest

from service.mpc.qp import QP, ProblemError, refine_active_set


def test_shapes_are_checked() -> None:
    with pytest.raises(ProblemError):
        QP(np.eye(2), np.zeros(3), np.zeros((0, 3)), np.zeros(0), np.zeros(0))
    with pytest.raises(ProblemError):
        QP(np.eye(2), np.zeros(2), np.ones((1, 2)), np.ones(1), np.zeros(1))


def test_refinement_recovers_the_exact_active_set_solution() -> None:
    qp = QP(np.eye(2), np.array([-2.0, 0.0]), np.zeros((0, 2)), np.zeros(0), np.zeros(0),
            np.array([-1.0, -1.0]), np.array([1.0, 1.0]))
    x = refine_active_set(qp, np.array([1.0 - 1e-7, 3e-6]), None, tol=1e-5)
    np.testing.assert_allclose(x, [1.0, 0.0], atol=1e-12)
    assert qp.primal_residual(x) <= 1e-12
