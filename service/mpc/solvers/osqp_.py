"""OSQP backend (ADMM, sparse; https://osqp.org). Supports the 0.6 and the 1.x Python APIs.

The condensed MPC matrices are dense, so they are handed to OSQP with a fixed dense sparsity
pattern (zeros stored explicitly). Between the sequential QPs of one MPC solve the pattern is
then unchanged whenever the number of rows is, and the solver object is updated in place
(``update(Px=, Ax=, q=, l=, u=)``) instead of being set up again.
"""

from __future__ import annotations

import time
from functools import lru_cache
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp

from service.arrays import FloatArray, IndexArray
from service.mpc.qp import QP, Solution, refine_active_set

_MAJOR = int(str(getattr(osqp, "__version__", "0.6")).split(".")[0])
_INF = 1e30  # OSQP's own infinity
SETTINGS: dict[str, Any] = {
    "verbose": False,
    "eps_abs": 1e-5,
    "eps_rel": 1e-5,
    "max_iter": 4000,
    # OSQP's polishing is off: it prints to stdout when it has nothing to do and skips the
    # unconstrained case; refine_active_set below does the same job on the dense problem
    ("polishing" if _MAJOR >= 1 else "polish"): False,
}


@lru_cache(maxsize=64)
def _triu_pattern(n: int) -> tuple[IndexArray, IndexArray, IndexArray, IndexArray]:
    """CSC indices/indptr of a dense upper triangle, and the (row, col) to gather its data."""
    rows: IndexArray = (np.concatenate([np.arange(j + 1) for j in range(n)]) if n
                        else np.zeros(0, np.int64))
    cols: IndexArray = (np.concatenate([np.full(j + 1, j) for j in range(n)]) if n
                        else np.zeros(0, np.int64))
    indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))])
    return rows, cols, rows.astype(np.int64), indptr.astype(np.int64)


def _P_csc(P: FloatArray) -> sp.csc_matrix:
    rows, cols, indices, indptr = _triu_pattern(P.shape[0])
    n = P.shape[0]
    return sp.csc_matrix((P[rows, cols], indices, indptr), shape=(n, n))


def _A_csc(A: FloatArray) -> sp.csc_matrix:
    m, n = A.shape
    indices = np.tile(np.arange(m, dtype=np.int64), n)
    indptr = np.arange(0, m * n + 1, max(m, 1), dtype=np.int64)[: n + 1] if m else \
        np.zeros(n + 1, dtype=np.int64)
    return sp.csc_matrix((A.ravel(order="F"), indices, indptr), shape=(m, n))


def _status(info: Any) -> tuple[bool, str]:
    s = str(info.status).lower()
    if s == "solved":
        return True, "optimal"
    if "infeasible" in s and "dual" not in s:
        return False, "infeasible"
    if "time" in s:
        return False, "time_limit"
    if "maximum iterations" in s or "max_iter" in s:
        return False, "max_iter"
    if s == "solved inaccurate":
        return True, "optimal"
    return False, "error"


def solve(qp: QP, warm: FloatArray | None, time_limit: float | None,
          *, workspace: dict[str, Any] | None = None) -> Solution:
    t0 = time.perf_counter()
    A, lo, hi = qp.stacked()
    lo = np.clip(lo, -_INF, _INF)
    hi = np.clip(hi, -_INF, _INF)
    # 1.x refuses 0 ("no limit" in 0.6); a huge limit means none in both
    limit = 1e10 if time_limit is None else max(float(time_limit), 1e-4)
    try:
        ws = workspace.get("osqp") if workspace is not None else None
        if ws is not None and ws[0] == A.shape and _MAJOR >= 1:
            solver = ws[1]
            rows, cols, _, _ = _triu_pattern(qp.n)
            solver.update(Px=qp.P[rows, cols], Ax=A.ravel(order="F"), q=qp.q, l=lo, u=hi)
            solver.update_settings(time_limit=limit)
        else:
            solver = osqp.OSQP()
            solver.setup(_P_csc(qp.P), qp.q, _A_csc(A), lo, hi, time_limit=limit, **SETTINGS)
            if workspace is not None:
                workspace["osqp"] = (A.shape, solver)
        if warm is not None:
            solver.warm_start(x=np.asarray(warm, dtype=np.float64))
        # 1.x: report failures in the status instead of raising (its future default)
        res = solver.solve(raise_error=False) if _MAJOR >= 1 else solver.solve()
    except Exception:  # an OSQP error must never leave this backend
        return Solution(False, "error", solve_time=time.perf_counter() - t0, solver="osqp")
    found, status = _status(res.info)
    x = np.asarray(res.x, dtype=np.float64) if found else None
    if x is not None and not np.all(np.isfinite(x)):
        found, status, x = False, "error", None
    if x is not None:
        # exact solution on the active set the ADMM iterate identifies (dense KKT solve)
        x = refine_active_set(qp, x, None, tol=10 * SETTINGS["eps_abs"])
    return Solution(
        found, status, x=x, y=None if x is None else np.asarray(res.y)[A.shape[0] - qp.m:],
        objective=qp.objective(x) if x is not None else float("nan"),
        iterations=int(res.info.iter), solve_time=time.perf_counter() - t0, solver="osqp",
    )
