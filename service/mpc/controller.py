"""solve_mpc: the Koopman MPC of paper section IV-B, as a short sequence of convex QPs.

Frames. The problem is solved in the robot-local frame of the current state (origin at the
robot, heading 0), the frame the models predict in (section V-B). The reference and the
obstacles are transformed *into* that frame (rigid motions, so distances are unchanged); the
prediction is transformed *out* to the world frame for ``MPCResult.predicted``.

Condensed QP. With U = [u_0; ...; u_{H-1}] (3H variables) and the prediction
X(U) ~ X_bar + J (U - U_bar) (exact, X = c + G U, for the lifted-linear kinds, see
:mod:`service.mpc.dynamics`), the cost

    J(U) = sum_{k=1..H} (x_k - xhat_k)^T P (x_k - xhat_k) + sum_{k=0..H-1} ||u_k - u_{k-1}||^2_R

(u_{-1} = last command) is the quadratic 1/2 U^T Hq U + f^T U with
Hq = 2 (J^T W J + D^T R D), f = 2 (J^T W (X_bar - J U_bar - Xhat) - D^T R e), D the first
difference matrix and e = [u_{-1}; 0 ...]. The distance constraints are the half-planes of
:mod:`service.mpc.constraints` (at the knots k = 1..H and, with ``substeps``, at points
interpolated between them; the IPOPT path: the knots only), the command box is the variable box.

Sequential QPs. The half-planes (and, for se2_koopman / integrator, the dynamics) are
linearised around the previous iterate's prediction (first iterate: the warm start, or the
last command held); for those two kinds each QP's commands also stay in a trust region
(``trust_region``) around the commands linearised around. After each QP the true model
rollout of the new commands is checked: the iteration stops when it is consistent (every
distance constraint holds to ``tolerance`` and the linearised dynamics match the true rollout
to ``tolerance``), when the commands stop changing, after ``max_iterations`` or when
``time_budget_s`` is spent. The answer is the iterate with the least excess violation (the
latest on a tie); the initial guess (warm start, or the last command held) competes too when
its own rollout keeps every constraint, so that a step taken far from its linearisation never
replaces a feasible plan with a relaxed one.

Infeasibility. A hard QP that the backend reports infeasible is re-solved with one slack
s >= 0 per (knot, footprint circle), shared by that circle's rows for every obstacle at the
knot and (with sub-knots) at the sub-knots before it on its segment (cost rho_2 s^2 + rho_1 s);
the answer is then "relaxed" and ``violation`` says by how much the true prediction misses the
constraints. If that fails as well the answer is "infeasible" with stop commands (zeros).
Nothing here raises for an infeasible problem; only a malformed request raises InvalidInput
naming its field.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from service.arrays import FloatArray, IndexArray
from service.errors import InvalidInput, KoopnavError
from service.geometry import Obstacle
from service.koopman.frames import to_local, to_world
from service.koopman.models.base import DynamicsModel
from service.mpc.constraints import Near, ObstacleField
from service.mpc.dynamics import Predictor
from service.mpc.loop import Context, StepFn, StepOutcome
from service.mpc.nlp import nlp_step
from service.mpc.obstacle_set import obstacle_set
from service.mpc.problem import MAX_SUBSTEPS, NO_OBSTACLE_CLEARANCE, MPCRequest, MPCResult
from service.mpc.qp import QP, dense_solve_seconds
from service.mpc.reference import build_reference
from service.mpc.solvers import available, check_ipopt, get_solver

MAX_HORIZON = 100
#: the request fields that must be finite and >= 0
NONNEGATIVE_FIELDS: tuple[str, ...] = ("margin", "weight_pos", "weight_yaw", "weight_vel",
                                       "slack_l2", "slack_l1", "prune_distance",
                                       "slow_distance")
#: the request fields that must be finite and > 0
POSITIVE_FIELDS: tuple[str, ...] = ("tolerance", "dynamics_tolerance")


# --------------------------------------------------------------------------- validation

def _vec(value: Any, n: int, name: str) -> FloatArray:
    try:
        a = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InvalidInput(f"{name} must be {n} numbers", field=name) from None
    if a.shape[0] != n:
        raise InvalidInput(f"{name} must have {n} entries, got {a.shape[0]}", field=name)
    return a


def _check_model(req: MPCRequest) -> None:
    if not isinstance(req.model, DynamicsModel):
        raise InvalidInput("model must be a fitted DynamicsModel", field="model")


def _check_state(req: MPCRequest) -> None:
    state = _vec(req.state, 7, "state")
    if not np.isfinite(state[:6]).all():
        raise InvalidInput("state must be finite", field="state")
    if req.model.uses_phase and not np.isfinite(state[6]):
        raise InvalidInput("this model uses the gait phase: give state.phase",
                           field="state.phase")


def _check_reference(req: MPCRequest) -> None:
    ref = np.asarray(req.reference, dtype=np.float64)
    if ref.ndim != 2 or ref.shape[1] != 2 or ref.shape[0] < 1:
        raise InvalidInput("reference must be a non-empty list of [x, y]", field="reference")
    if not np.isfinite(ref).all():
        raise InvalidInput("reference must be finite", field="reference")


def _check_horizon_and_speed(req: MPCRequest) -> None:
    if not isinstance(req.horizon, int | np.integer) or not 1 <= req.horizon <= MAX_HORIZON:
        raise InvalidInput(f"horizon must be an integer in [1, {MAX_HORIZON}]", field="horizon")
    if not (math.isfinite(req.speed) and req.speed >= 0):
        raise InvalidInput("speed must be >= 0", field="speed")
    if req.cbf_gamma is not None and not 0.0 <= req.cbf_gamma < 1.0:
        raise InvalidInput("cbf_gamma must be in [0, 1)", field="cbf_gamma")
    if (not isinstance(req.substeps, int | np.integer)
            or not 0 <= req.substeps <= MAX_SUBSTEPS):
        raise InvalidInput(f"substeps must be an integer in [0, {MAX_SUBSTEPS}]",
                           field="substeps")


def _check_footprint_and_obstacles(req: MPCRequest) -> None:
    if not req.footprint:
        raise InvalidInput("footprint needs at least one circle", field="footprint")
    for i, f in enumerate(req.footprint):
        off = np.asarray(f.offset, dtype=np.float64)
        if off.shape != (2,) or not np.isfinite(off).all():
            raise InvalidInput("offset must be [dx, dy]", field=f"footprint[{i}].offset")
        if not (math.isfinite(f.radius) and f.radius > 0):
            raise InvalidInput("radius must be > 0", field=f"footprint[{i}].radius")
    # validated (and packed for the distance queries) once per obstacle tuple
    obstacle_set(_obstacles(req))


def _obstacles(req: MPCRequest) -> tuple[Obstacle, ...]:
    """The request's obstacles as the tuple it holds (a list is copied into one)."""
    obs = req.obstacles
    return obs if isinstance(obs, tuple) else tuple(obs)


