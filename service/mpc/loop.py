"""The types the sequential loop of :mod:`service.mpc.controller` shares with its step
functions (``controller.qp_step``, ``nlp.nlp_step``).

A leaf of the MPC package, as qpsolvers' backends import only ``problem`` / ``solution``: the
step functions import this module, never the controller, and the controller imports both.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from service.arrays import FloatArray
from service.mpc.constraints import Near, ObstacleField
from service.mpc.dynamics import Predictor
from service.mpc.problem import MPCRequest


@dataclass
class Context:
    """Everything one solve needs, in the robot-local frame."""

    req: MPCRequest
    H: int
    origin: FloatArray  # world [px, py, yaw] of the robot
    x0: FloatArray  # local initial model state
    xref: FloatArray  # (H, 6) local reference for k = 1..H
    xref_world: FloatArray  # (H, 3)
    field: ObstacleField
    w: FloatArray  # (6,) diagonal of P
    R: FloatArray  # (3,) diagonal of R
    lo: FloatArray  # (3H,) command box
    hi: FloatArray
    u_prev: FloatArray  # (3,)
    predictor: Predictor | None
    t0: float
    # dataclasses.field, spelled out: the attribute ``field`` above shadows the bare name
    timings: dict[str, float] = dataclasses.field(default_factory=dict)

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def remaining(self) -> float | None:
        b = self.req.time_budget_s
        return None if b is None else b - self.elapsed()

    def add_time(self, phase: str, seconds: float) -> None:
        """Accumulate ``seconds`` into ``timings[phase]`` (``build``, ``solver``, ...)."""
        self.timings[phase] = self.timings.get(phase, 0.0) + seconds

    def tracking_cost(self, X: FloatArray, U: FloatArray) -> float:
        """The true cost J of commands U (H, 3) with local predictions X (H, 6)."""
        e = X - self.xref
        u = U.reshape(self.H, 3)
        # np.diff(np.vstack([u_prev, u]), axis=0) without the two wrappers' overhead
        du = np.empty_like(u)
        np.subtract(u[0], self.u_prev, out=du[0])
        np.subtract(u[1:], u[:-1], out=du[1:])
        return float((self.w * e**2).sum() + (self.R * du**2).sum())


@dataclass
class StepOutcome:
    """What one step (a QP or an NLP solve around the previous iterate) found."""

    found: bool
    status: str
    U: FloatArray | None = None
    solve_s: float = 0.0


#: one step around (U_bar, X_bar, near): (ctx, U_bar, X_bar, near, relaxed, workspace)
StepFn = Callable[[Context, FloatArray, FloatArray, Near, bool, dict[str, Any]], StepOutcome]
