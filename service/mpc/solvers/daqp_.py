"""DAQP backend (dual active-set for dense QPs; Arnström et al. 2022, https://darnstrom.github.io/daqp).

The fastest backend measured on the condensed MPC problems (tens of variables, dense): see
docs/mpc.md and benchmarks/bench_mpc.py. Simple bounds are passed natively (the first n
entries of the bound vectors), general rows after them.

Time limit: honoured through DAQP's own ``time_limit`` setting (checked between active-set
iterations); without it an active-set method can cycle for minutes on a degenerate problem.
"""

from __future__ import annotations

import time
from typing import Any

import daqp
import numpy as np

from service.arrays import FloatArray
from service.mpc.qp import QP, Solution

_INF = 1e30  # DAQP's infinity
#: DAQP exit flags (daqp/include/constants.h): -2 cycling, -3 unbounded, -4 iteration limit,
#: -5 non-convex, -6 overdetermined initial active set, -7 time limit
_STATUS = {1: "optimal", 2: "optimal", -1: "infeasible", -4: "max_iter", -3: "error",
           -7: "time_limit"}


def solve(qp: QP, warm: FloatArray | None, time_limit: float | None,
          *, workspace: dict[str, Any] | None = None) -> Solution:
    t0 = time.perf_counter()
    n = qp.n
    lb = qp.lb if qp.lb is not None else np.full(n, -_INF)
    ub = qp.ub if qp.ub is not None else np.full(n, _INF)
    # clipped to DAQP's infinity (np.minimum/maximum: np.clip's result in a third of the time)
    bu = np.minimum(np.maximum(np.concatenate([ub, qp.u]), -_INF), _INF)
    bl = np.minimum(np.maximum(np.concatenate([lb, qp.l]), -_INF), _INF)
    sense = np.zeros(bu.shape[0], dtype=np.int32)
    sense[bl == bu] = 5  # equality rows
    A = np.ascontiguousarray(qp.A) if qp.m else np.zeros((0, n))
    try:
        kwargs: dict[str, Any] = {}
        if time_limit is not None:
            kwargs["time_limit"] = max(float(time_limit), 1e-4)  # 0 would mean "no limit"
        if warm is not None:
            kwargs["primal_start"] = np.asarray(warm, dtype=np.float64)
        x, _fval, flag, info = daqp.solve(
            np.ascontiguousarray(qp.P), qp.q, A, bu, bl, sense, **kwargs
        )
    except Exception:  # a DAQP error must never leave this backend
        return Solution(False, "error", solve_time=time.perf_counter() - t0, solver="daqp")
    status = _STATUS.get(int(flag), "error")
    found = status == "optimal" and bool(np.isfinite(x).all())
    x = np.asarray(x, dtype=np.float64) if found else None
    lam = np.asarray(info.get("lam", np.zeros(0)))
    return Solution(
        bool(found), status if found or status != "optimal" else "error", x=x,
        y=lam[n:] if lam.shape[0] >= n else None,
        objective=qp.objective(x) if x is not None else float("nan"),
        iterations=int(info.get("iterations", 0)), solve_time=time.perf_counter() - t0,
        solver="daqp",
    )
