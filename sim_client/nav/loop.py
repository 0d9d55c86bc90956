"""The closed navigation loop: a robot driven by the service's MPC sessions (section VI-D).

The loop (:func:`run_episode`) only sees three small interfaces, so the simulator
(:class:`sim_client.nav.sim_robot.SimRobot`) and the physical-robot relay
(:mod:`sim_client.relay`) use it unchanged; this module imports neither mujoco nor torch:

* :class:`StateSource` ``read() -> RobotState``: the planar state now (px, py, yaw in the world
  frame; vx, vy, wz in the body/heading frame; gait phase; simulated or wall time ``t``;
  ``fallen``);
* :class:`CommandSink` ``apply(command, duration_s)``: hold a body-frame [vx, vy, wz] command
  for ``duration_s`` (the simulator steps its physics; a robot relay sends and waits);
* :class:`SessionAPI`: the three session calls of :class:`sim_client.client.ServiceClient`.

Every replanning period (``1 / replan_hz``, default 0.1 s, while the model's step is 0.5 s) it
reads the state, POSTs it to ``/v1/sessions/{id}/step`` and holds the first returned command
until the next replan (receding horizon, section IV-B). Time is the robot's: in simulation the
physics waits for the answer, so a slow answer costs wall time, not simulated time. With
``latency`` (``--latency``) the simulation is latency-faithful instead: the robot walks on the
previous command for as long as each answer took (its wall-clock round trip, in whole 20 ms
ticks), then the new command holds for the rest of the period; an answer slower than the period
is followed at once by the next request. That is what a real robot would see of a slow solver.
(A request that fails still stops the robot at once in this mode, as in the default one.)

Client-side safety (the robot must never keep walking on a stale plan):

* every request has a deadline (``deadline_s``, default 0.25 s; the first step of a session
  gets at least 1 s because the service builds its solver then, measured ~0.25 s);
* on a timeout, a transport or HTTP error, or a status other than ``optimal``, the command
  becomes zero at once (the policy stands the robot) and an incident is logged with the robot's
  time; errors are retried with exponential backoff (0.1 s doubling to 1 s, robot time); a
  session the service no longer knows (404, e.g. after a restart) is re-created from the
  current position;
* after ``give_up_s`` (3 s) without a usable answer the episode ends ("service_unavailable")
  with the robot standing;
* while the service fails, the robot's time does not run ahead of the wall clock (the loop
  sleeps the difference before each retry and before giving up). Why: a simulator stands the
  robot many times faster than real time, while a stalled service recovers in wall time. Without
  this a simulated episode retried on the robot's clock and gave up after ~1.5 s of wall time, on
  a stall that a physical robot (whose time is the wall clock) would have waited out; with it the
  retries and the give-up happen when they would on the robot. In the relay the robot's time is
  the wall clock, so it never sleeps.

An episode ends on: goal reached (pelvis within the scenario's goal tolerance of the drawn
goal), fall, time limit, stuck (moved less than 0.1 m in ``stuck_s`` = 5 s), give-up, or
``rejected`` (a 400/422 answer, e.g. no A* path or an unknown model: retrying cannot help).
Success = goal reached within the limit without a fall. Metrics per 50 Hz tick: violation depth
(deepest penetration of a footprint circle into an obstacle,
:func:`sim_client.nav.scenarios.violation_depth`) and physical robot-wall contacts
(:func:`sim_client.g1.world.wall_contacts`), recorded by the state source.
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from sim_client.client import ServiceError, ServiceUnavailable
from sim_client.g1 import constants as C
from sim_client.nav.scenarios import Scenario, clearance, half_width

Command = tuple[float, float, float]
ZERO: Command = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class RobotState:
    """What the loop reads each replan: the service's state plus time and a fall flag."""

    t: float
    px: float
    py: float
    yaw: float
    vx: float
    vy: float
    wz: float
    phase: float | None
    fallen: bool = False

    def as_service_state(self) -> dict[str, float | None]:
        return {"px": self.px, "py": self.py, "yaw": self.yaw, "vx": self.vx, "vy": self.vy,
                "wz": self.wz, "phase": self.phase}


class StateSource(Protocol):
    def read(self) -> RobotState: ...


class CommandSink(Protocol):
    def apply(self, command: Command, duration_s: float) -> None: ...


