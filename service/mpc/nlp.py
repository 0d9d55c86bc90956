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

Built once, solved many times (:func:`nlp_step`): the NLP's symbolic structure depends only on
the model, the horizon, the footprint offsets, whether slacks are on, and the constraint rows'
structure (which (k, footprint circle) each row couples and whether its obstacle is a circle);
everything else enters as parameters p of one CasADi ``nlpsol`` function, which is cached per
structure. Each row is  h_k - gamma h_{k-1}  with, per term,

    circle:      h = sqrt(|c_{k,i}(S_k) - a|^2 + eps) - b,  a = centre, b = R + r_i + margin,
    half-plane:  h = a . c_{k,i}(S_k) + b,  a = g, b = sd - g . c_bar - r_i - margin,

(the same numbers as the expressions built directly, regrouped) and the k = 0 term is the
number h_0. The state S_0, the reference, the weights P and R, u_{-1}, gamma and the slack
weights are parameters too. A structure met for the first time is solved by the direct build
(building the parametric function measured ~1.3x dearer) and built for the cache when it comes
back in a later MPC call. IPOPT's wall-time limit is an option fixed when the function is
built, so the remaining budget is rounded down to a grid of 2^(1/4) steps (the limit is never
above the remaining budget, at most 16 % below it). The primal start is the controller's
previous commands and their rollout (the warm start of every outer iteration and, through
the controller's shifted previous solution, of the next call). :func:`nlp_step_rebuild` is the
former build-per-call path, kept as the reference for tests and benchmarks.
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict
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
    return _outcome(ctx, res, stats, time.perf_counter() - t_solve)


def nlp_step_rebuild(ctx: Context, U_bar: FloatArray, X_bar: FloatArray, near: Near,
                     relaxed: bool, ws: dict[str, Any]) -> StepOutcome:
    """One IPOPT solve with the NLP built from scratch (the path before caching; reference)."""
    t_build = time.perf_counter()
    sh = _shooting(ctx, ws)
    problem, sk = _multiple_shooting(ctx, sh)
    rows = _Barriers(ctx, near, sk, X_bar).rows()
    _add_distance_rows(ctx, problem, rows, relaxed)
    x0 = np.concatenate([U_bar, sh.rollout(U_bar.reshape(ctx.H, 3)).reshape(-1),
                         np.zeros(problem.n_slack)])
    return _solve(ctx, problem, x0, t_build)


# ---------------------------------------------------------------- cached, parametric NLP

#: built NLPs kept (least recently used first out); one entry is a few hundred kB of CasADi
_CACHE_SIZE = 64
_cache: OrderedDict[tuple[Any, ...], _Template] = OrderedDict()
#: structures met once and not built (a parametric build costs ~1.3x the direct one measured
#: here, so a structure is built for the cache only when it comes back)
_SEEN_SIZE = 1024
_seen: OrderedDict[tuple[Any, ...], None] = OrderedDict()
_cache_lock = threading.Lock()
#: IPOPT's wall-time limit: the remaining budget rounded down to 2^(k/4) ms (k integer)
_WALL_STEPS_PER_OCTAVE = 4
_N_ROW_PARAMS = 6  # a_k (2), b_k, a_{k-1} (2), b_{k-1}


def _wall_limit(remaining: float | None) -> float | None:
    """The largest grid value 1e-3 * 2^(k/4) s <= ``remaining`` (None: no limit)."""
    if remaining is None:
        return None
    ms = max(remaining * 1e3, 1.0)
    k = math.floor(math.log2(ms) * _WALL_STEPS_PER_OCTAVE + 1e-9)
    return float(1e-3 * 2.0 ** (k / _WALL_STEPS_PER_OCTAVE))


@dataclass
class _Template:
    """One built NLP: the solver, its parameter layout, and a lock (CasADi functions keep
    per-call memory: one solve at a time per entry; a busy entry is never waited for)."""

    model: DynamicsModel  # held so that the id in the key stays this model's
    solver: Any
    n_x: int
    n_slack: int
    lock: threading.Lock = field(default_factory=threading.Lock)


def _row_structure(ctx: Context, near: Near) -> tuple[tuple[int, int, int, bool], ...]:
    """(k, i, col, circle) of each active row, in the order of :meth:`_Barriers.rows`."""
    if near.empty:
        return ()
    act = ctx.field.active(near)
    return tuple((int(k) + 1, int(i), int(col),
                  isinstance(ctx.field.local(int(near.idx[col])), Circle))
                 for k, i, col in zip(*np.nonzero(act), strict=True))


def _build_template(ctx: Context, sh: Shooting, kinds: tuple[tuple[int, int, bool], ...],
                    relaxed: bool, wall: float | None) -> _Template:
    """The NLP with parameters p = [S_0; xref; w; R; u_prev; gamma; rho_2, rho_1; rows]."""
    import casadi as ca

    H, ns, m = ctx.H, sh.ns, len(kinds)
    U = ca.SX.sym("U", 3 * H)
    S = ca.SX.sym("S", ns * H)
    s0, xref = ca.SX.sym("s0", ns), ca.SX.sym("xref", 6 * H)
    w, R, u_prev = ca.SX.sym("w", 6), ca.SX.sym("R", 3), ca.SX.sym("u_prev", 3)
    gamma, rho = ca.SX.sym("gamma"), ca.SX.sym("rho", 2)
    rp = ca.SX.sym("rows", _N_ROW_PARAMS * m)
    uk = [U[3 * k : 3 * k + 3] for k in range(H)]
    sk = [S[ns * k : ns * (k + 1)] for k in range(H)]
    g: list[Any] = []
    prev: Any = s0
    for k in range(H):
        g.append(sk[k] - sh.step(prev, uk[k]))
        prev = sk[k]
    cost: Any = 0
    up: Any = u_prev
    for k in range(H):
        e = sh.readout(sk[k]) - xref[6 * k : 6 * k + 6]
        cost += ca.dot(w * e, e)
        du = uk[k] - up
        cost += ca.dot(R * du, du)
        up = uk[k]

    def term(k: int, i: int, circle: bool, a: Any, b: Any) -> Any:
        st = sk[k - 1]
        c = st[:2] + rotate_sx(st[2], ca.DM(ctx.field.footprint[i].offset))
        if circle:
            d = c - a
            return ca.sqrt(ca.dot(d, d) + 1e-12) - b
        return ca.dot(a, c) + b

    rows: list[Any] = []
    for r, (k, i, circle) in enumerate(kinds):
        q = rp[_N_ROW_PARAMS * r : _N_ROW_PARAMS * (r + 1)]
        h_prev = q[5] if k == 1 else term(k - 1, i, circle, q[3:5], q[5])
        rows.append(term(k, i, circle, q[0:2], q[2]) - gamma * h_prev)
    x: list[Any] = [U, S]
    n_slack = 0
    if relaxed and m:
        s_var = ca.SX.sym("s", m)
        x.append(s_var)
        cost += rho[0] * ca.dot(s_var, s_var) + rho[1] * ca.sum1(s_var)
        rows = [rows[r] + s_var[r] for r in range(m)]
        n_slack = m
    g.extend(rows)
    opts = dict(_IPOPT_OPTIONS)
    if wall is not None:
        opts["ipopt.max_wall_time"] = wall
    p = ca.vertcat(s0, xref, w, R, u_prev, gamma, rho, rp)
    solver = ca.nlpsol("mpc", "ipopt", {"x": ca.vertcat(*x), "f": cost, "g": ca.vertcat(*g),
                                        "p": p}, opts)
    return _Template(ctx.req.model, solver, int(3 * H + ns * H + n_slack), n_slack)


def _row_params(ctx: Context, near: Near, X_bar: FloatArray,
                struct: tuple[tuple[int, int, int, bool], ...]) -> FloatArray:
    """Per row [a_k, b_k, a_{k-1}, b_{k-1}] (see the module docstring); k - 1 = 0: b = h_0."""
    fld = ctx.field
    out = np.zeros((len(struct), _N_ROW_PARAMS))

    def ab(k: int, i: int, col: int, circle: bool) -> tuple[FloatArray, float]:
        fp = fld.footprint[i]
        if circle:
            obs = fld.local(int(near.idx[col]))
            assert isinstance(obs, Circle)
            return np.asarray(obs.center, dtype=float), obs.radius + fp.radius + fld.margin
        yaw = X_bar[k - 1, 2]
        cy, sy = np.cos(yaw), np.sin(yaw)
        c_bar = X_bar[k - 1, :2] + np.array([cy * fp.offset[0] - sy * fp.offset[1],
                                             sy * fp.offset[0] + cy * fp.offset[1]])
        gk = np.asarray(near.g[k, i, col], dtype=float)
        return gk, float(near.sd[k, i, col]) - float(gk @ c_bar) - fp.radius - fld.margin

    for r, (k, i, col, circle) in enumerate(struct):
        out[r, 0:2], out[r, 2] = ab(k, i, col, circle)
        if k == 1:
            out[r, 5] = float(near.h[0, i, col])
        else:
            out[r, 3:5], out[r, 5] = ab(k - 1, i, col, circle)
    return out.reshape(-1)


def _key(ctx: Context, sh: Shooting, kinds: tuple[tuple[int, int, bool], ...], relaxed: bool,
         wall: float | None) -> tuple[Any, ...]:
    offsets = tuple(tuple(fp.offset) for fp in ctx.field.footprint)
    return (id(ctx.req.model), sh.ns, ctx.H, offsets, relaxed and bool(kinds), kinds, wall)


def _lookup(key: tuple[Any, ...], model: DynamicsModel) -> tuple[_Template | None, bool]:
    """The built NLP for ``key``, or (None, whether this structure was seen before)."""
    with _cache_lock:
        tpl = _cache.get(key)
        if tpl is not None and tpl.model is model:
            _cache.move_to_end(key)
            return tpl, True
        seen = key in _seen
        _seen[key] = None
        _seen.move_to_end(key)
        while len(_seen) > _SEEN_SIZE:
            _seen.popitem(last=False)
        return None, seen


def _store(key: tuple[Any, ...], tpl: _Template) -> None:
    with _cache_lock:
        _cache[key] = tpl
        _cache.move_to_end(key)
        while len(_cache) > _CACHE_SIZE:
            _cache.popitem(last=False)


def clear_cache() -> None:
    """Forget every built NLP (tests and benchmarks measure the build this way)."""
    with _cache_lock:
        _cache.clear()
        _seen.clear()


def nlp_step(ctx: Context, U_bar: FloatArray, X_bar: FloatArray, near: Near, relaxed: bool,
             ws: dict[str, Any]) -> StepOutcome:
    """One IPOPT solve of the paper's NLP, linearising non-circle obstacles around X_bar.

    The NLP comes from the cache of built structures (module docstring); only its parameters
    and the primal start are computed here.
    """
    t_build = time.perf_counter()
    sh = _shooting(ctx, ws)
    struct = _row_structure(ctx, near)
    kinds = tuple((k, i, circle) for k, i, _, circle in struct)
    wall = _wall_limit(ctx.remaining())
    key = _key(ctx, sh, kinds, relaxed, wall)
    tpl, seen = _lookup(key, ctx.req.model)
    # Only a structure that comes back in another MPC call is worth building: the outer
    # iterations of one call often repeat it, and a one-off call would pay the dearer build.
    new_here: set[tuple[Any, ...]] = ws.setdefault("nlp_new_structures", set())
    if not seen:
        new_here.add(key)
    if tpl is None and (not seen or key in new_here):  # the cheaper direct build, not cached
        return nlp_step_rebuild(ctx, U_bar, X_bar, near, relaxed, ws)
    if tpl is None:
        try:
            tpl = _build_template(ctx, sh, kinds, relaxed, wall)
        except RuntimeError:
            return StepOutcome(False, "error")
        _store(key, tpl)
    if not tpl.lock.acquire(blocking=False):  # another thread is solving it: build directly
        return nlp_step_rebuild(ctx, U_bar, X_bar, near, relaxed, ws)
    try:
        params = np.concatenate([
            np.asarray(sh.s0, dtype=float).reshape(-1), ctx.xref.reshape(-1), ctx.w, ctx.R,
            ctx.u_prev, [ctx.field.gamma], [ctx.req.slack_l2, ctx.req.slack_l1],
            _row_params(ctx, near, X_bar, struct)])
        x0 = np.concatenate([U_bar, sh.rollout(U_bar.reshape(ctx.H, 3)).reshape(-1),
                             np.zeros(tpl.n_slack)])
        m = len(struct)
        n_dyn = sh.ns * ctx.H
        lbx = np.concatenate([ctx.lo, np.full(n_dyn, -np.inf), np.zeros(tpl.n_slack)])
        ubx = np.concatenate([ctx.hi, np.full(n_dyn, np.inf), np.full(tpl.n_slack, np.inf)])
        lbg = np.zeros(n_dyn + m)
        ubg = np.concatenate([np.zeros(n_dyn), np.full(m, np.inf)])
        ctx.add_time("build", time.perf_counter() - t_build)
        t_solve = time.perf_counter()
        try:
            res = tpl.solver(x0=x0, p=params, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
            stats = tpl.solver.stats()
        except RuntimeError:
            return StepOutcome(False, "error")
    finally:
        tpl.lock.release()
    return _outcome(ctx, res, stats, time.perf_counter() - t_solve)


def _outcome(ctx: Context, res: dict[str, Any], stats: dict[str, Any], solve_s: float
             ) -> StepOutcome:
    """IPOPT's answer as a step outcome: its status mapped, the first 3H entries of x (the
    commands) clipped to the bounds, usable only when the status is and they are finite."""
    ctx.add_time("solver", solve_s)
    status = _STATUS.get(str(stats.get("return_status")), "error")
    Uo = np.asarray(res["x"]).reshape(-1)[: 3 * ctx.H]
    if status not in _USABLE or not bool(np.all(np.isfinite(Uo))):
        return StepOutcome(False, status, solve_s=solve_s)
    return StepOutcome(True, status, np.clip(Uo, ctx.lo, ctx.hi), solve_s=solve_s)
