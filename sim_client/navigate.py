"""Closed-loop navigation: the G1 in MuJoCo driven by the service's MPC sessions (section VI-D).

The loop (:func:`run_episode`) only sees two small interfaces, so a relay to the physical robot
(issue 7) can reuse it unchanged:

* :class:`StateSource` ``read() -> RobotState``: the planar state now (px, py, yaw in the world
  frame; vx, vy, wz in the body/heading frame; gait phase; simulated or wall time ``t``;
  ``fallen``);
* :class:`CommandSink` ``apply(command, duration_s)``: hold a body-frame [vx, vy, wz] command
  for ``duration_s`` (the simulator steps its physics; a robot relay would send and wait).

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
  with the robot standing.

An episode ends on: goal reached (pelvis within the scenario's goal tolerance of the drawn
goal), fall, time limit, stuck (moved less than 0.1 m in ``stuck_s`` = 5 s), give-up, or
``rejected`` (a 400/422 answer, e.g. no A* path or an unknown model: retrying cannot help).
Success = goal reached within the limit without a fall. Metrics per 50 Hz tick: violation depth
(deepest penetration of a footprint circle into an obstacle, :func:`violation_depth`) and
physical robot-wall contacts (:func:`sim_client.world.wall_contacts`).
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from sim_client import g1_constants as C
from sim_client.client import ServiceError, ServiceUnavailable
from sim_client.scenarios import Scenario, half_width, load, violation_depth

ZERO = (0.0, 0.0, 0.0)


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
    def apply(self, command: tuple[float, float, float], duration_s: float) -> None: ...


# --- the simulated robot ------------------------------------------------------------------------


class SimRobot:
    """The G1 in a scenario's walls: a :class:`StateSource` and :class:`CommandSink` at once.

    Records one row per 50 Hz policy tick (state, command, violation depth, wall contacts) in
    :attr:`rows`. ``t`` counts from the end of the settle (the robot starts from the default
    pose slightly above the floor and is left ``settle_s`` with zero command to land).
    """

    def __init__(self, scenario: Scenario, start: tuple[float, float, float], seed: int = 0,
                 assets_dir: str | os.PathLike[str] | None = None, settle_s: float = 1.0
                 ) -> None:
        from sim_client.sim import G1BatchSim
        from sim_client.world import build_model, wall_geoms

        model = build_model(scenario.obstacles, assets_dir, scenario.wall_height)
        self.sim = G1BatchSim(1, assets_dir, model=model, init_noise=0.02)
        self.walls = wall_geoms(model)
        self.scenario = scenario
        self.sim.reset(0, seed, *start)
        self._t0 = 0
        for _ in range(round(settle_s / C.POLICY_DT)):
            self.sim.step(np.zeros((1, 3)))
        self._t0 = int(self.sim.steps[0])
        self.rows: list[dict[str, float]] = []

    def read(self) -> RobotState:
        r = self.sim.readout()
        return RobotState(t=(int(self.sim.steps[0]) - self._t0) * C.SIM_DT, px=float(r.px[0]),
                          py=float(r.py[0]), yaw=float(r.yaw[0]), vx=float(r.vx[0]),
                          vy=float(r.vy[0]), wz=float(r.wz[0]), phase=float(r.phase[0]),
                          fallen=bool(r.fallen[0]))

    def apply(self, command: tuple[float, float, float], duration_s: float) -> None:
        from sim_client.world import wall_contacts

        cmd = np.asarray([command], dtype=float)
        sc = self.scenario
        for _ in range(max(1, round(duration_s / C.POLICY_DT))):
            self.sim.step(cmd)
            r = self.sim.readout()
            x, y, yaw = float(r.px[0]), float(r.py[0]), float(r.yaw[0])
            self.rows.append({
                "t": (int(self.sim.steps[0]) - self._t0) * C.SIM_DT, "px": x, "py": y,
                "yaw": yaw, "vx": float(r.vx[0]), "vy": float(r.vy[0]), "wz": float(r.wz[0]),
                "cmd_vx": command[0], "cmd_vy": command[1], "cmd_wz": command[2],
                "phase": float(r.phase[0]), "height": float(r.height[0]),
                "violation": violation_depth(sc.footprint, sc.obstacles, x, y, yaw),
                "contacts": wall_contacts(self.sim.model, self.sim.datas[0], self.walls),
                "fallen": int(bool(r.fallen[0])),
            })
            if r.fallen[0]:
                break


# --- the service ----------------------------------------------------------------------------


class SessionClient:
    """The two session calls the loop needs, over HTTP with a per-request deadline.

    (``sim_client.client.ServiceClient`` has no session calls; the same error classes are
    used: :class:`ServiceUnavailable` for transport failures and timeouts, :class:`ServiceError`
    for 4xx/5xx answers.)
    """

    def __init__(self, base_url: str, token: str | None = None) -> None:
        import httpx

        self._httpx = httpx
        if token is None:
            token = (os.environ.get("KOOPNAV_TOKEN") or "").split(",")[0].strip() or None
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.base_url = base_url.rstrip("/")
        self._http = httpx.Client(base_url=self.base_url, headers=headers)

    def close(self) -> None:
        self._http.close()

    def _post(self, path: str, body: dict[str, Any], timeout: float) -> dict[str, Any]:
        httpx = self._httpx
        try:
            resp = self._http.post(path, json=body, timeout=timeout)
        except httpx.TimeoutException as exc:
            raise ServiceUnavailable(f"POST {path} timed out after {timeout:.2f} s") from exc
        except httpx.HTTPError as exc:
            raise ServiceUnavailable(f"cannot reach {self.base_url}: {exc}") from exc
        if resp.is_success:
            return resp.json()
        try:
            detail = resp.json().get("detail") or {}
        except ValueError:
            detail = {}
        if not isinstance(detail, dict):
            detail = {"message": str(detail)}
        raise ServiceError(str(detail.get("message") or resp.text[:200]), resp.status_code,
                           detail.get("code"), detail.get("field"))

    def create(self, body: dict[str, Any], timeout: float = 10.0) -> str:
        return self._post("/v1/sessions", body, timeout)["id"]

    def step(self, session_id: str, state: dict[str, Any], timeout: float) -> dict[str, Any]:
        return self._post(f"/v1/sessions/{session_id}/step", {"state": state}, timeout)

    def delete(self, session_id: str) -> None:
        # Best effort: an idle session expires on the server anyway.
        with contextlib.suppress(self._httpx.HTTPError):
            self._http.delete(f"/v1/sessions/{session_id}", timeout=1.0)


# --- the loop -------------------------------------------------------------------------------


@dataclass
class NavConfig:
    """Settings of one episode (CLI flags of ``koopnav-sim navigate``)."""

    model_id: str
    solver: str = "daqp"
    margin: float = 0.0
    replan_hz: float = 10.0
    deadline_s: float = 0.25
    first_deadline_s: float = 1.0
    backoff_s: tuple[float, float] = (0.1, 1.0)
    give_up_s: float = 3.0
    stuck_s: float = 5.0
    stuck_dist: float = 0.1
    cbf_gamma: float | None = None
    #: latency-faithful simulation: the robot keeps walking on the previous command for as
    #: long as each answer took (wall time), instead of the physics waiting for it
    latency: bool = False


@dataclass
class Episode:
    """What :func:`run_episode` returns: the summary fields plus the logs."""

    summary: dict[str, Any]
    incidents: list[dict[str, Any]] = field(default_factory=list)
    replans: list[dict[str, Any]] = field(default_factory=list)


def session_body(sc: Scenario, cfg: NavConfig, start: tuple[float, float],
                 goal: tuple[float, float]) -> dict[str, Any]:
    """The ``POST /v1/sessions`` body for a scenario (docs/planning.md)."""
    # A* clearance: the footprint's half *width*, not its circumscribed radius (the robot moves
    # along the path heading, and the measured footprint is long: 0.45 m circumscribed would
    # close the 70 cm corridors to the planner), and without the margin: the path is only a
    # reference, the MPC enforces the margin, and a margin on the path would close the 46 cm
    # corridor to the planner (0.23 m clearance in a 0.23 m half-gap).
    return {
        "model_id": cfg.model_id, "bounds": list(sc.bounds), "obstacles": sc.obstacles,
        "goal": list(goal), "footprint": sc.footprint, "horizon": sc.horizon,
        "solver": cfg.solver, "cbf_gamma": cfg.cbf_gamma, "speed": sc.speed,
        "start": list(start), "clearance": half_width(sc.footprint), "margin": cfg.margin,
        "goal_tolerance": sc.goal_tolerance,
    }


def run_episode(sc: Scenario, cfg: NavConfig, client: SessionClient, source: StateSource,
                sink: CommandSink, goal: tuple[float, float],
                body: dict[str, Any] | None = None,
                clock: Callable[[], float] = time.perf_counter) -> Episode:
    """Drive the robot to ``goal`` through the service (see the module docstring).

    ``body``: the session to open instead of :func:`session_body`'s. With a ``path`` in it
    (path tracking) the goal is the service's ``goal_reached`` (the path's end on its last
    segment: a closed loop ends where it starts), not the distance to ``goal``. ``clock``
    (wall seconds) times each round trip.
    """
    given_path = body is not None and body.get("path") is not None
    service_goal = False
    period = 1.0 / cfg.replan_hz
    incidents: list[dict[str, Any]] = []
    replans: list[dict[str, Any]] = []
    cmd = ZERO
    session: str | None = None
    first_step = True
    next_try = 0.0
    backoff = cfg.backoff_s[0]
    last_ok = 0.0  # robot time of the last answer of the service (any status)
    outcome = "time_limit"
    history: list[tuple[float, float, float]] = []

    def incident(t: float, kind: str, message: str) -> None:
        incidents.append({"t": round(t, 3), "kind": kind, "message": message,
                          "action": "zero velocity (stand)"})

    # Bounded: every pass advances the robot's time by one period, and the loop ends at the
    # scenario's time limit at the latest.
    for _ in range(math.ceil(sc.time_limit_s / period) + 2):
        s = source.read()
        history.append((s.t, s.px, s.py))
        if s.fallen:
            outcome = "fell"
            break
        arrived = service_goal if given_path else \
            math.hypot(s.px - goal[0], s.py - goal[1]) <= sc.goal_tolerance
        if arrived:
            outcome = "goal_reached"
            break
        if s.t >= sc.time_limit_s - 1e-9:
            break
        past = [h for h in history if h[0] <= s.t - cfg.stuck_s]
        if past and math.hypot(s.px - past[-1][1], s.py - past[-1][2]) < cfg.stuck_dist:
            outcome = "stuck"
            break
        if s.t - last_ok >= cfg.give_up_s:
            outcome = "service_unavailable"
            incident(s.t, "give_up", f"no usable answer for {s.t - last_ok:.1f} s; stopping")
            break
        spent = 0.0  # robot time already simulated in this pass (latency mode)
        if s.t + 1e-9 >= next_try:
            held = cmd
            try:
                if session is None:
                    session = client.create(
                        body if body is not None else session_body(sc, cfg, (s.px, s.py), goal))
                    first_step = True
                t0 = clock()
                deadline = max(cfg.deadline_s, cfg.first_deadline_s) if first_step \
                    else cfg.deadline_s
                resp = client.step(session, s.as_service_state(), deadline)
                rtt = (clock() - t0) * 1e3
                if cfg.latency and not first_step:
                    # A real robot walks on while the service computes: the old command stays
                    # in force for the round trip (the first answer is awaited standing).
                    spent = round(rtt / 1e3 / C.POLICY_DT) * C.POLICY_DT  # whole ticks
                    if spent > 0:
                        sink.apply(held, spent)
                first_step = False
                last_ok = s.t
                replans.append({"t": round(s.t, 3), "status": resp["status"],
                                "solve_ms": resp.get("solve_ms"), "rtt_ms": rtt,
                                "min_clearance": resp.get("min_clearance"),
                                "path_remaining": resp.get("path_remaining")})
                service_goal = bool(resp.get("goal_reached"))
                if resp["status"] == "optimal" and resp.get("commands"):
                    cmd = tuple(map(float, resp["commands"][0]))  # type: ignore[assignment]
                    backoff = cfg.backoff_s[0]
                else:
                    if cmd != ZERO or not incidents or incidents[-1]["kind"] != "status":
                        incident(s.t, "status", f"MPC status {resp['status']!r} "
                                 f"(violation {resp.get('violation')}); standing until the next "
                                 "optimal answer")
                    # Keep replanning at the normal rate: standing usually restores
                    # feasibility, and a non-optimal answer still proves the service is up.
                    cmd = ZERO
            except ServiceUnavailable as exc:
                incident(s.t, "unavailable", str(exc))
                cmd = ZERO
                next_try = s.t + backoff
                backoff = min(2 * backoff, cfg.backoff_s[1])
            except ServiceError as exc:
                incident(s.t, "error", f"HTTP {exc.status} {exc.code}: {exc.message}")
                cmd = ZERO
                if exc.status == 404:
                    session = None  # the service lost it (restart/expiry): re-create it
                elif exc.status in (400, 422):
                    # The request itself is wrong (no path, bad model id): retrying cannot help.
                    outcome = "rejected"
                    break
                next_try = s.t + backoff
                backoff = min(2 * backoff, cfg.backoff_s[1])
        if period - spent > 1e-9:
            sink.apply(cmd, period - spent)
    if session is not None:
        client.delete(session)
    final = source.read()
    return Episode(summary={"outcome": outcome, "t_end": round(final.t, 3)},
                   incidents=incidents, replans=replans)


def _pct(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 3) if values else None


def summarize(sc: Scenario, ep: Episode, rows: list[dict[str, float]]) -> dict[str, Any]:
    """The issue's summary JSON (plus context) from the loop's result and the tick rows."""
    viol = [r["violation"] for r in rows] or [0.0]
    contacts = sum(1 for r in rows if r["contacts"] > 0)
    fell = ep.summary["outcome"] == "fell" or any(r["fallen"] for r in rows)
    success = ep.summary["outcome"] == "goal_reached" and not fell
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


@dataclass
class NavRun:
    """Inputs of :func:`navigate` (one CLI call)."""

    server: str
    model_id: str
    scenario: str
    seed: int = 0
    out: Path | None = None
    footprint: str = "paper"
    margin: float = 0.0
    solver: str = "daqp"
    replan_hz: float = 10.0
    deadline_s: float = 0.25
    assets: str | None = None
    #: draw start/goal this far from the walls (None: the footprint's half width)
    sample_clearance: float | None = None
    latency: bool = False


def navigate(run: NavRun) -> dict[str, Any]:
    """One episode end to end: place, open a session, loop, summarize, write ``run.out``."""
    sc = load(run.scenario)
    if run.footprint != "paper":
        sc = sc.with_footprint(run.footprint)
    start, goal = sc.sample(run.seed, run.sample_clearance)
    cfg = NavConfig(model_id=run.model_id, solver=run.solver, margin=run.margin,
                    replan_hz=run.replan_hz, deadline_s=run.deadline_s, latency=run.latency)
    robot = SimRobot(sc, start, run.seed, run.assets)
    client = SessionClient(run.server)
    try:
        ep = run_episode(sc, cfg, client, robot, robot, goal)
    finally:
        client.close()
    summary = summarize(sc, ep, robot.rows)
    summary.update({"seed": run.seed, "start": [round(v, 3) for v in start],
                    "goal": [round(v, 3) for v in goal], "margin": run.margin,
                    "solver": run.solver, "model_id": run.model_id,
                    "sample_clearance": run.sample_clearance,
                    "config": {k: v for k, v in asdict(cfg).items() if k != "model_id"}})
    if run.out is not None:
        write_outputs(Path(run.out), summary, ep, robot.rows)
    summary["incident_log"] = ep.incidents
    return summary
