"""MPC sessions: plan once, then a robot sends only its state each tick.

A session holds everything the controller needs besides the state: the model, the obstacles,
the footprint, the waypoints to the goal (from A*, or a ``path`` given by the client, e.g. the
square and circle of the tracking benchmark, paper Fig. 6), and the previous solution (warm
start) and applied command (the first difference of the command-rate cost). ``step(state)``:

1. plans with A* from the state's position if the session has neither ``start`` nor ``path``;
2. drops the waypoints already passed: the reference starts at the path segment nearest to the
   robot, searched forward from the last one only and within a look-ahead window (the arc
   length the horizon can cover plus ``LOOKAHEAD_M``), so a path that doubles back on itself or
   passes the same place again (three laps of a loop) cannot make the robot skip ahead;
3. solves the MPC on the window and keeps its commands (shifted one step) as the next warm
   start and the first command as ``last_command``.

The goal is reached within ``goal_tolerance`` of it; for a client's ``path``, only on the path's
last segment: a closed loop ends where it starts, and must be driven round first.

Pure Python + numpy, no fastapi/pydantic, no I/O. Thread-safe: one lock guards the table, and
each session has its own lock so that two steps of one session never interleave (the warm start
and last command must follow the order commands are applied in) while different sessions step
in parallel. Idle sessions are swept lazily on every access, so there is no background thread.

This is the single-machine table. :class:`service.cluster.sessions.RedisSessions` keeps the same
:class:`Session` objects in Redis for a cluster of replicas; both run one control tick with
:meth:`SessionManager.advance`, and fields marked :data:`TRANSIENT` (a lock, the model object)
are the ones a serialised session does not carry.
"""

from __future__ import annotations

import math
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from service.arrays import FloatArray
from service.errors import KoopnavError, LimitExceeded, NotFound, PlanningError, SolverError
from service.geometry import Obstacle
from service.koopman.models import DynamicsModel
from service.mpc.controller import solve_mpc
from service.mpc.problem import (
    DEFAULT_FOOTPRINT,
    DEFAULT_SOLVER,
    DEFAULT_SUBSTEPS,
    FootprintCircle,
    MPCRequest,
    MPCResult,
)
from service.mpc.solvers import get_solver
from service.planning import plan_path
from service.robot import (
    DEFAULT_MARGIN,
    DEFAULT_SLOW_DISTANCE,
    DEFAULT_SLOW_FLOOR,
    DEFAULT_WEIGHT_YAW,
    PATH_CLEARANCE_EXTRA,
)

if TYPE_CHECKING:
    from service.solve_pool import SolvePool

__all__ = ["LOOP_STEP_S", "POOL_LOAD", "TRANSIENT", "Session", "SessionConfig", "SessionManager",
           "StepResult", "check_solver", "new_session_id", "run_mpc", "timed_solve"]

#: arc length (m) of path kept beyond what the horizon can cover at the nominal speed
LOOKAHEAD_M = 1.0
#: dataclass field metadata: not serialised with the object that holds it, supplied again
#: when it is read back (service.cluster.codec): state of one process (a lock, a loaded model)
#: and a session's config, which Redis keeps once under its own key (it never changes)
TRANSIENT = {"transient": True}
#: a session whose last control tick took longer than this (s) steps in a worker thread, not on
#: the event loop (SessionManager.try_step_now). 10 ms: 2-4x a step's median on the generated
#: maps (docs/navigation.md, part G), and a step that long pays the hop to a thread and back
#: (under 1 ms measured, issue 16) at under 10 % of its own time
LOOP_STEP_S = 0.01
#: with a solve pool, cheap ticks' solves go to it only while the sessions' solves (wherever
#: they ran) took more than this fraction of a core over the last ~``POOL_TAU_S`` (a decaying
#: sum): a child costs a wake-up on both sides (~0.5 ms of latency per step on an idle machine,
#: issue 16), which pays only when other requests wait for the loop meanwhile; a robot or two
#: at 10 Hz (~1-2 % of a core) keep their solves on the loop
POOL_LOAD = 0.2
#: ... and while at least this many sessions stepped within the last ``POOL_TAU_S``: one
#: session's ticks are sequential (its lock), so with one or two clients stepping in turn the
#: loop has nothing to do while a child solves and the hop is pure latency (+1.1-1.5 ms p50
#: for one client stepping back to back, issue 16)
POOL_MIN_SESSIONS = 3
POOL_TAU_S = 0.5


