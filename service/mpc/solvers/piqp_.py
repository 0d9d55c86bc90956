"""PIQP backend (proximal interior point, dense solver; https://predict-epfl.github.io/piqp)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import piqp

from service.arrays import FloatArray
from service.mpc.qp import QP, Solution

_INF = 1e30


def solve(qp: QP, warm: FloatArray | None, time_limit: float | None,
          *, workspace: dict[str, Any] | None = None) -> Solution:
    t0 = time.perf_counter()
    try:
        s = piqp.DenseSolver()
        s.settings.verbose = False
        s.settings.eps_abs = 1e-7
        s.settings.eps_rel = 1e-7
        # PIQP has no wall-clock limit; its iteration cap bounds the time instead
        s.settings.max_iter = 200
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
            "max_iter" if status == piqp.PIQP_MAX_ITER_REACHED else "error")
    return Solution(False, name, solve_time=time.perf_counter() - t0, solver="piqp")