class SessionAPI(Protocol):
    """The session calls the loop makes (:class:`sim_client.client.ServiceClient` has them);
    failures raise :class:`ServiceUnavailable` (transport, timeout) or :class:`ServiceError`
    (an HTTP error answer)."""

    def create_session(self, body: dict[str, Any], timeout: float = 10.0) -> str: ...

    def step(self, session_id: str, state: dict[str, float | None],
             timeout: float) -> dict[str, Any]: ...

    def delete_session(self, session_id: str) -> None: ...


#: What the loop does with a ``relaxed`` answer (its predicted footprint misses the margin by
#: ``violation``): "within_margin" follows it when the violation is at most the margin (the
#: predicted body still clears the walls) and stands otherwise; "stand" always stands (the
#: behaviour before issue 13 part E); "follow" always follows it.
ON_RELAXED: tuple[str, ...] = ("within_margin", "stand", "follow")
#: steps out of the margin an episode (NavConfig.max_escapes; every command's default)
DEFAULT_MAX_ESCAPES = 10


@dataclass
class NavConfig:
    """Settings of one episode (CLI flags of ``koopnav-sim navigate``)."""

    model_id: str
    solver: str = "daqp"
    margin: float = C.DEFAULT_MARGIN
    replan_hz: float = 10.0
    deadline_s: float = 0.25
    first_deadline_s: float = 1.0
    backoff_s: tuple[float, float] = (0.1, 1.0)
    give_up_s: float = 3.0
    stuck_s: float = 5.0
    stuck_dist: float = 0.1
    #: recovery (see :meth:`_Loop.no_progress`): after ``recover_s`` without ``progress_dist``
    #: of progress, at most ``max_recoveries`` times an episode: back off ``back_off_m`` (only
    #: where the map leaves the footprint + margin clear) and re-plan from the current pose in
    #: a fresh session (new A* path, no warm start); 0 recoveries restores the old behaviour
    recover_s: float = 2.0
    progress_dist: float = 0.1
    max_recoveries: int = 3
    back_off_m: float = 0.15
    back_off_speed: float = 0.2
    #: each recovery's session follows the path at this fraction of the previous session's
    #: reference speed (a generated map's 0.4 m/s -> 0.3 -> 0.225 m/s; 1: unchanged). Why: the
    #: reference runs along the path at that speed, so at a sharp bend its later knots lie past
    #: the corner and the MPC presses the footprint against the wall towards them (an optimal
    #: plan that does not move: maze_0079); a slower reference keeps the knots on this side of
    #: the bend (docs/navigation.md, "Recovering at a bend")
    recovery_speed_factor: float = 0.75
    #: escape (see :meth:`_Loop.escape`): a relaxed answer the loop does not follow while the
    #: footprint is inside its margin steps ``escape_m`` at ``escape_speed`` the way the
    #: clearance grows most, at most ``max_escapes`` times an episode; 0 escapes: stand there
    max_escapes: int = DEFAULT_MAX_ESCAPES
    escape_m: float = 0.08
    escape_speed: float = 0.15
    cbf_gamma: float | None = None
    #: MPC sub-knots per segment (the sessions API's ``substeps``); None: the service's default
    substeps: int | None = None
    #: A* clearances beyond the footprint's half width tried first (see :meth:`_Loop.open`);
    #: () plans at the half width only (the behaviour before issue 13 part C)
    path_clearance_extra: tuple[float, ...] = C.PATH_CLEARANCE_EXTRA
    #: body-frame command bounds [vx, vy, wz] sent with the session; None: the model's robot
    #: profile's (the service's built-in g1: C.G1_COMMAND_BOUNDS)
    u_min: tuple[float, float, float] | None = None
    u_max: tuple[float, float, float] | None = None
    #: latency-faithful simulation: the robot keeps walking on the previous command for as
    #: long as each answer took (wall time), instead of the physics waiting for it
    latency: bool = False
    #: the MPC's heading weight sent with the session; None: the service's default
    #: (``service.robot.DEFAULT_WEIGHT_YAW``)
    weight_yaw: float | None = None
    #: the MPC's speed limit near the walls (m) sent with the session; None: the service's
    #: default (``service.robot.DEFAULT_SLOW_DISTANCE``)
    slow_distance: float | None = None
    #: what a ``relaxed`` answer does (see :meth:`_Loop.take_answer`): one of
    #: :data:`ON_RELAXED`
    on_relaxed: str = ON_RELAXED[0]

    def __post_init__(self) -> None:
        if self.on_relaxed not in ON_RELAXED:
            raise ValueError(f"on_relaxed must be one of {', '.join(ON_RELAXED)}, "
                             f"got {self.on_relaxed!r}")
        if self.max_escapes < 0:
            raise ValueError(f"max_escapes must be >= 0, got {self.max_escapes}")


