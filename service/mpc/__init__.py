"""The MPC of paper section IV-B: pure math on numpy (casadi only on the IPOPT path, each QP
backend's package only when that backend is first asked for); no fastapi, no pydantic, no I/O.

:func:`solve_mpc` takes an :class:`MPCRequest` (``problem``) and always answers with an
:class:`MPCResult`; ``controller`` runs the sequential loop over ``qp_step`` (``qp`` +
``solvers``) or ``nlp.nlp_step``, sharing the types of ``loop``; ``dynamics``, ``constraints``
and ``reference`` build the predictions, half-planes and reference it solves over.
"""

from service.mpc.controller import solve_mpc, validate_request
from service.mpc.problem import (
    DEFAULT_FOOTPRINT,
    NO_OBSTACLE_CLEARANCE,
    STATUSES,
    FootprintCircle,
    MPCRequest,
    MPCResult,
)
from service.mpc.solvers import available

__all__ = [
    "DEFAULT_FOOTPRINT",
    "NO_OBSTACLE_CLEARANCE",
    "STATUSES",
    "FootprintCircle",
    "MPCRequest",
    "MPCResult",
    "available",
    "solve_mpc",
    "validate_request",
]
