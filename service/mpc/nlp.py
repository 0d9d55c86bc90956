"""The paper's formulation (section IV-B) solved by IPOPT through CasADi (imported only when
this path runs: casadi is optional).

    min_{S_1..H, u_0..H-1}  sum_k ||x_k - xhat_k||^2_P + sum_k ||u_k - u_{k-1}||^2_R
    s.t.   S_{k+1} = f(S_k, u_k)                  (k = 0..H-1, equality constraints)
           h_{k,i,j}(S_k) >= gamma h_{k-1,i,j}    (k = 1..H; gamma = 0 without a CBF)
           u_min <= u_k <= u_max

The states are decision variables (direct multiple shooting):

* lifted-linear kinds: S = phi (the lifted state), f = A phi + B u, x = the first n entries —
  the paper's "lifted states as variables" with linear equality dynamics;
* se2_koopman: S = [pose; z], exact planar composition (cos/sin of the heading);
* integrator: S = x;
* mlp: S = x and f(x, u) = x + MLP(x, u) written out as CasADi expressions of the network's
  numpy weights (ReLU as fmax(., 0)); the non-convex, non-smooth case of section IV-B.

Distances: circles are exact and smooth, h = sqrt(|c - centre|^2 + eps) - R - r - margin.
Boxes, polygons and segments have no smooth closed-form distance, so they use the same
tangent half-planes as the QP path, linearised around the previous iterate's prediction; the
controller's outer loop re-linearises until the true prediction is consistent. Only the
(k, i, j) within ``prune_distance`` of that prediction get constraints, as in the QP path.
Infeasible problems are re-solved with slacks (rho_2 s^2 + rho_1 s) as in the QP path.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from service.arrays import FloatArray
from service.geometry import Circle
from service.koopman.frames import rotate_sx
from service.koopman.models.base import N_PHYSICAL, DynamicsModel
from service.mpc.constraints import Near
from service.mpc.loop import Context, StepOutcome

#: IPOPT's return status -> ours; anything else is "error"
_STATUS = {
    "Solve_Succeeded": "optimal",
    "Solved_To_Acceptable_Level": "optimal",
    "Infeasible_Problem_Detected": "infeasible",
    "Maximum_Iterations_Exceeded": "max_iter",
    "Maximum_CpuTime_Exceeded": "time_limit",
    "Maximum_WallTime_Exceeded": "time_limit",
}
#: statuses whose iterate is still usable: the controller judges every iterate by the model's
#: own rollout of its commands, never by IPOPT's states
_USABLE = frozenset({"optimal", "max_iter", "time_limit"})
_IPOPT_OPTIONS: dict[str, Any] = {
    "print_time": False,
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "ipopt.max_iter": 200,
    "ipopt.tol": 1e-8,
}


class Shooting:
    """NLP state S, its initial value, the step S' = f(S, u) and the readout x = g(S).

    S, S_0 and f come from the model (``casadi_initial`` / ``casadi_step``): the lifted state
    for the lifted-linear kinds, [pose; z] for se2_koopman, x for the others.
    """

    def __init__(self, model: DynamicsModel, x0: FloatArray) -> None:
        import casadi as ca  # optional: only the NLP path needs it

        self.model = model
        self.s0 = model.casadi_initial(x0)
        self.ns = int(self.s0.shape[0])
        s, u = ca.SX.sym("s", self.ns), ca.SX.sym("u", 3)
        self.f = ca.Function("f", [s, u], [self.step(s, u)])

    def step(self, s: Any, u: Any) -> Any:
        return self.model.casadi_step(s, u)

    def readout(self, s: Any) -> Any:
        """x = [px, py, yaw, vx, vy, wz] from S (the first entries for every kind)."""
        return s[:N_PHYSICAL]

    def rollout(self, U: FloatArray) -> FloatArray:
        """Numeric S_1..S_H (H, ns) under U (H, 3), for the initial guess."""
        import casadi as ca

        out, s = [], ca.DM(self.s0)
        for u in U:
            s = self.f(s, ca.DM(u))
            out.append(np.asarray(s).reshape(-1))
        return np.array(out)


@dataclass
class _Problem:
    """The NLP of one step: decision variables with their box, constraints g with their
    bounds, and the cost."""

    x: list[Any]
    lbx: list[FloatArray]
    ubx: list[FloatArray]
    g: list[Any]
    lbg: list[FloatArray]
    ubg: list[FloatArray]
    cost: Any
    n_slack: int = 0
    guess: list[FloatArray] = field(default_factory=list)


class _Barriers:
    """h_{k,i,j}(S_k) = sd - r_i - margin of footprint circle i and obstacle near.idx[col] at
    step k, as CasADi expressions of the shooting states (k = 0: the current state, a number).

    Circles are exact and smooth (sd = sqrt(|c - centre|^2 + eps) - R); other shapes use the
    tangent half-plane at the previous prediction X_bar, as the QP path does.
    """

    def __init__(self, ctx: Context, near: Near, sk: list[Any], X_bar: FloatArray) -> None:
        self.ctx, self.near, self.sk, self.X_bar = ctx, near, sk, X_bar
        self._cache: dict[tuple[int, int, int], Any] = {}

    def h(self, k: int, i: int, col: int) -> Any:
        if k == 0:
            return float(self.near.h[0, i, col])
        key = (k, i, col)
        if key not in self._cache:
            fld = self.ctx.field
            fp = fld.footprint[i]
            self._cache[key] = self._signed_distance(k, i, col) - fp.radius - fld.margin
        return self._cache[key]

    def _signed_distance(self, k: int, i: int, col: int) -> Any:
        import casadi as ca

        fp = self.ctx.field.footprint[i]
        s = self.sk[k - 1]
        c = s[:2] + rotate_sx(s[2], ca.DM(fp.offset))
        obs = self.ctx.field.local(int(self.near.idx[col]))
        if isinstance(obs, Circle):
            d = c - ca.DM(obs.center)
            return ca.sqrt(ca.dot(d, d) + 1e-12) - obs.radius
        # tangent half-plane at the previous prediction's centre c_bar
        yaw = self.X_bar[k - 1, 2]
        cy, sy = np.cos(yaw), np.sin(yaw)
        c_bar = self.X_bar[k - 1, :2] + np.array([cy * fp.offset[0] - sy * fp.offset[1],
                                                  sy * fp.offset[0] + cy * fp.offset[1]])
        return float(self.near.sd[k, i, col]) + ca.dot(ca.DM(self.near.g[k, i, col]),
                                                      c - ca.DM(c_bar))

    def rows(self) -> list[Any]:
        """h_k - gamma h_{k-1} (>= 0) over the active (k, i, j) of ``near``."""
        if self.near.empty:
            return []
        gamma = self.ctx.field.gamma
        act = self.ctx.field.active(self.near)  # (H, nc, m)
        rows = []
        for k, i, col in zip(*np.nonzero(act), strict=True):
            kk, ii, cc = int(k) + 1, int(i), int(col)
            rows.append(self.h(kk, ii, cc) - gamma * self.h(kk - 1, ii, cc))
        return rows


def _shooting(ctx: Context, ws: dict[str, Any]) -> Shooting:
    """The step function of this MPC solve, built once and kept in the workspace."""
    sh = ws.get("shooting")
    if sh is None:
        sh = ws["shooting"] = Shooting(ctx.req.model, ctx.x0)
    assert isinstance(sh, Shooting)
    return sh


def _multiple_shooting(ctx: Context, sh: Shooting) -> tuple[_Problem, list[Any]]:
    """Variables [U; S], the dynamics S_{k+1} = f(S_k, u_k) as equalities and the cost
    sum ||x_k - xhat_k||^2_P + ||u_k - u_{k-1}||^2_R; also returns the states S_1..S_H."""
    import casadi as ca

    H = ctx.H
    U = ca.SX.sym("U", 3 * H)
    S = ca.SX.sym("S", sh.ns * H)
    uk = [U[3 * k : 3 * k + 3] for k in range(H)]
    sk = [S[sh.ns * k : sh.ns * (k + 1)] for k in range(H)]
    g_dyn: list[Any] = []
    prev: Any = ca.DM(sh.s0)
    for k in range(H):
        g_dyn.append(sk[k] - sh.step(prev, uk[k]))
        prev = sk[k]
    cost: Any = 0
    u_prev: Any = ca.DM(ctx.u_prev)
    for k in range(H):
        e = sh.readout(sk[k]) - ca.DM(ctx.xref[k])
        cost += ca.dot(ca.DM(ctx.w) * e, e)
        du = uk[k] - u_prev
        cost += ca.dot(ca.DM(ctx.R) * du, du)
        u_prev = uk[k]
    free = np.full(sh.ns * H, np.inf)
    zeros = np.zeros(sh.ns * H)
    problem = _Problem(x=[U, S], lbx=[ctx.lo, -free], ubx=[ctx.hi, free], g=g_dyn,
                       lbg=[zeros], ubg=[zeros], cost=cost)
    return problem, sk


def _add_distance_rows(ctx: Context, problem: _Problem, rows: list[Any], relaxed: bool) -> None:
    """Rows >= 0; relaxed: + s_r with s >= 0 and cost rho_2 s^2 + rho_1 s (as the QP path)."""
    import casadi as ca

    m = len(rows)
    if relaxed and m:
        s_var = ca.SX.sym("s", m)
        problem.x.append(s_var)
        problem.lbx.append(np.zeros(m))
        problem.ubx.append(np.full(m, np.inf))
        problem.cost += (ctx.req.slack_l2 * ca.dot(s_var, s_var)
                         + ctx.req.slack_l1 * ca.sum1(s_var))
        rows = [rows[r] + s_var[r] for r in range(m)]
        problem.n_slack = m
    problem.g.extend(rows)
    problem.lbg.append(np.zeros(m))
    problem.ubg.append(np.full(m, np.inf))


def _solve(ctx: Context, problem: _Problem, x0: FloatArray, t_build: float) -> StepOutcome:
    """IPOPT on ``problem`` from ``x0``; CasADi / IPOPT failures never leave this module."""
    import casadi as ca

    opts = dict(_IPOPT_OPTIONS)
    remaining = ctx.remaining()
    if remaining is not None:
        opts["ipopt.max_wall_time"] = max(remaining, 1e-3)
    try:
        solver = ca.nlpsol("mpc", "ipopt", {"x": ca.vertcat(*problem.x), "f": problem.cost,
                                            "g": ca.vertcat(*problem.g)}, opts)
        ctx.add_time("build", time.perf_counter() - t_build)
        t_solve = time.perf_counter()
        res = solver(x0=x0, lbx=np.concatenate(problem.lbx), ubx=np.concatenate(problem.ubx),
                     lbg=np.concatenate(problem.lbg), ubg=np.concatenate(problem.ubg))
        stats = solver.stats()
    except RuntimeError:
        return StepOutcome(False, "error")
    solve_s = time.perf_counter() - t_solve
    ctx.add_time("solver", solve_s)
    status = _STATUS.get(str(stats.get("return_status")), "error")
    Uo = np.asarray(res["x"]).reshape(-1)[: 3 * ctx.H]
    if status not in _USABLE or not bool(np.all(np.isfinite(Uo))):
        return StepOutcome(False, status, solve_s=solve_s)
    return StepOutcome(True, status, np.clip(Uo, ctx.lo, ctx.hi), solve_s=solve_s)


def nlp_step(ctx: Context, U_bar: FloatArray, X_bar: FloatArray, near: Near, relaxed: bool,
             ws: dict[str, Any]) -> StepOutcome:
    """One IPOPT solve of the paper's NLP, linearising non-circle obstacles around X_bar."""
    t_build = time.perf_counter()
    sh = _shooting(ctx, ws)
    problem, sk = _multiple_shooting(ctx, sh)
    rows = _Barriers(ctx, near, sk, X_bar).rows()
    _add_distance_rows(ctx, problem, rows, relaxed)
    x0 = np.concatenate([U_bar, sh.rollout(U_bar.reshape(ctx.H, 3)).reshape(-1),
                         np.zeros(problem.n_slack)])
    return _solve(ctx, problem, x0, t_build)