@dataclass
class Episode:
    """What :func:`run_episode` returns: the summary fields plus the logs."""

    summary: dict[str, Any]
    incidents: list[dict[str, Any]] = field(default_factory=list)
    replans: list[dict[str, Any]] = field(default_factory=list)
    #: per replan: robot time, the session's waypoints and the MPC's predicted [x, y, yaw]
    #: (what an episode recording shows, :mod:`sim_client.bags`)
    plans: list[dict[str, Any]] = field(default_factory=list)
    #: per pass of the loop: the state read (t, px, py, yaw, vx, vy, wz, phase or NaN) and the
    #: command then held (cmd_vx, cmd_vy, cmd_wz), as rows of :data:`TRACE_FIELDS`
    trace: list[tuple[float, ...]] = field(default_factory=list)


TRACE_FIELDS = ("t", "px", "py", "yaw", "vx", "vy", "wz", "phase", "cmd_vx", "cmd_vy", "cmd_wz")


def session_body(sc: Scenario, cfg: NavConfig, start: tuple[float, float],
                 goal: tuple[float, float], extra: float = 0.0,
                 speed: float | None = None) -> dict[str, Any]:
    """The ``POST /v1/sessions`` body for a scenario (docs/planning.md); the A* clearance is
    the footprint's half width plus ``extra``, the reference speed ``speed`` (default the
    scenario's)."""
    # A* clearance: the footprint's half *width*, not its circumscribed radius (the robot moves
    # along the path heading, and the measured footprint is long: 0.45 m circumscribed would
    # close the 70 cm corridors to the planner), and without the margin: the path is only a
    # reference, the MPC enforces the margin, and a margin on the path would close the 46 cm
    # corridor to the planner (0.23 m clearance in a 0.23 m half-gap).
    body: dict[str, Any] = {
        "model_id": cfg.model_id, "bounds": list(sc.bounds), "obstacles": sc.obstacles,
        "goal": list(goal), "footprint": sc.footprint, "horizon": sc.horizon,
        "solver": cfg.solver, "cbf_gamma": cfg.cbf_gamma,
        "speed": sc.speed if speed is None else speed,
        "start": list(start), "clearance": half_width(sc.footprint) + extra, "margin": cfg.margin,
        "goal_tolerance": sc.goal_tolerance,
    }
    # Command bounds only when given: left out, the service uses the model's robot profile.
    if cfg.substeps is not None:
        body["substeps"] = cfg.substeps
    if cfg.weight_yaw is not None:
        body["weight_yaw"] = cfg.weight_yaw
    if cfg.slow_distance is not None:
        body["slow_distance"] = cfg.slow_distance
    if cfg.u_min is not None:
        body["u_min"] = list(cfg.u_min)
    if cfg.u_max is not None:
        body["u_max"] = list(cfg.u_max)
    return body


