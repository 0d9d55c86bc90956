"""Clarabel backend (interior point for conic programs; https://clarabel.org).

l <= A x <= u becomes two nonnegative-cone blocks (u - A x >= 0 and A x - l >= 0) plus a zero
cone for equality rows; infinite sides are dropped.
"""

from __future__ import annotations

import time
from typing import Any

import clarabel
import numpy as np
import scipy.sparse as sp

from service.arrays import FloatArray
from service.mpc.qp import QP, Solution


def solve(qp: QP, warm: FloatArray | None, time_limit: float | None,
          *, workspace: dict[str, Any] | None = None) -> Solution:
    t0 = time.perf_counter()
    A, lo, hi = qp.stacked()
    eq = lo == hi
    up = ~eq & np.isfinite(hi)
    dn = ~eq & np.isfinite(lo)
    G = np.vstack([A[eq], A[up], -A[dn]])
    h = np.concatenate([hi[eq], hi[up], -lo[dn]])
    cones = []
    if np.any(eq):
        cones.append(clarabel.ZeroConeT(int(eq.sum())))
    if np.any(up) or np.any(dn):
        cones.append(clarabel.NonnegativeConeT(int(up.sum() + dn.sum())))
    try:
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        if time_limit is not None:
            settings.time_limit = max(float(time_limit), 1e-4)
        solver = clarabel.DefaultSolver(
            sp.csc_matrix(np.triu(qp.P)), qp.q, sp.csc_matrix(G), h, cones, settings
        )
        res = solver.solve()
    except Exception:  # a Clarabel error must never leave this backend
        return Solution(False, "error", solve_time=time.perf_counter() - t0, solver="clarabel")
    s = str(res.status)
    if s in ("Solved", "AlmostSolved"):
        x = np.asarray(res.x, dtype=np.float64)
        return Solution(True, "optimal", x=x, objective=qp.objective(x),
                        iterations=int(res.iterations), solve_time=time.perf_counter() - t0,
                        solver="clarabel")
    name = ("infeasible" if "PrimalInfeasible" in s else
            "max_iter" if "MaxIterations" in s else
            "time_limit" if "MaxTime" in s else "error")
    return Solution(False, name, solve_time=time.perf_counter() - t0, solver="clarabel")