def _check_last_command(req: MPCRequest) -> None:
    last = _vec(req.last_command, 3, "last_command")
    if not np.isfinite(last).all():
        raise InvalidInput("last_command must be finite", field="last_command")


def _check_command_bounds(req: MPCRequest) -> None:
    lo, hi = _vec(req.u_min, 3, "u_min"), _vec(req.u_max, 3, "u_max")
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        raise InvalidInput("command bounds must be finite", field="u_min")
    if (lo > 0).any() or (hi < 0).any():
        # zero (stop) must be admissible: it is the fallback command
        raise InvalidInput("command bounds must contain 0 (u_min <= 0 <= u_max)",
                           field="u_min" if (lo > 0).any() else "u_max")


def _check_weights(req: MPCRequest) -> None:
    for name in NONNEGATIVE_FIELDS:
        v = float(getattr(req, name))
        if not (math.isfinite(v) and v >= 0):
            raise InvalidInput(f"{name} must be >= 0", field=name)
    floor = _vec(req.slow_floor, 3, "slow_floor")
    if not (np.isfinite(floor) & (floor > 0.0) & (floor <= 1.0)).all():
        raise InvalidInput("slow_floor must be 3 numbers in (0, 1]", field="slow_floor")
    du = _vec(req.weight_du, 3, "weight_du")
    if not (np.isfinite(du).all() and (du > 0).all()):
        # R > 0 keeps the QP strictly convex (unique commands)
        raise InvalidInput("weight_du must be > 0", field="weight_du")