class _Loop:
    """The state :func:`run_episode` keeps between replans, and its named steps."""

    def __init__(self, sc: Scenario, cfg: NavConfig, client: SessionAPI, sink: CommandSink,
                 goal: tuple[float, float], body: dict[str, Any] | None,
                 clock: Callable[[], float], sleep: Callable[[float], None]) -> None:
        self.sc, self.cfg, self.client, self.sink = sc, cfg, client, sink
        self.goal, self.body, self.clock, self.sleep = goal, body, clock, sleep
        #: with a given path the goal is the service's ``goal_reached``
        self.given_path = body is not None and body.get("path") is not None
        self.service_goal = False
        self.incidents: list[dict[str, Any]] = []
        self.replans: list[dict[str, Any]] = []
        self.plans: list[dict[str, Any]] = []
        self.trace: list[tuple[float, ...]] = []
        self.history: list[tuple[float, float, float]] = []
        self.cmd = ZERO
        self.session: str | None = None
        #: the A* clearance of the last session opened (None: a given ``body``)
        self.path_clearance: float | None = None
        self.first_step = True
        self.next_try = 0.0
        self.backoff = cfg.backoff_s[0]
        self.last_ok = 0.0  # robot time of the last answer of the service (any status)
        self.last_ok_wall = clock()  # and its wall-clock time (see keep_pace)
        self.spent = 0.0  # robot time already simulated in this pass (latency mode)
        self.recoveries = 0
        self.failing = False  # the last request failed (transport or HTTP error)
        self.recovered_at = -math.inf  # robot time the last recovery ended
        self.escapes = 0
        self.t0 = math.inf  # robot time of the first state read
        #: (robot time, path_remaining) of every answer since the last recovery
        self.remaining: list[tuple[float, float]] = []

    def incident(self, t: float, kind: str, message: str) -> None:
        self.incidents.append({"t": round(t, 3), "kind": kind, "message": message,
                               "action": "zero velocity (stand)"})

    # --- ending the episode (checked in this order at every replan) ---------------------------

    def end(self, s: RobotState) -> str | None:
        """The outcome when the episode ends in state ``s``, else ``None``."""
        if s.fallen:
            return "fell"
        if self.arrived(s):
            return "goal_reached"
        if s.t >= self.sc.time_limit_s - 1e-9:
            return "time_limit"
        if self.stuck(s):
            return "stuck"
        if self.no_progress(s):
            self.recover(s)
        if s.t - self.last_ok >= self.cfg.give_up_s:
            self.keep_pace(s)
            self.incident(s.t, "give_up",
                          f"no usable answer for {s.t - self.last_ok:.1f} s; stopping")
            return "service_unavailable"
        return None

    def arrived(self, s: RobotState) -> bool:
        if self.given_path:
            return self.service_goal
        return math.hypot(s.px - self.goal[0], s.py - self.goal[1]) <= self.sc.goal_tolerance

    def stuck(self, s: RobotState) -> bool:
        """Moved less than ``stuck_dist`` since ``stuck_s`` ago (robot time)."""
        past = [h for h in self.history if h[0] <= s.t - self.cfg.stuck_s]
        return bool(past) and math.hypot(s.px - past[-1][1],
                                         s.py - past[-1][2]) < self.cfg.stuck_dist

    # --- recovery -----------------------------------------------------------------------------

    def no_progress(self, s: RobotState) -> bool:
        """No ``progress_dist`` of progress in the last ``recover_s`` (robot time), recoveries
        left. Progress is the service's ``path_remaining`` (arc length to the goal along the
        A* path) going down: it also catches a robot that oscillates at an entrance without
        moving on, which the distance moved does not; before any answer, the distance moved.
        Off for a client-given path (tracking: no walls, and the goal is the path's end), and
        while the service is not answering (the robot stands on the failure rules instead:
        backing off blind on a stale plan is no recovery)."""
        if self.body is not None or self.recoveries >= self.cfg.max_recoveries:
            return False
        if self.failing or s.t - self.last_ok > 2.0 / self.cfg.replan_hz + 1e-9:
            return False
        since = max(self.recovered_at, self.t0)
        if s.t - since < self.cfg.recover_s - 1e-9:
            return False
        window = [r for r in self.remaining if r[0] >= s.t - self.cfg.recover_s - 1e-9]
        past = [r for r in self.remaining if r[0] < s.t - self.cfg.recover_s - 1e-9]
        if past and window:
            return min(r[1] for r in window) > past[-1][1] - self.cfg.progress_dist
        old = [h for h in self.history if h[0] <= s.t - self.cfg.recover_s + 1e-9]
        return bool(old) and math.hypot(s.px - old[-1][1],
                                        s.py - old[-1][2]) < self.cfg.progress_dist

    def back_off_clear(self, s: RobotState) -> bool:
        """Whether backing off ``back_off_m`` straight behind keeps every footprint circle
        ``margin`` clear of every obstacle of the map (checked every 2 cm along the way)."""
        steps = max(2, math.ceil(self.cfg.back_off_m / 0.02) + 1)
        c, sn = math.cos(s.yaw), math.sin(s.yaw)
        for d in np.linspace(0.0, self.cfg.back_off_m, steps)[1:]:
            x, y = s.px - d * c, s.py - d * sn
            if clearance(self.sc.footprint, self.sc.obstacles, x, y, s.yaw) < self.cfg.margin:
                return False
        return True

    @property
    def speed(self) -> float:
        """The reference speed of the next session: the scenario's, times
        ``recovery_speed_factor`` per recovery so far (see :meth:`recover`)."""
        return self.sc.speed * self.cfg.recovery_speed_factor ** self.recoveries

    def recover(self, s: RobotState) -> None:
        """Back off (if the map allows it) and re-plan from here in a fresh session: a new A*
        path from the current pose, no warm start from the solution that got stuck, and a
        reference speed ``recovery_speed_factor`` times the last session's."""
        self.recoveries += 1
        backed = self.cfg.back_off_m > 0 and self.back_off_clear(s)
        dur = self.cfg.back_off_m / self.cfg.back_off_speed if backed else 0.0
        self.incidents.append({
            "t": round(s.t, 3), "kind": "recovery",
            "message": f"no progress for {self.cfg.recover_s:g} s (recovery "
                       f"{self.recoveries}/{self.cfg.max_recoveries})",
            "action": (f"back off {self.cfg.back_off_m:g} m, " if backed else
                       "no room behind to back off, ") + "re-plan from the current pose"
                      + f" at {self.speed:.3g} m/s"})
        if backed:
            self.sink.apply((-self.cfg.back_off_speed, 0.0, 0.0), dur)
        self.cmd = ZERO
        if self.session is not None:
            self.client.delete_session(self.session)
            self.session = None
        self.recovered_at = s.t + dur
        self.remaining.clear()
        self.history.clear()

    # --- one replan ---------------------------------------------------------------------------

    def replan(self, s: RobotState) -> str | None:
        """Ask the service for a command from state ``s``; the outcome when the episode must
        end (``rejected``), else ``None``. Sets :attr:`cmd` and :attr:`spent`."""
        self.spent = 0.0
        held = self.cmd
        self.failing = True
        try:
            resp, rtt = self.request(s)
            self.walk_during_answer(held, rtt)
            self.take_answer(s, resp, rtt)
            self.failing = False
        except ServiceUnavailable as exc:
            self.incident(s.t, "unavailable", str(exc))
            self.cmd = ZERO
            self.retry_later(s)
        except ServiceError as exc:
            self.incident(s.t, "error", f"HTTP {exc.status} {exc.code}: {exc.message}")
            self.cmd = ZERO
            if exc.status == 404:
                self.session = None  # the service lost it (restart/expiry): re-create it
            elif exc.status in (400, 422):
                # The request itself is wrong (no path, bad model id): retrying cannot help.
                return "rejected"
            self.retry_later(s)
        return None

    def request(self, s: RobotState) -> tuple[dict[str, Any], float]:
        """(Open the session if needed and) POST one step; the answer and its round trip (ms)."""
        if self.session is None:
            self.session = self.open(s)
            self.first_step = True
        t0 = self.clock()
        deadline = max(self.cfg.deadline_s, self.cfg.first_deadline_s) if self.first_step \
            else self.cfg.deadline_s
        resp = self.client.step(self.session, s.as_service_state(), deadline)
        return resp, (self.clock() - t0) * 1e3

    def open(self, s: RobotState) -> str:
        """Open the session from the robot's position: ``body`` as given, else the scenario's
        with the widest A* clearance that leaves a path: half width + each of
        ``cfg.path_clearance_extra`` (positive ones, in order), then the half width itself.

        Why: the path is the MPC's reference. At the half width it touches every corner it
        turns around, so the MPC rides its margin through the turns, where the G1's gait is
        widest; a wider path keeps the robot off the walls wherever the map has room, and
        narrow passages (corridor_46) still get the half-width path. Only ``no_path`` answers
        move on to the next clearance; any other error is the caller's.
        """
        if self.body is not None:
            return self.client.create_session(self.body)
        for extra in [e for e in self.cfg.path_clearance_extra if e > 0.0]:
            try:
                body = session_body(self.sc, self.cfg, (s.px, s.py), self.goal, extra,
                                    self.speed)
                sid = self.client.create_session(body)
            except ServiceError as exc:
                if exc.code != "no_path":
                    raise
                continue
            self.path_clearance = body["clearance"]
            return sid
        body = session_body(self.sc, self.cfg, (s.px, s.py), self.goal, speed=self.speed)
        sid = self.client.create_session(body)
        self.path_clearance = body["clearance"]
        return sid

    def walk_during_answer(self, held: Command, rtt_ms: float) -> None:
        """Latency mode: a real robot walks on while the service computes, so the old command
        stays in force for the round trip (the first answer is awaited standing)."""
        if self.cfg.latency and not self.first_step:
            self.spent = round(rtt_ms / 1e3 / C.POLICY_DT) * C.POLICY_DT  # whole ticks
            if self.spent > 0:
                self.sink.apply(held, self.spent)

    def take_answer(self, s: RobotState, resp: dict[str, Any], rtt_ms: float) -> None:
        """Log the answer; its first command if optimal, else stand (and say so once)."""
        self.first_step = False
        self.last_ok, self.last_ok_wall = s.t, self.clock()
        self.replans.append({"t": round(s.t, 3), "status": resp["status"],
                             "solve_ms": resp.get("solve_ms"), "rtt_ms": rtt_ms,
                             "min_clearance": resp.get("min_clearance"),
                             "path_remaining": resp.get("path_remaining")})
        self.plans.append({"t": round(s.t, 3), "waypoints": resp.get("waypoints"),
                           "predicted": resp.get("predicted")})
        self.service_goal = bool(resp.get("goal_reached"))
        if isinstance(resp.get("path_remaining"), int | float):
            self.remaining.append((s.t, float(resp["path_remaining"])))
        if resp.get("commands") and self.follows(resp):
            vx, vy, wz = map(float, resp["commands"][0])
            self.cmd = (vx, vy, wz)
            self.backoff = self.cfg.backoff_s[0]
            return
        held, self.cmd = self.cmd, ZERO
        if self.escape(s, resp):
            return
        if held != ZERO or not self.incidents or self.incidents[-1]["kind"] != "status":
            self.incident(s.t, "status", f"MPC status {resp['status']!r} "
                          f"(violation {resp.get('violation')}); standing until the next "
                          "answer to follow")
        # Keep replanning at the normal rate: standing usually restores feasibility, and a
        # non-optimal answer still proves the service is up.

    def follows(self, resp: dict[str, Any]) -> bool:
        """Whether the loop takes the answer's first command (else it stands): an optimal
        answer always; a relaxed one as ``cfg.on_relaxed`` says; an infeasible one never.

        Why follow a relaxed answer within the margin: ``violation`` is the largest miss of the
        constraints sd - r - margin >= 0 by the predicted footprint, so at most ``margin`` means
        the predicted body still clears the walls (by the CBF's decay condition instead when
        ``cbf_gamma`` is set). Standing is a manoeuvre the MPC never evaluated: a robot walking
        at 0.4 m/s or turning at 0.8 rad/s takes about 0.5 s to stop and drifts on meanwhile.
        Measured on generated maps (docs/navigation.md, "Heading weight, relaxed answers and
        the trust region"): the contact ticks of 21 of the 25 episodes that touched a wall began
        while the robot stood after a relaxed answer; following every relaxed answer
        ("follow") cleared more of those but broke mazes that had passed (0.16 m into a wall):
        a relaxed plan trades violation against tracking."""
        status = resp["status"]
        if status == "optimal":
            return True
        if status != "relaxed" or self.cfg.on_relaxed == "stand":
            return False
        if self.cfg.on_relaxed == "follow":
            return True
        violation = resp.get("violation")
        return isinstance(violation, int | float) and float(violation) <= self.cfg.margin

    def escape(self, s: RobotState, resp: dict[str, Any]) -> bool:
        """Step out of the margin instead of standing in it: whether it did.

        On an answer the loop does not follow (relaxed beyond the margin, or infeasible) while
        the footprint at the current pose is closer than ``margin`` to the map's walls, try the
        8 body-frame directions (every 45 degrees, heading kept) and walk ``escape_m`` at
        ``escape_speed`` along the one whose end clears the walls most, provided no point on
        the way (checked every cm) comes closer to them than the start and the end gains at
        least 5 mm. Why: standing is not still (the policy's gait clock runs on, and the robot
        steps in place). Measured on generated L/Z corridors (issue 13 part E,
        docs/navigation.md): the remaining wall contacts were the hands (0.35 m ahead of the
        pelvis, 0.15 m to the side: the front corners of the footprint) touching a wall
        0.5-1.5 s after the robot stood on such an answer with its footprint already inside the
        margin.
        """
        if self.body is not None or self.escapes >= self.cfg.max_escapes:
            return False
        fp, obs = self.sc.footprint, self.sc.obstacles
        c0 = clearance(fp, obs, s.px, s.py, s.yaw)
        if not c0 < self.cfg.margin:
            return False
        n = max(2, math.ceil(self.cfg.escape_m / 0.01) + 1)
        c, sn = math.cos(s.yaw), math.sin(s.yaw)
        best: tuple[float, float, float] | None = None
        for k in range(8):
            # rounded: the axis directions exactly (a command of 1.8e-17 m/s reads as noise)
            bx, by = round(math.cos(k * math.pi / 4), 6), round(math.sin(k * math.pi / 4), 6)
            wx, wy = c * bx - sn * by, sn * bx + c * by  # the direction in the world frame
            ends = [clearance(fp, obs, s.px + d * wx, s.py + d * wy, s.yaw)
                    for d in np.linspace(0.0, self.cfg.escape_m, n)[1:]]
            if min(ends) >= c0 - 1e-9 and ends[-1] >= c0 + 0.005 and (
                    best is None or ends[-1] > best[2]):
                best = (bx, by, ends[-1])
        if best is None:
            return False
        self.escapes += 1
        v = self.cfg.escape_speed
        self.incidents.append({
            "t": round(s.t, 3), "kind": "escape",
            "message": f"MPC status {resp['status']!r} (violation {resp.get('violation')}) with "
                       f"the footprint {c0:.3f} m from the walls, inside the margin (escape "
                       f"{self.escapes}/{self.cfg.max_escapes})",
            "action": f"step {self.cfg.escape_m:g} m along body ({best[0]:.2f}, {best[1]:.2f}) "
                      f"to {best[2]:.3f} m, then re-plan"})
        self.sink.apply((v * best[0], v * best[1], 0.0), self.cfg.escape_m / v)
        return True

    def keep_pace(self, s: RobotState) -> None:
        """Sleep until the wall time since the service's last answer is at least the robot's
        time since then (see the module docstring: a stall is waited out in wall time)."""
        lag = (s.t - self.last_ok) - (self.clock() - self.last_ok_wall)
        if lag > 0.0:
            self.sleep(lag)

    def retry_later(self, s: RobotState) -> None:
        """Exponential backoff (robot time) before the next request after a failure."""
        self.next_try = s.t + self.backoff
        self.backoff = min(2 * self.backoff, self.cfg.backoff_s[1])


