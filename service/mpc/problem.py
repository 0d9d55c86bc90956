"""Value objects of the MPC controller (paper section IV-B): request, footprint, result.

Pure data, no solver code. :func:`service.mpc.controller.solve_mpc` validates an
:class:`MPCRequest` (raising :class:`service.errors.InvalidInput` naming the offending field)
and always answers with an :class:`MPCResult`, infeasible problems included.

Frames: ``state``, ``reference``, ``obstacles`` and ``MPCResult.predicted`` are in the world
frame; ``last_command``, ``warm_start``, ``u_min``/``u_max`` and ``MPCResult.commands`` are
body-frame velocity commands [vx, vy, wz] (what the locomotion policy is given).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from service.arrays import FloatArray
from service.geometry import Obstacle
from service.koopman.models.base import DynamicsModel

#: ``MPCResult.min_clearance`` when there is no obstacle at all. A large finite number rather
#: than ``inf`` so that the value is valid JSON everywhere (``json.dumps(allow_nan=False)``).
NO_OBSTACLE_CLEARANCE: float = 1e9

#: the statuses an :class:`MPCResult` can carry
STATUSES: tuple[str, ...] = ("optimal", "relaxed", "infeasible")


@dataclass(frozen=True)
class FootprintCircle:
    """One circle of the robot's footprint: centre ``offset`` (robot frame, m) and ``radius``.

    The paper uses one 40 cm circle in corridors and two 30 cm circles in mazes (section V).
    """

    offset: tuple[float, float]
    radius: float


#: the QP backend used when a request names none: DAQP (dense active set). Issue 16 measured
#: the same status, feasibility and cost as OSQP on 48 fixed problem pairs and about half of
#: OSQP's server CPU per session step; it honours the time budget like every backend.
DEFAULT_SOLVER = "daqp"

#: the footprint of a request that gives none: one 20 cm circle at the base
DEFAULT_FOOTPRINT: tuple[FootprintCircle, ...] = (FootprintCircle((0.0, 0.0), 0.2),)


#: the most sub-knots per segment a request may ask for (each multiplies the distance rows)
MAX_SUBSTEPS = 8

#: sub-knots per segment whose interpolated footprint centres are constrained too
#: (:mod:`service.mpc.constraints`); 0 = the paper's constraint at the knots only. Measured on
#: the generated maps (issue 13, 20 per family, the same 100 episodes each, docs/navigation.md
#: "Sub-knot constraints"): collision-free 82 % with 0 (main before), 90 % with 1, 92 % with 2,
#: 94 % with 3; wall contact ticks 50 -> 21, 22, 19; solve p50 2.6 -> 5.0 ms per replan with 3
#: (benchmarks/bench_mpc_overhead.py --only-substeps: x1.35-1.71 the whole call)
DEFAULT_SUBSTEPS = 3

#: Trust region of the sequential QPs for the nonlinear kinds (se2_koopman, integrator): each
#: QP's commands stay within this much (vx m/s, vy m/s, wz rad/s) of the commands it was
#: linearised around. Without it a step could land far from its linearisation (full-speed
#: commands, the true rollout 0.34 m into a wall), the next linearisation around that rollout
#: turned infeasible, and the answer was relaxed where a nearby plan kept the margin. The
#: lifted-linear kinds' prediction is exact, so they get none. Measured on generated maps
#: (issue 13 part E, docs/navigation.md "Heading weight, relaxed answers and the trust
#: region"): 27 of the 32 maps that had failed collision-free against 25 without it, the
#: fewest contact ticks of the three sizes tried (0.2/0.1/0.3, this, 0.45/0.2/0.6).
DEFAULT_TRUST_REGION: tuple[float, float, float] = (0.3, 0.15, 0.4)


def _zeros3() -> FloatArray:
    return np.zeros(3)


def _u_min() -> FloatArray:
    return np.array([-0.8, -0.3, -0.8])


def _u_max() -> FloatArray:
    return np.array([0.8, 0.3, 0.8])


@dataclass(frozen=True)
class MPCRequest:
    """One MPC solve.

    The optimisation (paper section IV-B, condensed form) is

        min_U  sum_{k=1..H} ||x_k - xhat_k||^2_P + sum_{k=0..H-1} ||u_k - u_{k-1}||^2_R
               + slack penalty (relaxed problem only)
        s.t.   x_k = model prediction from the current state under u_0..u_{k-1}
               sd(c_{k,i}, obstacle_j) >= r_i + margin      (every step, circle, obstacle;
                                           with ``substeps``, also between the steps)
               or, with ``cbf_gamma``,  h(x_{k+1}) >= gamma h(x_k),  h = sd - r_i - margin
               u_min s <= u_k <= u_max s    (s = 1, or < 1 near the walls: ``slow_distance``)

    with P = diag(weight_pos, weight_pos, weight_yaw, weight_vel, weight_vel, weight_vel),
    R = diag(weight_du) and u_{-1} = ``last_command``.
    """

    model: DynamicsModel
    state: FloatArray  # (7,) world: px, py, yaw, vx, vy, wz, phase (nan if unknown)
    reference: FloatArray  # (K, 2) world waypoints
    obstacles: tuple[Obstacle, ...] = ()
    footprint: tuple[FootprintCircle, ...] = DEFAULT_FOOTPRINT
    horizon: int = 4
    speed: float = 0.4
    cbf_gamma: float | None = None
    #: sub-knots per segment (between the current pose and step 1, and between steps) whose
    #: interpolated footprint centres get the distance constraint too
    substeps: int = DEFAULT_SUBSTEPS
    solver: str = DEFAULT_SOLVER
    last_command: FloatArray = field(default_factory=_zeros3)
    margin: float = 0.0
    u_min: FloatArray = field(default_factory=_u_min)
    u_max: FloatArray = field(default_factory=_u_max)
    #: P: tracking weights on the predicted position (m), heading (rad) and body velocities
    weight_pos: float = 10.0
    weight_yaw: float = 1.0
    weight_vel: float = 0.0
    #: R: weights on the command increments u_k - u_{k-1} (vx, vy, wz)
    weight_du: tuple[float, float, float] = (1.0, 1.0, 1.0)
    #: relaxed problem: penalty rho_2 s^2 + rho_1 s on each constraint's slack s >= 0
    slack_l2: float = 1e4
    slack_l1: float = 1e3
    #: only obstacles whose distance to the linearisation trajectory, beyond the footprint
    #: radius and margin, is below this many metres get constraints at a step (the consistency
    #: check still looks at every obstacle and adds the ones a new prediction comes close to)
    prune_distance: float = 1.0
    #: the linearisation is consistent when the true prediction satisfies every distance
    #: constraint to ``tolerance`` (m) and, for nonlinear dynamics (se2_koopman, integrator),
    #: the linearised prediction matches the true rollout to ``dynamics_tolerance`` (m)
    tolerance: float = 1e-3
    dynamics_tolerance: float = 1e-2
    max_iterations: int = 5  # SQP / linearisation iterations
    #: speed limit near the walls: with the current pose's clearance c (min over circles i and
    #: obstacles j of sd_j - r_i - margin) below ``slow_distance`` (m), the whole command box
    #: is scaled by max(``slow_floor``, c / ``slow_distance``) per command (vx, vy, wz); 0 =
    #: off (the paper's box)
    slow_distance: float = 0.0
    slow_floor: tuple[float, float, float] = (0.4, 0.4, 0.4)
    #: per-QP bound on |U - U_bar| (vx, vy, wz) for the nonlinear kinds; None: no trust region
    trust_region: tuple[float, float, float] | None = DEFAULT_TRUST_REGION
    time_budget_s: float | None = None
    warm_start: FloatArray | None = None  # (H, 3) previous commands (already shifted)


@dataclass
class MPCResult:
    """The controller's answer.

    ``commands`` (H, 3) body-frame [vx, vy, wz] for steps 0..H-1 (apply ``commands[0]`` now);
    ``predicted`` (H, 3) world [x, y, yaw] for steps 1..H, from the model's own (nonlinear)
    rollout of ``commands``, not from the linearisation. ``min_clearance`` is the minimum over
    steps 1..H (and the sub-knots between them, with ``substeps``), footprint circles and
    obstacles of (signed distance - circle radius) of that prediction
    (:data:`NO_OBSTACLE_CLEARANCE` without obstacles); ``violation`` is the largest amount by
    which a constraint (margin included) is missed, 0 when all hold.
    """

    status: str
    commands: FloatArray
    predicted: FloatArray
    solve_ms: float
    iterations: int
    min_clearance: float
    violation: float
    solver: str
    message: str = ""
    cost: float = float("nan")
    reference: FloatArray | None = None  # (H, 3) world [x, y, yaw] the commands tracked
    timings: dict[str, float] = field(default_factory=dict)  # ms per phase (qp, setup, ...)