def _check_iterations(req: MPCRequest) -> None:
    for name in POSITIVE_FIELDS:
        v = float(getattr(req, name))
        if not (math.isfinite(v) and v > 0):
            raise InvalidInput(f"{name} must be > 0", field=name)
    if not isinstance(req.max_iterations, int | np.integer) or req.max_iterations < 1:
        raise InvalidInput("max_iterations must be >= 1", field="max_iterations")
    if req.time_budget_s is not None and not (req.time_budget_s > 0):
        raise InvalidInput("time_budget_s must be > 0", field="time_budget_s")
    if req.trust_region is not None:
        tr = _vec(req.trust_region, 3, "trust_region")
        if not (np.isfinite(tr) & (tr > 0)).all():
            raise InvalidInput("trust_region must be 3 numbers > 0", field="trust_region")


def _check_warm_start(req: MPCRequest) -> None:
    if req.warm_start is not None:
        w = np.asarray(req.warm_start, dtype=np.float64)
        if w.ndim != 2 or w.shape[1] != 3 or w.shape[0] < 1 or not np.isfinite(w).all():
            raise InvalidInput("warm_start must be a list of finite [vx, vy, wz]",
                               field="warm_start")


def _check_solver(req: MPCRequest) -> None:
    if req.solver == "ipopt":
        check_ipopt()  # InvalidInput(field="solver") naming the install command
        return
    get_solver(req.solver)  # InvalidInput(field="solver") listing the valid names
    if req.model.nlp_only:
        raise InvalidInput(
            f"a {req.model.kind} model can only be used with solver 'ipopt' (its dynamics "
            f"are not linear in a lifted space); QP solvers: {', '.join(available())}",
            field="solver",
        )


#: the checks of :func:`validate_request`, in the order the first bad field is reported
_CHECKS = (_check_model, _check_state, _check_reference, _check_horizon_and_speed,
           _check_footprint_and_obstacles, _check_last_command, _check_command_bounds,
           _check_weights, _check_iterations, _check_warm_start, _check_solver)
#: the checks of the fields an MPC session changes at every tick (:data:`TICK_FIELDS`)
_TICK_CHECKS = (_check_state, _check_reference, _check_last_command, _check_warm_start)
#: the request fields a session's ticks differ in; every other field is the same at each tick
TICK_FIELDS = ("state", "reference", "last_command", "warm_start")


def validate_request(req: MPCRequest, *, constants_checked: bool = False) -> None:
    """Raise InvalidInput naming the first bad field of ``req``. ``constants_checked``: every
    field but :data:`TICK_FIELDS` is known to be valid (a session's earlier tick passed with
    the same ones), so only those are checked; issue 16: the other checks were 2-8 % of a
    solve (58 of 69 us), at every tick, of fields that never change."""
    for check in _TICK_CHECKS if constants_checked else _CHECKS:
        check(req)


# --------------------------------------------------------------------------- context

