"""The paper's formulation (section IV-B) solved by IPOPT through CasADi.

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
from typing import Any

import casadi as ca
import numpy as np

from service.geometry import Circle
from service.koopman.models.base import DynamicsModel
from service.koopman.models.integrator import IntegratorModel
from service.koopman.models.lifted import LiftedLinearModel
from service.koopman.models.mlp import MLPModel
from service.koopman.models.se2 import SE2KoopmanModel
from service.mpc.constraints import Near
from service.mpc.controller import Context, StepOutcome


def _rot(yaw: Any, v: Any) -> Any:
    c, s = ca.cos(yaw), ca.sin(yaw)
    return ca.vertcat(c * v[0] - s * v[1], s * v[0] + c * v[1])


class Shooting:
    """NLP state S, its initial value, the step S' = f(S, u) and the readout x = g(S)."""

    def __init__(self, model: DynamicsModel, x0: np.ndarray) -> None:
        self.model = model
        if isinstance(model, LiftedLinearModel):
            self.s0 = model.lift(x0[None])[0]
        elif isinstance(model, SE2KoopmanModel):
            self.s0 = np.concatenate([np.zeros(3), model.lift(x0[None])[0]])
        else:
            self.s0 = np.asarray(x0, dtype=np.float64).copy()
        self.ns = self.s0.shape[0]
        s, u = ca.SX.sym("s", self.ns), ca.SX.sym("u", 3)
        self.f = ca.Function("f", [s, u], [self.step(s, u)])

    def step(self, s: Any, u: Any) -> Any:
        m = self.model
        if isinstance(m, LiftedLinearModel):
            return ca.mtimes(ca.DM(m.A), s) + ca.mtimes(ca.DM(m.B), u)
        if isinstance(m, SE2KoopmanModel):
            pose, z = s[:3], s[3:]
            d = ca.mtimes(ca.DM(m.C), z) + ca.mtimes(ca.DM(m.D), u)
            xy = pose[:2] + _rot(pose[2], d[:2])
            return ca.vertcat(xy, pose[2] + d[2], ca.mtimes(ca.DM(m.A), z)
                              + ca.mtimes(ca.DM(m.B), u))
        if isinstance(m, IntegratorModel):
            xy = s[:2] + m.dt * _rot(s[2], s[3:5])
            return ca.vertcat(xy, s[2] + m.dt * s[5], u)
        if isinstance(m, MLPModel):
            p = m._params  # numpy weights: the same network as MLPModel._forward
            h = (ca.vertcat(s, u) - ca.DM(p["in_mean"])) / ca.DM(p["in_std"])
            for i in range(m.n_layers):
                h = ca.mtimes(ca.DM(p[f"W{i}"]), h) + ca.DM(p[f"b{i}"])
                if i < m.n_layers - 1:
                    h = ca.fmax(h, 0)
            return s + h * ca.DM(p["out_std"]) + ca.DM(p["out_mean"])
        raise TypeError(f"no CasADi dynamics for model kind {m.kind!r}")

    def readout(self, s: Any) -> Any:
        """x = [px, py, yaw, vx, vy, wz] from S (the first entries for every kind)."""
        return s[:6]

    def rollout(self, U: np.ndarray) -> np.ndarray:
        """Numeric S_1..S_H (H, ns) under U (H, 3), for the initial guess."""
        out, s = [], ca.DM(self.s0)
        for u in U:
            s = self.f(s, ca.DM(u))
            out.append(np.asarray(s).reshape(-1))
        return np.array(out)


_STATUS = {
    "Solve_Succeeded": "optimal",
    "Solved_To_Acceptable_Level": "optimal",
    "Infeasible_Problem_Detected": "infeasible",
    "Maximum_Iterations_Exceeded": "max_iter",
    "Maximum_CpuTime_Exceeded": "time_limit",
    "Maximum_WallTime_Exceeded": "time_limit",
}


