"""The QP value objects every backend in :mod:`service.mpc.solvers` takes and returns.

    minimise    1/2 x^T P x + q^T x
    subject to  l <= A x <= u          (rows with l = u are equalities; +-inf: one-sided)
                lb <= x <= ub          (variable box, handled natively where the backend can)

After qpsolvers' ``Problem`` / ``Solution``: shapes are checked once here so that backends can
trust them, and a malformed problem raises :class:`ProblemError` (a koopnav
:class:`~service.errors.SolverError`: it is a bug of the caller, never of the request).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from service.arrays import FloatArray
from service.errors import SolverError


class ProblemError(SolverError):
    """A QP whose arrays do not fit together (a programming error, never bad user input)."""

    code = "qp_problem_error"


@dataclass(frozen=True)
class QP:
    """A dense convex QP (the condensed MPC problems are small and dense)."""

    P: FloatArray  # (n, n) symmetric positive semidefinite
    q: FloatArray  # (n,)
    A: FloatArray  # (m, n), m may be 0
    l: FloatArray  # (m,)  # noqa: E741 - the standard name of the lower bound
    u: FloatArray  # (m,)
    lb: FloatArray | None = None  # (n,)
    ub: FloatArray | None = None  # (n,)

    def __post_init__(self) -> None:
        n = self.q.shape[0]
        if self.q.ndim != 1 or self.P.shape != (n, n):
            raise ProblemError(f"P must be ({n}, {n}) for q of length {n}, got {self.P.shape}")
        m = self.A.shape[0] if self.A.ndim == 2 else -1
        if m < 0 or self.A.shape[1] != n or self.l.shape != (m,) or self.u.shape != (m,):
            raise ProblemError(
                f"A {self.A.shape}, l {self.l.shape}, u {self.u.shape} do not fit n = {n}"
            )
        for name in ("lb", "ub"):
            b = getattr(self, name)
            if b is not None and b.shape != (n,):
                raise ProblemError(f"{name} must be ({n},), got {b.shape}")
        if (self.l > self.u).any():
            raise ProblemError("l > u in some row")

    @property
    def n(self) -> int:
        return int(self.q.shape[0])

    @property
    def m(self) -> int:
        return int(self.A.shape[0])

    def objective(self, x: FloatArray) -> float:
        return float(0.5 * x @ self.P @ x + self.q @ x)

    def primal_residual(self, x: FloatArray) -> float:
        """Largest violation of any constraint (0 when x is feasible)."""
        r = 0.0
        if self.m:
            ax = self.A @ x
            r = max(r, float(np.max(np.maximum(self.l - ax, 0.0))),
                    float(np.max(np.maximum(ax - self.u, 0.0))))
        if self.lb is not None:
            r = max(r, float(np.max(np.maximum(self.lb - x, 0.0))))
        if self.ub is not None:
            r = max(r, float(np.max(np.maximum(x - self.ub, 0.0))))
        return r

    def stacked(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(A, l, u) with the variable box appended as identity rows (for OSQP-style APIs)."""
        if self.lb is None and self.ub is None:
            return self.A, self.l, self.u
        lb = self.lb if self.lb is not None else np.full(self.n, -np.inf)
        ub = self.ub if self.ub is not None else np.full(self.n, np.inf)
        return (np.vstack([np.eye(self.n), self.A]), np.concatenate([lb, self.l]),
                np.concatenate([ub, self.u]))


#: multiply-adds per second assumed for a dense QP factorisation (one core, conservative)
FLOPS_PER_S = 1e9


def dense_solve_seconds(n: int, m: int) -> float:
    """Seconds one dense factorisation of an n-variable, m-row QP takes at :data:`FLOPS_PER_S`
    (n^3 / 3 for the Hessian plus m n^2 for the rows): what every backend pays at least once,
    and what no time limit inside a backend can interrupt."""
    return (n**3 / 3.0 + m * float(n) ** 2) / FLOPS_PER_S


@dataclass
class Solution:
    """What a backend found. ``found`` is True only for an optimal (or solved-inaccurate but
    primal-feasible) point; ``status`` is one of "optimal", "infeasible", "max_iter",
    "time_limit", "error"."""

    found: bool
    status: str
    x: FloatArray | None = None
    y: FloatArray | None = None  # duals of the rows of A (backend sign convention)
    objective: float = float("nan")
    iterations: int = 0
    solve_time: float = 0.0  # seconds, as measured around the backend call
    solver: str = ""


def refine_active_set(qp: QP, x: FloatArray, y: FloatArray | None, tol: float = 1e-6
                      ) -> FloatArray:
    """Exact solution on the active set guessed from a first-order solution (like OSQP's
    polishing, which OSQP skips when no constraint is active).

    Solves the equality-constrained KKT system [P A_a^T; A_a 0] [x; nu] = [-q; b_a] with the
    rows (and variable bounds) that ``x`` meets within ``tol`` (or whose dual is non-zero),
    and keeps the result only if it is feasible and does not increase the objective.
    """
    A, lo, hi = qp.stacked()
    ax = A @ x if A.shape[0] else np.zeros(0)
    scale = 1.0 + np.abs(ax)
    at_lo = np.abs(ax - lo) <= tol * scale
    at_hi = np.abs(ax - hi) <= tol * scale
    act = at_lo | at_hi
    n, k = qp.n, int(act.sum())
    if k > n:
        return x
    K = np.zeros((n + k, n + k))
    K[:n, :n] = qp.P
    K[:n, n:] = A[act].T
    K[n:, :n] = A[act]
    rhs = np.concatenate([-qp.q, np.where(at_lo, lo, hi)[act]])
    try:
        sol = np.linalg.solve(K, rhs)
    except np.linalg.LinAlgError:
        return x
    xr = sol[:n]
    if not np.isfinite(xr).all() or qp.primal_residual(xr) > 10 * tol:
        return x
    if qp.objective(xr) > qp.objective(x) + 1e-9 * (1.0 + abs(qp.objective(x))):
        return x
    return xr