def run_mpc(req: MPCRequest, *, constants_checked: bool = False) -> MPCResult:
    """``service.mpc.controller.solve_mpc`` with the error contract of the HTTP API
    (``constants_checked`` as there).

    The controller reports infeasibility in ``status`` and bad input as ``KoopnavError``; any
    other exception is a solver failure and becomes ``SolverError`` (503), never a bare 500.
    """
    try:
        return solve_mpc(req, constants_checked=constants_checked)
    except KoopnavError:
        raise
    except Exception as exc:  # a backend blew up: report it as such, leak no internals
        raise SolverError(f"the {req.solver} solver failed: "
                          f"{type(exc).__name__}") from exc


def timed_solve(fields: dict[str, Any], tick: dict[str, Any], *,
                constants_checked: bool = False) -> tuple[MPCResult, float]:
    """:func:`run_mpc` of the request made of a session's constant ``fields``
    (:meth:`SessionManager.static_request`) and one ``tick``'s
    (:meth:`SessionManager.begin_tick`), and its wall time (s): what decides where the session's
    next tick runs. Here and in a solver process (service.solve_pool) alike.
    ``constants_checked``: an earlier tick with the same ``fields`` was solved, so only the
    tick's fields are validated (``controller.TICK_FIELDS``)."""
    t0 = time.perf_counter()
    result = run_mpc(MPCRequest(**fields, **tick), constants_checked=constants_checked)
    return result, time.perf_counter() - t0


@dataclass(frozen=True)
class SessionConfig:
    """What a session is created with (already validated by the caller)."""

    model_id: str
    #: loaded from ``model_id`` (a replica's model cache), so not serialised
    model: DynamicsModel = field(metadata=TRANSIENT)
    #: None only with ``path`` (nothing to plan)
    bounds: tuple[float, float, float, float] | None
    goal: tuple[float, float]
    obstacles: tuple[Obstacle, ...] = ()
    footprint: tuple[FootprintCircle, ...] = ()  # () = MPCRequest's default
    #: body-frame command bounds; None = MPCRequest's default
    u_min: tuple[float, float, float] | None = None
    u_max: tuple[float, float, float] | None = None
    horizon: int = 4
    speed: float = 0.4
    cbf_gamma: float | None = None
    #: sub-knots per MPC segment (MPCRequest.substeps)
    substeps: int = DEFAULT_SUBSTEPS
    solver: str = DEFAULT_SOLVER
    margin: float = DEFAULT_MARGIN
    #: MPCRequest.weight_yaw (service.robot.DEFAULT_WEIGHT_YAW)
    weight_yaw: float = DEFAULT_WEIGHT_YAW
    #: MPCRequest.slow_distance / slow_floor (service.robot.DEFAULT_SLOW_*)
    slow_distance: float = DEFAULT_SLOW_DISTANCE
    slow_floor: tuple[float, float, float] = DEFAULT_SLOW_FLOOR
    #: A* inflation; None = the footprint's half width across its heading (max |dy| + r) plus
    #: PATH_CLEARANCE_EXTRA, the first that plans, the half width last (:meth:`plan_clearances`)
    clearance: float | None = None
    resolution: float = 0.05
    goal_tolerance: float = 0.2
    time_budget_s: float | None = None
    #: waypoints given by the client (K >= 2, world): followed as they are, no A*
    path: tuple[tuple[float, float], ...] | None = None

    def plan_clearance(self) -> float:
        """The footprint's half width across its heading (max |dy| + r), or ``clearance``."""
        if self.clearance is not None:
            return self.clearance
        circles = self.footprint or DEFAULT_FOOTPRINT
        return max(abs(fc.offset[1]) + fc.radius for fc in circles)

    def plan_clearances(self) -> tuple[float, ...]:
        """The A* clearances tried in order, the first that plans winning: ``clearance`` when
        given, else the half width + each of :data:`service.robot.PATH_CLEARANCE_EXTRA`, then
        the half width itself (a path off the walls where the map has room, through the
        narrow passages all the same)."""
        if self.clearance is not None:
            return (self.clearance,)
        hw = self.plan_clearance()
        return (*(hw + e for e in PATH_CLEARANCE_EXTRA if e > 0.0), hw)


