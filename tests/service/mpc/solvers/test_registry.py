import numpy as np
import pytest

from service.errors import InvalidInput
from service.mpc.qp import QP
from service.mpc.solvers import SOLVERS, available, get_solver


def _qp() -> QP:
    rng = np.random.default_rng(3)
    M = rng.normal(size=(6, 6))
    A = rng.normal(size=(4, 6))
    return QP(M @ M.T + np.eye(6), rng.normal(size=6) * 5, A, -np.ones(4), np.full(4, np.inf),
              -np.ones(6), np.ones(6))


def test_osqp_is_always_there_and_unknown_names_are_refused() -> None:
    assert "osqp" in available()
    with pytest.raises(InvalidInput) as e:
        get_solver("nope")
    assert e.value.field == "solver" and "osqp" in e.value.message


@pytest.mark.parametrize("name", sorted(SOLVERS))
def test_every_backend_agrees_and_detects_infeasibility(name: str) -> None:
    qp = _qp()
    ref = SOLVERS["osqp"](qp, None, None)
    sol = SOLVERS[name](qp, None, None)
    assert sol.found and sol.status == "optimal"
    assert qp.primal_residual(sol.x) < 1e-6
    np.testing.assert_allclose(sol.x, ref.x, atol=1e-4)
    bad = QP(np.eye(2), np.zeros(2), np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([1.0, 1.0]),
             np.full(2, np.inf))
    out = SOLVERS[name](bad, None, None)
    assert not out.found and out.status == "infeasible"


def test_osqp_reuses_its_workspace() -> None:
    qp = _qp()
    ws: dict = {}
    a = SOLVERS["osqp"](qp, None, None, workspace=ws)
    b = SOLVERS["osqp"](qp, a.x, None, workspace=ws)
    assert "osqp" in ws
    np.testing.assert_allclose(a.x, b.x, atol=1e-6)