def _initial_commands(req: MPCRequest, H: int, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Warm start (truncated / padded with its last row to H) or the last command held."""
    if req.warm_start is not None:
        w = np.asarray(req.warm_start, dtype=np.float64)
        w = w[:H] if w.shape[0] >= H else np.vstack([w, np.repeat(w[-1:], H - w.shape[0], 0)])
    else:
        w = np.repeat(np.asarray(req.last_command, dtype=np.float64)[None], H, 0)
    return np.minimum(np.maximum(w.reshape(-1), lo), hi)  # np.clip, in a third of the time


def near_wall_scale(req: MPCRequest, fld: ObstacleField) -> FloatArray | float:
    """The factors (vx, vy, wz) on the command box near the walls: min(1, max(f, c / d)) with
    c the current pose's clearance (:meth:`ObstacleField.clearance_now`, margin included),
    d = ``slow_distance`` and f = ``slow_floor``; 1 when d = 0 (off).

    Why: the model's prediction error grows with speed, and the constraints hold only for the
    prediction. Close to a wall a plan the model predicted clear at 0.28 m/s sideways and
    0.7 rad/s was not (a G1 in a 0.55 m Z corner touched the wall 4.7 cm deep), and neither
    standing nor stepping away stops a robot at that speed in time. With the box scaled, the
    same plans run slower where the margin is small and at full speed in the open. Measured
    on generated maps, docs/navigation.md ("Slower near the walls")."""
    d = float(req.slow_distance)
    if d <= 0.0:
        return 1.0
    c = fld.clearance_now(within=d)
    if c >= d:
        return 1.0
    out: FloatArray = np.minimum(1.0, np.maximum(np.asarray(req.slow_floor, dtype=np.float64),
                                                 c / d))
    return out


def _per_step(v: FloatArray, H: int) -> FloatArray:
    """``np.tile(v, H)`` for a 1-D v (v repeated H times), in half its time: np.tile's
    Python wrapper costs more than the copy at these sizes (issue 16)."""
    out: FloatArray = np.repeat(v[None], H, 0).reshape(-1)
    return out


def build_context(req: MPCRequest, t0: float) -> Context:
    H = int(req.horizon)
    state = np.asarray(req.state, dtype=np.float64).reshape(7)
    origin = state[:3].copy()
    x0 = req.model.local_state(state)
    ref_world = build_reference(np.asarray(req.reference, dtype=np.float64), origin[:2],
                                float(origin[2]), float(req.speed), req.model.dt, H)[1:]
    xref = to_local(ref_world, origin)  # positions and heading into the frame; velocities kept
    gamma = 0.0 if req.cbf_gamma is None else float(req.cbf_gamma)
    # the IPOPT path (nlp.py) builds its barrier rows at the knots only: no sub-knots there
    substeps = 0 if req.solver == "ipopt" else int(req.substeps)
    fld = ObstacleField(_obstacles(req), tuple(req.footprint), req.margin,
                        req.prune_distance, gamma, origin, substeps)
    w = np.array([req.weight_pos, req.weight_pos, req.weight_yaw,
                  req.weight_vel, req.weight_vel, req.weight_vel], dtype=np.float64)
    scale = near_wall_scale(req, fld)
    lo = _per_step(np.asarray(req.u_min, dtype=np.float64) * scale, H)
    hi = _per_step(np.asarray(req.u_max, dtype=np.float64) * scale, H)
    predictor = None if req.solver == "ipopt" else Predictor(req.model, x0, H)
    return Context(req, H, origin, x0, xref, ref_world[:, :3], fld, w,
                   np.asarray(req.weight_du, dtype=np.float64), lo, hi,
                   np.asarray(req.last_command, dtype=np.float64).reshape(3), predictor, t0)


# --------------------------------------------------------------------------- the QP

@functools.lru_cache(maxsize=64)
def _difference_hessian(H: int, R: tuple[float, float, float]) -> FloatArray:
    """D^T R D (3H, 3H), D the first-difference matrix (cached: it depends on H and R only)."""
    N = 3 * H
    D = np.eye(N) - np.eye(N, k=-3)
    out: FloatArray = D.T @ (np.tile(np.asarray(R), H)[:, None] * D)
    out.flags.writeable = False
    return out


def _difference_terms(H: int, R: FloatArray, u_prev: FloatArray) -> tuple[FloatArray, FloatArray]:
    """D^T R D (3H, 3H) and D^T R e (3H,) for sum ||u_k - u_{k-1}||^2_R."""
    DRD = _difference_hessian(H, (float(R[0]), float(R[1]), float(R[2])))
    # e = [u_prev; 0 ...] and D^T's first block row is I: D^T R e = [R u_prev; 0 ...]
    DRe = np.zeros(3 * H)
    DRe[:3] = R * u_prev
    return DRD, DRe


#: (J, weights) -> the tracking terms of build_qp, for the read-only J of the lifted-linear
#: kinds (the model's cached condensed G: the same array at every solve of a horizon)
_TRACKING: dict[tuple[int, bytes], tuple[FloatArray, FloatArray, FloatArray, FloatArray]] = {}
_TRACKING_SIZE = 64


def _tracking_terms(J: FloatArray, w: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """J restricted to the weighted outputs (H, r, 3H), J_m^T W (3H, rH) and J_m^T W J_m."""
    H = J.shape[0]
    key = (id(J), w.tobytes())
    hit = _TRACKING.get(key) if not J.flags.writeable else None
    if hit is not None and hit[0] is J:
        return hit[1], hit[2], hit[3]
    keep = w > 0  # drop unweighted outputs (velocities by default)
    Jk = J[:, keep, :]
    Jm = Jk.reshape(-1, J.shape[2])
    JW = Jm.T * _per_step(w[keep], H)
    JWJ = JW @ Jm
    if not J.flags.writeable:  # immutable: safe to keep (the entry holds J, so its id)
        if len(_TRACKING) >= _TRACKING_SIZE:
            _TRACKING.clear()
        _TRACKING[key] = (J, Jk, JW, JWJ)
    return Jk, JW, JWJ


def build_qp(ctx: Context, X: FloatArray, J: FloatArray, U_bar: FloatArray,
             G: FloatArray, b: FloatArray, relaxed: bool,
             groups: tuple[IndexArray, int] | None = None,
             box: tuple[FloatArray, FloatArray] | None = None) -> QP:
    """The condensed QP around (U_bar, X = X(U_bar), J = dX/dU) with rows G U >= b;
    relaxed: slack ``groups[0][r]`` of ``groups[1]`` on row r (default one per row); ``box``:
    the variable box (default the command box)."""
    H, N = ctx.H, 3 * ctx.H
    lo, hi = (ctx.lo, ctx.hi) if box is None else box
    keep = ctx.w > 0
    Jk, JW, JWJ = _tracking_terms(J, ctx.w)
    c = (X[:, keep] - (Jk @ U_bar) - ctx.xref[:, keep]).reshape(-1)
    DRD, DRe = _difference_terms(H, ctx.R, ctx.u_prev)
    P = 2.0 * (JWJ + DRD)
    q = 2.0 * (JW @ c - DRe)
    m = G.shape[0]
    if not relaxed or m == 0:
        return QP(P, q, G, b, np.full(m, np.inf), lo, hi)
    # slack s_g >= 0 per group (default per row): G U + E s >= b, cost rho_2 s^2 + rho_1 s
    if groups is None:
        ns, E = m, np.eye(m)
    else:
        ns = groups[1]
        E = np.zeros((m, ns))
        E[np.arange(m), groups[0]] = 1.0
    Ps = np.zeros((N + ns, N + ns))
    Ps[:N, :N] = P
    Ps[N:, N:] = 2.0 * ctx.req.slack_l2 * np.eye(ns)
    qs = np.concatenate([q, np.full(ns, ctx.req.slack_l1)])
    Gs = np.hstack([G, E])
    return QP(Ps, qs, Gs, b, np.full(m, np.inf), np.concatenate([lo, np.zeros(ns)]),
              np.concatenate([hi, np.full(ns, np.inf)]))


# --------------------------------------------------------------------------- the loop

@dataclass
class Iterate:
    U: FloatArray  # (3H,)
    X: FloatArray  # (H, 6) true local prediction
    near: Near  # distances at X
    centres: FloatArray  # ObstacleField.centres(X): where ``near`` was computed
    violation: float
    cost: float
    relaxed: bool


def _trust_box(ctx: Context, U_bar: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The QP's variable box: the command box, intersected with the trust region around U_bar
    for the nonlinear kinds (an affine prediction is exact everywhere)."""
    assert ctx.predictor is not None
    tr = ctx.req.trust_region
    if tr is None or ctx.predictor.affine:
        return ctx.lo, ctx.hi
    d = _per_step(np.asarray(tr, dtype=np.float64), ctx.H)
    return np.maximum(ctx.lo, U_bar - d), np.minimum(ctx.hi, U_bar + d)


def qp_step(ctx: Context, U_bar: FloatArray, X_bar: FloatArray, near: Near, relaxed: bool,
            ws: dict[str, Any]) -> StepOutcome:
    """One sequential-QP step around U_bar."""
    assert ctx.predictor is not None
    t = time.perf_counter()
    Xl, J = ctx.predictor.linearize(U_bar)
    Jc = ctx.field.centre_jacobian(Xl, J)
    G, b = ctx.field.rows(near, Jc, U_bar)
    groups = ctx.field.slack_groups(near) if relaxed else None
    remaining = ctx.remaining()
    n = 3 * ctx.H + (groups[1] if groups is not None else 0)
    if remaining is not None and dense_solve_seconds(n, G.shape[0]) > remaining:
        # Admission, before anything is built: no backend's time limit can interrupt its
        # first factorisation (DAQP spent 27 s in one on a 2150-variable relaxed problem).
        ctx.add_time("build", time.perf_counter() - t)
        return StepOutcome(False, "time_limit")
    lo, hi = _trust_box(ctx, U_bar)
    qp = build_qp(ctx, Xl, J, U_bar, G, b, relaxed, groups, (lo, hi))
    ctx.add_time("build", time.perf_counter() - t)
    remaining = ctx.remaining()
    sol = get_solver(ctx.req.solver)(qp, np.concatenate([U_bar, np.zeros(qp.n - U_bar.shape[0])]),
                                     remaining, workspace=ws)
    ctx.add_time("solver", sol.solve_time)
    if not sol.found or sol.x is None:
        return StepOutcome(False, sol.status, solve_s=sol.solve_time)
    U = np.minimum(np.maximum(sol.x[: 3 * ctx.H], lo), hi)  # clip
    lin = Xl + J @ (U - U_bar)
    ws["_linearised"] = lin
    return StepOutcome(True, sol.status, U, solve_s=sol.solve_time)


def _true_prediction(ctx: Context, U: FloatArray) -> FloatArray:
    if ctx.predictor is not None:
        return ctx.predictor.rollout(U)
    return ctx.req.model.local_rollout(ctx.x0, U.reshape(ctx.H, 3))


def _better(a: Iterate, b: Iterate | None, tol: float) -> bool:
    if b is None:
        return True
    # less excess violation wins; on a tie the later iterate (better linearised) wins
    return max(a.violation - tol, 0.0) <= max(b.violation - tol, 0.0)


def run_iterations(ctx: Context, step: StepFn) -> tuple[Iterate | None, int, str, bool]:
    """The sequential loop shared by the QP and NLP paths.

    Returns (best iterate, iterations, message, hard problem was relaxed)."""
    req, tol = ctx.req, ctx.req.tolerance
    U_bar = _initial_commands(req, ctx.H, ctx.lo, ctx.hi)
    X_bar = _true_prediction(ctx, U_bar)
    centres = ctx.field.centres(X_bar)
    near = ctx.field.near(centres)
    relaxed, best, message = False, None, ""
    # The initial guess (the warm start: the previous answer shifted, or the last command
    # held) is a candidate when its own rollout keeps every constraint: an answer is then never
    # less safe than it. Without it a sequential QP step taken far from its linearisation
    # (no trust region) could replace a feasible plan with a relaxed one: measured on a
    # generated L corridor, a session's third step from one state answered 0.34 m of violation
    # (full-speed commands) where its warm start kept the margin.
    viol = ctx.field.violation(near)
    start = None
    if viol <= tol:
        start = best = Iterate(U_bar, X_bar, near, centres, viol,
                               ctx.tracking_cost(X_bar, U_bar), False)
    ws: dict[str, Any] = {}
    it = 0
    for it in range(1, req.max_iterations + 1):
        remaining = ctx.remaining()
        if remaining is not None and remaining <= 0:
            message = f"time budget of {req.time_budget_s} s spent after {it - 1} iterations"
            it -= 1
            break
        try:
            out = step(ctx, U_bar, X_bar, near, relaxed, ws)
            left = ctx.remaining()
            if (not out.found and not relaxed and out.status != "time_limit"
                    and (left is None or left > 0)):
                # hard linearised problem infeasible (or the backend failed): relax it
                relaxed = True
                ws.pop("osqp", None)  # the relaxed problem has another shape
                out = step(ctx, U_bar, X_bar, near, relaxed, ws)
        except KoopnavError as exc:  # a backend that failed in a way it reported
            out = StepOutcome(False, "error")
            message = exc.message
        if not out.found or out.U is None:
            message = message or f"solver status {out.status!r} at iteration {it}"
            break
        if out.status != "optimal":
            message = f"solver stopped early ({out.status}) at iteration {it}"

        U = out.U
        X = _true_prediction(ctx, U)
        centres = ctx.field.centres(X)
        near_new = ctx.field.near(centres)
        viol = ctx.field.violation(near_new)
        cand = Iterate(U, X, near_new, centres, viol, ctx.tracking_cost(X, U), relaxed)
        if _better(cand, best, tol):
            best = cand
        lin = ws.pop("_linearised", None)
        model_err = 0.0 if lin is None else float(np.abs(lin[:, :3] - X[:, :3]).max())
        step_size = float(np.abs(U - U_bar).max())
        U_bar, X_bar, near = U, X, near_new
        if viol <= tol and model_err <= req.dynamics_tolerance:
            message = message or f"converged in {it} iterations"
            break
        if step_size < 1e-6:
            message = message or f"commands stopped changing after {it} iterations"
            break
    else:
        message = message or f"max_iterations ({req.max_iterations}) reached"
    if best is not None and best is start:
        message = f"{message}; no iterate kept the constraints, the initial guess did: kept it"
    return best, it, message, relaxed


# --------------------------------------------------------------------------- entry point

def solve_mpc(req: MPCRequest, *, constants_checked: bool = False) -> MPCResult:
    """Solve one MPC problem (paper section IV-B); see the module docstring for the method.

    Raises InvalidInput (naming the field) for a malformed request, never for an infeasible
    one: then the result's status is "relaxed" (with ``violation``) or "infeasible" (stop
    commands).
    """
    t0 = time.perf_counter()
    validate_request(req, constants_checked=constants_checked)
    ctx = build_context(req, t0)
    step: StepFn = nlp_step if req.solver == "ipopt" else qp_step
    best, iterations, message, relaxed = run_iterations(ctx, step)
    return _result(ctx, best, iterations, message, relaxed)


def _result(ctx: Context, best: Iterate | None, iterations: int, message: str,
            relaxed: bool) -> MPCResult:
    H, tol = ctx.H, ctx.req.tolerance
    if best is None:
        status = "infeasible"
        U = np.zeros(3 * H)
        X = _true_prediction(ctx, U)
        centres = ctx.field.centres(X)
        near = ctx.field.near(centres)
        violation = ctx.field.violation(near)
        cost = ctx.tracking_cost(X, U)
        message = f"no solution ({message}); stop command"
    else:
        U, X, violation, cost = best.U, best.X, best.violation, best.cost
        near, centres = best.near, best.centres  # computed at X when the iterate was made
        status = "optimal" if violation <= tol else "relaxed"
        if relaxed:
            message = f"hard constraints infeasible, slack-relaxed problem solved; {message}"
    clearance = ctx.field.min_clearance(centres, near)  # near: the sd already computed at X
    predicted = to_world(X[:, :3], ctx.origin)
    ctx.timings["total"] = ctx.elapsed()
    return MPCResult(
        status=status,
        commands=U.reshape(H, 3).copy(),
        predicted=predicted,
        solve_ms=1e3 * ctx.elapsed(),
        iterations=iterations,
        min_clearance=NO_OBSTACLE_CLEARANCE if not math.isfinite(clearance) else clearance,
        violation=float(violation),
        solver=ctx.req.solver,
        message=message,
        cost=cost,
        reference=ctx.xref_world.copy(),
        timings={k: 1e3 * v for k, v in ctx.timings.items()},
    )


__all__ = ["build_context", "build_qp", "solve_mpc", "validate_request"]
