"""QP backends, one per module, behind one signature (after qpsolvers' ``solvers/``):

    solve(qp: QP, warm: np.ndarray | None, time_limit: float | None,
          *, workspace: dict | None = None) -> Solution

``warm`` is a primal initial guess, ``time_limit`` seconds (None: no limit). ``workspace`` is
an optional per-MPC-solve dict in which a backend may keep its solver object between the
sequential QPs of one MPC solve (OSQP updates its matrices instead of setting up again when the
sparsity pattern is unchanged). Backends never leak their package's exceptions: a crash becomes
``Solution(found=False, status="error")``.

``SOLVERS`` only lists backends whose package imports; a missing optional package is skipped.
"""

from __future__ import annotations

import importlib
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from service.errors import InvalidInput
from service.mpc.qp import QP, Solution


class SolveFn(Protocol):
    """The one signature every backend's ``solve`` has (see the module docstring)."""

    def __call__(self, qp: QP, warm: NDArray[np.float64] | None, time_limit: float | None,
                 *, workspace: dict[str, Any] | None = None) -> Solution: ...


#: backend name -> module under service.mpc.solvers (imported lazily at first use of SOLVERS)
_BACKENDS: dict[str, str] = {
    "osqp": "osqp_",
    "daqp": "daqp_",
    "piqp": "piqp_",
    "clarabel": "clarabel_",
}


def _load() -> dict[str, SolveFn]:
    found: dict[str, SolveFn] = {}
    for name, module in _BACKENDS.items():
        try:
            mod = importlib.import_module(f"{__name__}.{module}")
        except ImportError:  # the optional package is not installed: skip the backend
            continue
        found[name] = mod.solve
    return found


SOLVERS: dict[str, SolveFn] = _load()


def available() -> list[str]:
    """Names of the QP backends that can run here."""
    return sorted(SOLVERS)


def get_solver(name: str) -> SolveFn:
    """The backend called ``name``, or InvalidInput(field="solver") listing the valid names."""
    try:
        return SOLVERS[name]
    except KeyError:
        raise InvalidInput(
            f"unknown or unavailable QP solver {name!r}; available: "
            f"{', '.join([*available(), 'ipopt'])}",
            field="solver",
        ) from None


__all__ = ["SOLVERS", "SolveFn", "available", "get_solver"]
