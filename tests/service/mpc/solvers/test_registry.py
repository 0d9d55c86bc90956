import re
import tomllib
from itertools import combinations
from pathlib import Path
from typing import Any

import numpy as np
import osqp
import pytest

from service.errors import InvalidInput
from service.mpc.problem import DEFAULT_SOLVER
from service.mpc.qp import QP
from service.mpc.solvers import SOLVERS, available, get_solver, installed

#: every backend the package advertises (docs/mpc.md, the ``mpc`` and ``dev`` extras)
ADVERTISED = ["clarabel", "daqp", "osqp", "piqp"]


def test_the_default_solver_is_a_core_dependency() -> None:
    """A plain ``pip install koopnav`` (no extras) must answer /v1/mpc and sessions that name no
    solver: the default backend's distribution (each backend is named after its PyPI package)
    is in ``project.dependencies``, not only in an extra, and it runs here."""
    pyproject = tomllib.loads((Path(__file__).parents[4] / "pyproject.toml").read_text())
    core = {re.split(r"[<>=!~\[; ]", d, maxsplit=1)[0].lower()
            for d in pyproject["project"]["dependencies"]}
    assert DEFAULT_SOLVER in ADVERTISED and DEFAULT_SOLVER in core
    assert DEFAULT_SOLVER in available() and installed()[: len(available())] == available()


def _qp() -> QP:
    rng = np.random.default_rng(3)
    M = rng.normal(size=(6, 6))
    A = rng.normal(size=(4, 6))
    return QP(M @ M.T + np.eye(6), rng.normal(size=6) * 5, A, -np.ones(4), np.full(4, np.inf),
              -np.ones(6), np.ones(6))


def _known_qp() -> tuple[QP, np.ndarray]:
    """A QP built from its own KKT conditions, so its unique optimum x* is known exactly.

    P > 0; rows 0, 1 active at their lower bound (multipliers 2.0, 0.5), rows 2, 3 inactive,
    row 4 an equality (multiplier -0.7), variable 5 at its upper bound (multiplier 1.5), the
    other variables strictly inside their box: q = -P x* + A_act^T lambda - mu e_5.
    """
    rng = np.random.default_rng(11)
    n = 6
    M = rng.normal(size=(n, n))
    P = M @ M.T + np.eye(n)
    A = rng.normal(size=(5, n))
    x_star = rng.uniform(-0.5, 0.5, n)
    x_star[5] = 1.0
    ax = A @ x_star
    lo, hi = ax.copy(), np.full(5, np.inf)
    lo[2:4] -= 1.0  # slack by 1
    hi[4] = ax[4]  # equality
    lam = np.array([2.0, 0.5, 0.0, 0.0, -0.7])
    mu = np.zeros(n)
    mu[5] = 1.5
    q = -P @ x_star + A.T @ lam - mu
    return QP(P, q, A, lo, hi, -np.ones(n), np.ones(n)), x_star


def test_osqp_is_always_there_and_unknown_names_are_refused() -> None:
    assert "osqp" in available()
    with pytest.raises(InvalidInput) as e:
        get_solver("nope")
    assert e.value.field == "solver" and "osqp" in e.value.message


def test_every_advertised_backend_is_installed_and_registered() -> None:
    # A backend module that fails to import is skipped silently at run time; here it fails.
    assert available() == ADVERTISED


@pytest.mark.parametrize("name", sorted(SOLVERS))
def test_every_backend_finds_the_known_optimum_and_detects_infeasibility(name: str) -> None:
    qp, x_star = _known_qp()
    sol = SOLVERS[name](qp, None, None)
    assert sol.found and sol.status == "optimal" and sol.x is not None
    assert qp.primal_residual(sol.x) < 1e-6
    np.testing.assert_allclose(sol.x, x_star, atol=1e-5)
    assert sol.objective == pytest.approx(qp.objective(x_star), abs=1e-6)
    bad = QP(np.eye(2), np.zeros(2), np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([1.0, 1.0]),
             np.full(2, np.inf))
    out = SOLVERS[name](bad, None, None)
    assert not out.found and out.status == "infeasible"


@pytest.mark.parametrize(("a", "b"), list(combinations(sorted(SOLVERS), 2)))
def test_backends_agree_with_each_other(a: str, b: str) -> None:
    qp = _qp()
    sa, sb = SOLVERS[a](qp, None, None), SOLVERS[b](qp, None, None)
    assert sa.found and sb.found and sa.x is not None and sb.x is not None
    assert qp.primal_residual(sa.x) < 1e-6 and qp.primal_residual(sb.x) < 1e-6
    np.testing.assert_allclose(sa.x, sb.x, atol=1e-4)


def test_osqp_reuses_its_workspace(monkeypatch: pytest.MonkeyPatch) -> None:
    setups: list[int] = []

    class CountingOSQP(osqp.OSQP):  # the class the OSQP backend instantiates
        def setup(self, *args: Any, **kwargs: Any) -> Any:
            setups.append(1)
            return super().setup(*args, **kwargs)

    monkeypatch.setattr(osqp, "OSQP", CountingOSQP)
    qp = _qp()
    ws: dict[str, Any] = {}
    a = SOLVERS["osqp"](qp, None, None, workspace=ws)
    assert "osqp" in ws and len(setups) == 1
    solver = ws["osqp"][1]
    b = SOLVERS["osqp"](qp, a.x, None, workspace=ws)
    assert a.x is not None and b.x is not None
    np.testing.assert_allclose(a.x, b.x, atol=1e-6)
    # the same solver object, updated in place: set up once for both solves
    assert ws["osqp"][1] is solver and len(setups) == 1
    # ... and the update takes: a new q (same sparsity) gives the new problem's answer
    moved = QP(qp.P, -qp.q, qp.A, qp.l, qp.u, qp.lb, qp.ub)
    c = SOLVERS["osqp"](moved, None, None, workspace=ws)
    fresh = SOLVERS["osqp"](moved, None, None)
    assert ws["osqp"][1] is solver and len(setups) == 2  # only the fresh solve set up again
    assert c.x is not None and fresh.x is not None
    np.testing.assert_allclose(c.x, fresh.x, atol=1e-6)
    assert np.max(np.abs(c.x - a.x)) > 1e-2  # it is a different problem


def test_a_missing_backend_is_named_with_its_install_command(
        monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib.util

    from service.mpc import solvers

    # a registry in which the osqp backend's package does not import
    reg = solvers._Registry({"osqp": "no_such_backend_module", "daqp": "daqp_"})
    monkeypatch.setattr(solvers, "SOLVERS", reg)
    with pytest.raises(InvalidInput) as e:
        solvers.get_solver("osqp")
    assert e.value.field == "solver"
    assert "not installed" in e.value.message and "koopnav[mpc]" in e.value.message
    assert "daqp" in e.value.message  # what is available instead
    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "casadi" else real_find_spec(name, *a))
    with pytest.raises(InvalidInput) as e:
        solvers.check_ipopt()
    assert e.value.field == "solver" and "needs casadi" in e.value.message
    assert "koopnav[mpc]" in e.value.message