@dataclass
class Session:
    id: str
    config: SessionConfig = field(metadata=TRANSIENT)
    created: float
    last_access: float
    waypoints: FloatArray | None = None  # (K, 2) world
    length: float | None = None
    #: cumulative arc length (K,) at the waypoints
    arc: FloatArray | None = None
    #: index of the waypoint the current path segment starts at
    progress: int = 0
    warm_start: FloatArray | None = None  # (H, 3)
    last_command: FloatArray = field(default_factory=lambda: np.zeros(3))
    steps: int = 0
    goal_reached: bool = False
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False, metadata=TRANSIENT)
    #: wall seconds the last control tick took (see SessionManager.try_step_now)
    last_step_s: float = field(default=0.0, metadata=TRANSIENT)
    #: a tick of this session was solved in this process: its constant fields passed the
    #: controller's validation, which later ticks then skip (they check the tick's fields)
    constants_checked: bool = field(default=False, repr=False, metadata=TRANSIENT)


@dataclass(frozen=True)
class StepResult:
    result: MPCResult
    goal_reached: bool
    distance_to_goal: float
    waypoints: FloatArray
    #: arc length (m) from the robot's nearest point on the path to the path's end
    path_remaining: float


class SessionManager:
    """In-memory sessions, at most ``max_sessions``, dropped after ``idle_s`` without access."""

    def __init__(
        self,
        max_sessions: int,
        idle_s: float,
        *,
        max_grid_cells: int = 1_000_000,
        max_plan_work: float = 5e7,
        loop_step_s: float = LOOP_STEP_S,
        clock: Callable[[], float] = time.monotonic,
        pool: SolvePool | None = None,
        pool_load: float = POOL_LOAD,
    ) -> None:
        self.max_sessions = max_sessions
        #: child processes for the cheap ticks' solves (:meth:`step_async`); None: in process
        self.pool = pool
        self.pool_load = pool_load
        #: decaying sum (s) of step_async's solve times, and when it was last updated
        #: (time.monotonic; the loop thread only)
        self._solve_sum = 0.0
        self._solve_sum_t = time.monotonic()
        #: when each session last stepped through step_async (pruned every POOL_TAU_S / 2),
        #: and how many did so within POOL_TAU_S at the last count (the loop thread only)
        self._recent: dict[str, float] = {}
        self._recent_t = 0.0
        self._active = 0
        self.idle_s = idle_s
        self.loop_step_s = loop_step_s
        self.max_grid_cells = max_grid_cells
        self.max_plan_work = max_plan_work
        self._clock = clock
        self._sessions: dict[str, Session] = {}
        self._lock = threading.Lock()

    # ------------------------------------------------------------ table

    def __len__(self) -> int:
        with self._lock:
            self._sweep(self._clock())
            return len(self._sessions)

    def _sweep(self, now: float) -> None:
        """Drop idle sessions (caller holds ``self._lock``); a session mid-step is kept."""
        for sid, s in list(self._sessions.items()):
            if now - s.last_access > self.idle_s and not s.lock.locked():
                del self._sessions[sid]
                if self.pool is not None:
                    self.pool.forget(sid)

    def _full_error(self, now: float) -> LimitExceeded:
        soonest = min((s.last_access for s in self._sessions.values()), default=now)
        wait = max(1, math.ceil(soonest + self.idle_s - now))
        return LimitExceeded(
            f"{len(self._sessions)} sessions are open (the cap is {self.max_sessions}); delete "
            "one or retry after an idle one expires",
            retry_after=wait,
        )

    def create(self, config: SessionConfig, start: tuple[float, float] | None = None) -> Session:
        """A new session; plans now when ``start`` is given (``PlanningError`` -> no session).

        The solver name is checked here too (:func:`check_solver`).
        """
        check_solver(config)
        with self._lock:
            now = self._clock()
            self._sweep(now)
            if len(self._sessions) >= self.max_sessions:
                raise self._full_error(now)
        route = self.initial_route(config, start)
        with self._lock:  # planning ran unlocked: check the cap again before inserting
            now = self._clock()
            self._sweep(now)
            if len(self._sessions) >= self.max_sessions:
                raise self._full_error(now)
            session = Session(new_session_id(), config, created=now, last_access=now, **route)
            self._sessions[session.id] = session
        return session

    def initial_route(self, config: SessionConfig, start: tuple[float, float] | None
                      ) -> dict[str, Any]:
        """``waypoints``, ``length`` and ``arc`` of a new session: the client's path, an A*
        path from ``start``, or all None (planned at the first step)."""
        waypoints: FloatArray | None = None
        length: float | None = None
        if config.path is not None:
            waypoints = np.asarray(config.path, dtype=np.float64).reshape(-1, 2)
        elif start is not None:
            waypoints, length = self._plan(config, start)
        arc = None if waypoints is None else _arc(waypoints)
        if arc is not None and length is None:
            length = float(arc[-1])
        return {"waypoints": waypoints, "length": length, "arc": arc}

    def get(self, session_id: str) -> Session:
        with self._lock:
            now = self._clock()
            self._sweep(now)
            s = self._sessions.get(session_id)
            if s is None:
                raise NotFound(f"no session with id {str(session_id)[:80]!r} (it may have "
                               "expired)", field="id")
            s.last_access = now
            return s

    def delete(self, session_id: str) -> None:
        with self._lock:
            self._sweep(self._clock())
            if self._sessions.pop(session_id, None) is None:
                raise NotFound(f"no session with id {str(session_id)[:80]!r}", field="id")
        if self.pool is not None:
            self.pool.forget(session_id)

    # ------------------------------------------------------------ control

    def _plan(self, config: SessionConfig, start: tuple[float, float]) -> tuple[FloatArray, float]:
        assert config.bounds is not None  # the API requires bounds unless a path is given
        # the start is the robot's pose: one closer to a wall than the clearance (a re-plan
        # after the robot came near one) is led away from it first, not refused (issue 13)
        tries = config.plan_clearances()
        for i, c in enumerate(tries):
            try:
                return plan_path(config.bounds, config.obstacles, start, config.goal, c,
                                 config.resolution, max_cells=self.max_grid_cells,
                                 max_work=self.max_plan_work, escape_start=True)
            except PlanningError:
                if i == len(tries) - 1:
                    raise
        raise AssertionError("unreachable: plan_clearances() is never empty")

    def step(self, session_id: str, state: FloatArray) -> StepResult:
        """One control tick from ``state`` (7,: px, py, yaw, vx, vy, wz, phase or nan)."""
        session = self.get(session_id)
        with session.lock:
            return self.advance(session, state)

    def _cheap(self, session: Session) -> bool:
        """A tick that is a bounded QP solve: the path is planned, the solver is no NLP, and
        the session's last tick took at most ``loop_step_s``."""
        return (session.waypoints is not None and session.config.solver != "ipopt"
                and session.last_step_s <= self.loop_step_s)

    def try_step_now(self, session_id: str, state: FloatArray) -> StepResult | None:
        """:meth:`step`, run by the caller right away when it is cheap (:meth:`_cheap`) and the
        session is not mid-step; None otherwise, and then the caller runs :meth:`step` in a
        worker thread.

        For the HTTP route (issue 16): the hop to a worker thread and back cost more than a
        step's QP on the measured machine, so cheap steps run on the event loop. An expensive
        one there answers no other request while it runs (issue 13 part G: 150-540 ms
        slack-relaxed steps in mazes stalled every session); in a worker thread the
        interpreter hands the GIL back to the loop every switch interval (5 ms), so other
        sessions' steps go on. The last tick's time predicts the next one's (the warm start
        and the constraints change little between ticks); a planning step or an IPOPT solve
        always goes to a thread, and a session whose lock is taken is never waited for here."""
        session = self.get(session_id)
        if not self._cheap(session) or not session.lock.acquire(blocking=False):
            return None
        try:
            return self.advance(session, state)
        finally:
            session.lock.release()

    async def step_async(self, session_id: str, state: FloatArray) -> StepResult | None:
        """:meth:`try_step_now` for a coroutine on the event loop: with a :attr:`pool`, a
        cheap tick's solve runs in the session's child process (:mod:`service.solve_pool`)
        while the loop serves other requests; the path bookkeeping before and after it runs
        here, under the session's lock, so ticks stay in order. In process as
        :meth:`try_step_now` does when there is no pool or its child cannot take the solve
        now; None for the caller to run :meth:`step` in a worker thread, as there."""
        pool = self.pool
        if pool is None:
            return self.try_step_now(session_id, state)
        session = self.get(session_id)
        if not self._cheap(session) or not session.lock.acquire(blocking=False):
            return None
        try:
            state = np.asarray(state, dtype=np.float64)
            tick = self.begin_tick(session, state)
            cfg = session.config
            answer = None
            if self._use_pool(session.id):
                answer = await pool.solve(session.id, lambda: (cfg.model_id,
                                                               self.static_request(cfg)), tick)
            if answer is None:
                answer = self._solve_here(session, tick)
            self._note_solve(answer[1])
            return self.end_tick(session, state, answer[0], answer[1])
        finally:
            session.lock.release()

    def _use_pool(self, session_id: str) -> bool:
        """Whether step_async sends this tick's solve to the pool: always with ``pool_load``
        0; else while the solves take ``pool_load`` of a core and at least
        :data:`POOL_MIN_SESSIONS` sessions step."""
        now = time.monotonic()
        self._recent[session_id] = now
        if now - self._recent_t > POOL_TAU_S / 2:
            old = now - POOL_TAU_S
            self._recent = {k: t for k, t in self._recent.items() if t > old}
            self._active = len(self._recent)
            self._recent_t = now
        if self.pool_load == 0.0:
            return True
        return self._active >= POOL_MIN_SESSIONS and self.solve_load() >= self.pool_load

    def solve_load(self) -> float:
        """The fraction of a core :meth:`step_async`'s solves took lately: the sum of their
        times, each weighted by exp(-age / ``POOL_TAU_S``), over ``POOL_TAU_S`` (at a steady
        rate of r solve-seconds per second, r)."""
        return self._decayed_sum(time.monotonic()) / POOL_TAU_S

    def _decayed_sum(self, now: float) -> float:
        return self._solve_sum * math.exp(-(now - self._solve_sum_t) / POOL_TAU_S)

    def _note_solve(self, solve_s: float) -> None:
        now = time.monotonic()
        self._solve_sum = self._decayed_sum(now) + solve_s
        self._solve_sum_t = now

    def advance(self, session: Session, state: FloatArray) -> StepResult:
        """One control tick of ``session`` (mutated in place; the caller serialises ticks of
        one session: its lock here, a compare-and-set in Redis for a cluster)."""
        state = np.asarray(state, dtype=np.float64)
        tick = self.begin_tick(session, state)
        result, solve_s = self._solve_here(session, tick)
        return self.end_tick(session, state, result, solve_s)

    def _solve_here(self, session: Session, tick: dict[str, Any]) -> tuple[MPCResult, float]:
        """:func:`timed_solve` of ``tick`` in this process; the session's constant fields are
        validated on its first solve here only (``Session.constants_checked``)."""
        answer = timed_solve(self.static_request(session.config), tick,
                             constants_checked=session.constants_checked)
        session.constants_checked = True
        return answer

    def begin_tick(self, session: Session, state: FloatArray) -> dict[str, Any]:
        """First half of :meth:`advance`: plans if the session has no path yet, moves the
        progress along the path and returns the fields of this tick's :class:`MPCRequest`
        that change from tick to tick (state, reference window, last command, warm start);
        :meth:`static_request` gives the others."""
        cfg = session.config
        pos = state[:2]
        if session.waypoints is None:
            try:
                session.waypoints, session.length = self._plan(cfg, (pos[0], pos[1]))
            except PlanningError as exc:
                # the start is the robot's reported position: blame the state
                if exc.field == "start":
                    raise PlanningError(exc.message.replace("start", "the state", 1),
                                        field="state") from None
                raise
            session.arc = _arc(session.waypoints)
        wps, arc = session.waypoints, session.arc
        assert arc is not None
        reach = cfg.speed * float(cfg.model.dt) * (cfg.horizon + 1) + LOOKAHEAD_M
        end = _window_end(arc, session.progress, reach)
        session.progress = _advance(wps[:end], session.progress, pos)
        end = _window_end(arc, session.progress, reach)
        tick: dict[str, Any] = {
            "state": state,
            "reference": np.asarray(wps[session.progress:end], dtype=np.float64),
            "last_command": session.last_command.copy(),
        }
        ws = session.warm_start
        if ws is not None and ws.shape == (cfg.horizon, 3):
            tick["warm_start"] = ws
        return tick

    def end_tick(self, session: Session, state: FloatArray, result: MPCResult,
                 solve_s: float) -> StepResult:
        """Second half of :meth:`advance`: keeps the answer's commands (shifted) as the next
        warm start and its first as the last command, and reports progress to the goal.
        ``solve_s``: the wall time of the solve (planning excluded: done once), which decides
        where the next tick runs (:meth:`try_step_now`)."""
        cfg = session.config
        pos = state[:2]
        wps, arc = session.waypoints, session.arc
        assert wps is not None and arc is not None
        session.last_step_s = solve_s
        cmds = np.asarray(result.commands, dtype=np.float64)
        if result.status == "infeasible" or len(cmds) == 0:
            session.warm_start = None  # a stop command is no guess for the next solve
        else:
            session.warm_start = np.vstack([cmds[1:], cmds[-1:]])
        session.last_command = cmds[0].copy() if len(cmds) else np.zeros(3)
        session.steps += 1
        dist = float(np.linalg.norm(pos - np.asarray(cfg.goal)))
        on_last = session.progress >= len(wps) - 2
        remaining = float(arc[-1] - arc[session.progress]
                          - _along(wps[session.progress:session.progress + 2], pos))
        reached = dist <= cfg.goal_tolerance and (cfg.path is None or on_last)
        session.goal_reached = session.goal_reached or reached
        session.last_access = self._clock()
        return StepResult(result, reached, dist, wps, max(0.0, remaining))

    @staticmethod
    def static_request(cfg: SessionConfig) -> dict[str, Any]:
        """The fields of a session's :class:`MPCRequest` that are the same at every tick."""
        kwargs: dict[str, Any] = {
            "model": cfg.model,
            "obstacles": cfg.obstacles,
            "horizon": cfg.horizon,
            "speed": cfg.speed,
            "cbf_gamma": cfg.cbf_gamma,
            "substeps": cfg.substeps,
            "solver": cfg.solver,
            "margin": cfg.margin,
            "weight_yaw": cfg.weight_yaw,
            "slow_distance": cfg.slow_distance,
            "slow_floor": cfg.slow_floor,
            "time_budget_s": cfg.time_budget_s,
        }
        if cfg.footprint:
            kwargs["footprint"] = cfg.footprint
        if cfg.u_min is not None:
            kwargs["u_min"] = np.asarray(cfg.u_min, dtype=np.float64)
        if cfg.u_max is not None:
            kwargs["u_max"] = np.asarray(cfg.u_max, dtype=np.float64)
        return kwargs


