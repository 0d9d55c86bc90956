"""QP backends, one per module, behind one signature (after qpsolvers' ``solvers/``):

    solve(qp: QP, warm: np.ndarray | None, time_limit: float | None,
          *, workspace: dict | None = None) -> Solution

``warm`` is a primal initial guess, ``time_limit`` seconds (None: no limit). ``workspace`` is
an optional per-MPC-solve dict in which a backend may keep its solver object between the
sequential QPs of one MPC solve (OSQP updates its matrices instead of setting up again when the
sparsity pattern is unchanged). Backends never leak their package's exceptions: a crash becomes
``Solution(found=False, status="error")``.

``SOLVERS`` only lists backends whose package imports (tried at first use, so importing the
service imports no solver package); a missing optional package is skipped.
"""

from __future__ import annotations

import importlib
import importlib.util
import threading
from collections.abc import Iterator, Mapping
from typing import Any, Protocol

from service.arrays import FloatArray
from service.errors import InvalidInput
from service.mpc.qp import QP, Solution


class SolveFn(Protocol):
    """The one signature every backend's ``solve`` has (see the module docstring)."""

    def __call__(self, qp: QP, warm: FloatArray | None, time_limit: float | None,
                 *, workspace: dict[str, Any] | None = None) -> Solution: ...


#: how to get every optional solver package (the ``mpc`` extra holds them all)
INSTALL_HINT = "pip install 'koopnav[mpc]' (or scripts/serve.sh, which installs it)"

#: backend name -> module under service.mpc.solvers
_BACKENDS: dict[str, str] = {
    "osqp": "osqp_",
    "daqp": "daqp_",
    "piqp": "piqp_",
    "clarabel": "clarabel_",
}


class _Registry(Mapping[str, SolveFn]):
    """name -> ``solve`` of the backends whose package imports, found at first use (so that
    importing the service does not import every optional solver package)."""

    def __init__(self, backends: dict[str, str]) -> None:
        self._backends = backends
        self._found: dict[str, SolveFn] | None = None
        self._lock = threading.Lock()

    def _solvers(self) -> dict[str, SolveFn]:
        with self._lock:
            if self._found is None:
                found: dict[str, SolveFn] = {}
                for name, module in self._backends.items():
                    try:
                        mod = importlib.import_module(f"{__name__}.{module}")
                    except ImportError:  # the optional package is not installed: skip it
                        continue
                    found[name] = mod.solve
                self._found = found
            return self._found

    def __getitem__(self, name: str) -> SolveFn:
        return self._solvers()[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._solvers())

    def __len__(self) -> int:
        return len(self._solvers())


SOLVERS: Mapping[str, SolveFn] = _Registry(_BACKENDS)


def available() -> list[str]:
    """Names of the QP backends that can run here."""
    return sorted(SOLVERS)


def installed() -> list[str]:
    """Every solver a request may name here: the QP backends, then ``ipopt`` if CasADi is
    installed (found without importing it)."""
    return [*available(), *(["ipopt"] if importlib.util.find_spec("casadi") else [])]


def get_solver(name: str) -> SolveFn:
    """The backend called ``name``, or InvalidInput(field="solver") listing the valid names
    (and, for a known backend whose package is missing, the command that installs it)."""
    try:
        return SOLVERS[name]
    except KeyError:
        if name in _BACKENDS:
            raise InvalidInput(
                f"QP solver {name!r} is not installed on this server; install it with "
                f"{INSTALL_HINT}; available here: {', '.join([*available(), 'ipopt']) or 'none'}",
                field="solver",
            ) from None
        raise InvalidInput(
            f"unknown or unavailable QP solver {name!r}; available: "
            f"{', '.join([*available(), 'ipopt'])}",
            field="solver",
        ) from None


def check_ipopt() -> None:
    """InvalidInput(field="solver") naming the install command when CasADi (which brings
    IPOPT) is missing; the NLP path imports it only when a request asks for ``ipopt``."""
    if importlib.util.find_spec("casadi") is None:
        raise InvalidInput(
            f"solver 'ipopt' needs casadi, which is not installed on this server; install it "
            f"with {INSTALL_HINT}; QP solvers available here: "
            f"{', '.join(available()) or 'none'}", field="solver")


__all__ = ["INSTALL_HINT", "SOLVERS", "SolveFn", "available", "check_ipopt", "get_solver",
           "installed"]