def nlp_step(ctx: Context, U_bar: np.ndarray, X_bar: np.ndarray, near: Near, relaxed: bool,
             ws: dict[str, Any]) -> StepOutcome:
    """One IPOPT solve of the paper's NLP, linearising non-circle obstacles around X_bar."""
    t_build = time.perf_counter()
    H, fld = ctx.H, ctx.field
    sh = ws.get("shooting")
    if sh is None:
        sh = ws["shooting"] = Shooting(ctx.req.model, ctx.x0)
    U = ca.SX.sym("U", 3 * H)
    S = ca.SX.sym("S", sh.ns * H)
    uk = [U[3 * k : 3 * k + 3] for k in range(H)]
    sk = [S[sh.ns * k : sh.ns * (k + 1)] for k in range(H)]
    # dynamics as equality constraints
    g_dyn, prev = [], ca.DM(sh.s0)
    for k in range(H):
        g_dyn.append(sk[k] - sh.step(prev, uk[k]))
        prev = sk[k]
    # tracking + smoothness cost
    J = 0
    u_prev = ca.DM(ctx.u_prev)
    for k in range(H):
        e = sh.readout(sk[k]) - ca.DM(ctx.xref[k])
        J += ca.dot(ca.DM(ctx.w) * e, e)
        du = uk[k] - u_prev
        J += ca.dot(ca.DM(ctx.R) * du, du)
        u_prev = uk[k]
    # distance rows h_k - gamma h_{k-1} >= 0 over the active (k, i, j)
    rows: list[Any] = []
    if not near.empty:
        act = fld.active(near)  # (H, nc, m)
        cached: dict[tuple[int, int, int], Any] = {}

        def h_expr(k: int, i: int, col: int) -> Any:
            """Barrier of circle i / obstacle near.idx[col] at step k (k = 0: a number)."""
            if k == 0:
                return float(near.h[0, i, col])
            key = (k, i, col)
            if key not in cached:
                fp = fld.footprint[i]
                sk_ = sk[k - 1]
                c = sk_[:2] + _rot(sk_[2], ca.DM(fp.offset))
                obs = fld.local(int(near.idx[col]))
                if isinstance(obs, Circle):
                    d = c - ca.DM(obs.center)
                    sd = ca.sqrt(ca.dot(d, d) + 1e-12) - obs.radius
                else:
                    # tangent half-plane at the previous prediction's centre c_bar
                    c_bar = X_bar[k - 1, :2] + np.array([
                        np.cos(X_bar[k - 1, 2]) * fp.offset[0]
                        - np.sin(X_bar[k - 1, 2]) * fp.offset[1],
                        np.sin(X_bar[k - 1, 2]) * fp.offset[0]
                        + np.cos(X_bar[k - 1, 2]) * fp.offset[1]])
                    sd = float(near.sd[k, i, col]) + ca.dot(ca.DM(near.g[k, i, col]),
                                                            c - ca.DM(c_bar))
                cached[key] = sd - fp.radius - fld.margin
            return cached[key]

        for k, i, col in zip(*np.nonzero(act), strict=True):
            kk = int(k) + 1
            rows.append(h_expr(kk, int(i), int(col)) - fld.gamma * h_expr(kk - 1, int(i), int(col)))
    m = len(rows)
    x_parts, lbx, ubx = [U, S], [ctx.lo, np.full(sh.ns * H, -np.inf)], [ctx.hi,
                                                                         np.full(sh.ns * H, np.inf)]
    g_rows = rows
    if relaxed and m:
        s_var = ca.SX.sym("s", m)
        x_parts.append(s_var)
        lbx.append(np.zeros(m))
        ubx.append(np.full(m, np.inf))
        J += ctx.req.slack_l2 * ca.dot(s_var, s_var) + ctx.req.slack_l1 * ca.sum1(s_var)
        g_rows = [rows[r] + s_var[r] for r in range(m)]
    g = ca.vertcat(*g_dyn, *g_rows)
    lbg = np.concatenate([np.zeros(sh.ns * H), np.zeros(m)])
    ubg = np.concatenate([np.zeros(sh.ns * H), np.full(m, np.inf)])
    opts: dict[str, Any] = {
        "print_time": False,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.max_iter": 200,
        "ipopt.tol": 1e-8,
    }
    remaining = ctx.remaining()
    if remaining is not None:
        opts["ipopt.max_wall_time"] = max(remaining, 1e-3)
    x0 = np.concatenate([U_bar, sh.rollout(U_bar.reshape(H, 3)).reshape(-1),
                         np.zeros(m if relaxed else 0)])
    try:
        solver = ca.nlpsol("mpc", "ipopt", {"x": ca.vertcat(*x_parts), "f": J, "g": g}, opts)
        ctx.timings["build"] = ctx.timings.get("build", 0.0) + time.perf_counter() - t_build
        t_solve = time.perf_counter()
        res = solver(x0=x0, lbx=np.concatenate(lbx), ubx=np.concatenate(ubx), lbg=lbg, ubg=ubg)
        stats = solver.stats()
    except RuntimeError:  # CasADi / IPOPT failures never leave this module
        return StepOutcome(False, "error")
    solve_s = time.perf_counter() - t_solve
    ctx.timings["solver"] = ctx.timings.get("solver", 0.0) + solve_s
    status = _STATUS.get(str(stats.get("return_status")), "error")
    Uo = np.asarray(res["x"]).reshape(-1)[: 3 * H]
    # An iterate cut off by the iteration or time cap is still usable: the controller judges
    # every iterate by the model's own rollout of its commands, never by IPOPT's states.
    usable = status in ("optimal", "max_iter", "time_limit") and bool(np.all(np.isfinite(Uo)))
    if not usable:
        return StepOutcome(False, status, solve_s=solve_s)
    return StepOutcome(True, status, np.clip(Uo, ctx.lo, ctx.hi), solve_s=solve_s)