def new_session_id() -> str:
    """``ses_`` and 48 random bits."""
    return f"ses_{secrets.token_hex(6)}"


def check_solver(config: SessionConfig) -> None:
    """InvalidInput (field ``solver``, listing the valid names) for an unknown QP backend, so
    that a typo fails the create, not the first step."""
    if config.solver != "ipopt":  # IPOPT is the NLP path, not a registered QP backend
        get_solver(config.solver)


def _arc(wps: FloatArray) -> FloatArray:
    """Cumulative arc length (K,) at the vertices of the polyline ``wps`` (K, 2)."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(wps, axis=0), axis=1))])


def _window_end(arc: FloatArray, start: int, reach: float) -> int:
    """Slice end of the waypoints within ``reach`` of arc length after vertex ``start``, plus
    the first one beyond it (so the window always holds >= 2 points when the path does)."""
    beyond = int(np.searchsorted(arc, arc[start] + reach, side="right"))
    return min(len(arc), max(beyond + 1, start + 2))


def _along(seg: FloatArray, pos: FloatArray) -> float:
    """Arc length of ``pos``'s projection onto the segment ``seg`` (2, 2) from its start."""
    if len(seg) < 2:
        return 0.0
    d = seg[1] - seg[0]
    n2 = float(d @ d)
    if n2 <= 1e-24:
        return 0.0
    return float(np.clip((pos - seg[0]) @ d / n2, 0.0, 1.0)) * math.sqrt(n2)


def _advance(wps: FloatArray, progress: int, pos: FloatArray) -> int:
    """Index of the first waypoint of the segment nearest to ``pos``, at or after ``progress``.

    Never past the last segment, so the reference always keeps the goal (and >= 2 points).
    """
    last = max(0, len(wps) - 2)
    progress = min(progress, last)
    if len(wps) < 2:
        return 0
    a, b = wps[progress:-1], wps[progress + 1:]
    ab = b - a
    t = np.clip(np.sum((pos - a) * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-12),
                0.0, 1.0)
    d = np.linalg.norm(a + t[:, None] * ab - pos, axis=1)
    return progress + int(np.argmin(d))