def run_episode(sc: Scenario, cfg: NavConfig, client: SessionAPI, source: StateSource,
                sink: CommandSink, goal: tuple[float, float],
                body: dict[str, Any] | None = None,
                clock: Callable[[], float] = time.perf_counter,
                sleep: Callable[[float], None] = time.sleep) -> Episode:
    """Drive the robot to ``goal`` through the service (see the module docstring).

    ``body``: the session to open instead of :func:`session_body`'s. With a ``path`` in it
    (path tracking) the goal is the service's ``goal_reached`` (the path's end on its last
    segment: a closed loop ends where it starts), not the distance to ``goal``. ``clock``
    (wall seconds) times each round trip and, with ``sleep``, paces the retries while the
    service fails (:meth:`_Loop.keep_pace`).
    """
    loop = _Loop(sc, cfg, client, sink, goal, body, clock, sleep)
    period = 1.0 / cfg.replan_hz
    outcome = "time_limit"
    # Bounded: every pass advances the robot's time by one period, and the loop ends at the
    # scenario's time limit at the latest.
    # (A recovery pass may not advance it: at most max_recoveries of those.)
    for _ in range(math.ceil(sc.time_limit_s / period) + 2 + max(0, cfg.max_recoveries)):
        s = source.read()
        loop.t0 = min(loop.t0, s.t)
        loop.history.append((s.t, s.px, s.py))
        recoveries = loop.recoveries
        end = loop.end(s)
        if end is not None:
            outcome = end
            break
        if loop.recoveries != recoveries:
            continue  # it backed off: read the state again before the next replan
        spent = 0.0
        if s.t + 1e-9 >= loop.next_try:
            if loop.failing:
                loop.keep_pace(s)
            rejected = loop.replan(s)
            if rejected is not None:
                outcome = rejected
                break
            spent = loop.spent
        loop.trace.append((s.t, s.px, s.py, s.yaw, s.vx, s.vy, s.wz,
                           math.nan if s.phase is None else s.phase, *loop.cmd))
        if period - spent > 1e-9:
            sink.apply(loop.cmd, period - spent)
    if loop.session is not None:
        client.delete_session(loop.session)
    final = source.read()
    return Episode(summary={"outcome": outcome, "t_end": round(final.t, 3),
                            "recoveries": loop.recoveries, "escapes": loop.escapes,
                            "path_clearance": loop.path_clearance},
                   incidents=loop.incidents, replans=loop.replans, plans=loop.plans,
                   trace=loop.trace)


