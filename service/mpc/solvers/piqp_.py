"""PIQP backend (proximal interior point, dense solver; https://predict-epfl.github.io/piqp).

Time limit: PIQP has no wall-clock setting, so the budget is honoured through its iteration
cap: each iteration factors a dense n x n system built from m rows, about n^3 / 3 + m n^2
multiply-adds, and the cap allows as many iterations as fit the remaining time at
``service.mpc.qp.FLOPS_PER_S`` (a conservative single-core rate). When not even
``MIN_ITERATIONS`` fit, the solve is not started at all (status ``time_limit``).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import piqp

from service.arrays import FloatArray
from service.mpc.qp import QP, Solution, dense_solve_seconds

_INF = 1e30
MAX_ITERATIONS = 200
MIN_ITERATIONS = 5


def iteration_cap(n: int, m: int, time_limit: float | None) -> int:
    """Iterations that fit ``time_limit`` for n variables and m rows (see the module doc)."""
    if time_limit is None:
        return MAX_ITERATIONS
    per_iteration = dense_solve_seconds(n, m) + 1e-9
    return int(min(MAX_ITERATIONS, max(0.0, time_limit) / per_iteration))


def solve(qp: QP, warm: FloatArray | None, time_limit: float | None,
          *, workspace: dict[str, Any] | None = None) -> Solution:
    t0 = time.perf_counter()
    cap = iteration_cap(qp.n, qp.m, time_limit)
    if cap < MIN_ITERATIONS:
        return Solution(False, "time_limit", solve_time=time.perf_counter() - t0, solver="piqp")
    try:
        s = piqp.DenseSolver()
        s.settings.verbose = False
        s.settings.eps_abs = 1e-7
        s.settings.eps_rel = 1e-7
        s.settings.max_iter = cap
        eq = qp.l == qp.u
        ineq = ~eq
        G = np.asfortranarray(qp.A[ineq]) if np.any(ineq) else None
        Aeq = np.asfortranarray(qp.A[eq]) if np.any(eq) else None
        s.setup(
            np.asfortranarray(qp.P), qp.q,
            Aeq, qp.l[eq] if Aeq is not None else None,
            G,
            np.clip(qp.l[ineq], -_INF, _INF) if G is not None else None,
            np.clip(qp.u[ineq], -_INF, _INF) if G is not None else None,
            qp.lb, qp.ub,
        )
        status = s.solve()
    except Exception:  # a PIQP error must never leave this backend
        return Solution(False, "error", solve_time=time.perf_counter() - t0, solver="piqp")
    if status == piqp.PIQP_SOLVED:
        x = np.asarray(s.result.x, dtype=np.float64)
        return Solution(True, "optimal", x=x, objective=qp.objective(x),
                        iterations=int(s.result.info.iter),
                        solve_time=time.perf_counter() - t0, solver="piqp")
    name = ("infeasible" if status in (piqp.PIQP_PRIMAL_INFEASIBLE,) else
            ("time_limit" if cap < MAX_ITERATIONS else "max_iter")
            if status == piqp.PIQP_MAX_ITER_REACHED else "error")
    return Solution(False, name, solve_time=time.perf_counter() - t0, solver="piqp")