# --- the episode's summary ----------------------------------------------------------------------


def _pct(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 3) if values else None


def fell_and_succeeded(ep: Episode, rows: list[dict[str, float]]) -> tuple[bool, bool]:
    """(fell, success): a fall ends the episode or shows in a tick row; success is the goal
    reached without a fall."""
    fell = ep.summary["outcome"] == "fell" or any(r["fallen"] for r in rows)
    return fell, ep.summary["outcome"] == "goal_reached" and not fell


def summarize(sc: Scenario, ep: Episode, rows: list[dict[str, float]]) -> dict[str, Any]:
    """An episode's summary JSON (Table II's metrics plus context) from the loop's result and
    the tick rows."""
    viol = [r["violation"] for r in rows] or [0.0]
    contacts = sum(1 for r in rows if r["contacts"] > 0)
    fell, success = fell_and_succeeded(ep, rows)
    solve = [r["solve_ms"] for r in ep.replans if r["solve_ms"] is not None]
    rtt = [r["rtt_ms"] for r in ep.replans]
    return {
        "success": success,
        "time_s": ep.summary["t_end"],
        "mean_violation": round(float(np.mean(viol)), 5),
        "max_violation": round(float(np.max(viol)), 5),
        "contacts": contacts,
        "fell": fell,
        "solve_ms_p50": _pct(solve, 50),
        "solve_ms_p99": _pct(solve, 99),
        "collision_free_success": success and contacts == 0,
        "outcome": ep.summary["outcome"],
        "incidents": len(ep.incidents),
        "replans": len(ep.replans),
        "rtt_ms_p50": _pct(rtt, 50),
        "rtt_ms_p99": _pct(rtt, 99),
        "scenario": sc.name,
        "footprint": sc.footprint_name,
        #: recoveries from no progress (back off, re-plan); ``stuck``: the outcome was stuck
        "recoveries": int(ep.summary.get("recoveries", 0)),
        #: steps out of the margin on refused relaxed answers (:meth:`_Loop.escape`)
        "escapes": int(ep.summary.get("escapes", 0)),
        "stuck": ep.summary["outcome"] == "stuck",
        #: the A* clearance (m) of the last session (:meth:`_Loop.open`)
        "path_clearance": None if ep.summary.get("path_clearance") is None
        else round(float(ep.summary["path_clearance"]), 4),
    }


def write_outputs(out: Path, summary: dict[str, Any], ep: Episode,
                  rows: list[dict[str, float]]) -> None:
    """``summary.json`` (summary + incidents), ``trajectory.csv`` (50 Hz), ``replans.csv``.

    The summary is written last and atomically (temp + rename): its presence marks a complete
    episode, which ``bench-nav`` relies on to resume.
    """
    out.mkdir(parents=True, exist_ok=True)
    for name, table in (("trajectory.csv", rows), ("replans.csv", ep.replans)):
        with (out / name).open("w", newline="") as fh:
            if table:
                w = csv.DictWriter(fh, fieldnames=list(table[0]))
                w.writeheader()
                w.writerows(table)
    tmp = out / "summary.json.tmp"
    tmp.write_text(json.dumps({**summary, "incident_log": ep.incidents}, indent=1) + "\n")
    os.replace(tmp, out / "summary.json")
