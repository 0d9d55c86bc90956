"""One simulated episode end to end: ``koopnav-sim navigate`` (paper section VI-D).

:func:`drive` is the one runner of a simulated episode (place the G1, open a session through
:class:`~sim_client.client.ServiceClient`, run :func:`~sim_client.nav.loop.run_episode`);
:func:`navigate` adds a scenario's start/goal draw, the summary and the output files. The
path-tracking experiment (:mod:`sim_client.experiments.tracking`) drives its loops with
:func:`drive` too.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sim_client.bags import STATE_FIELDS, EpisodeTrace, write_episode
from sim_client.client import ServiceClient
from sim_client.g1 import constants as C
from sim_client.nav.loop import (
    DEFAULT_MAX_ESCAPES,
    ON_RELAXED,
    Episode,
    NavConfig,
    run_episode,
    summarize,
    write_outputs,
)
from sim_client.nav.scenarios import Scenario, load
from sim_client.nav.sim_robot import SimRobot


def drive(sc: Scenario, cfg: NavConfig, server: str, start: tuple[float, float, float],
          goal: tuple[float, float], seed: int = 0, assets: str | None = None,
          body: dict[str, Any] | None = None) -> tuple[Episode, list[dict[str, Any]]]:
    """One episode of the simulated G1 from ``start`` in ``sc``'s walls, through the service at
    ``server``; the loop's result and the robot's 50 Hz tick rows (``SimRobot.rows``).

    ``body``: the session to open instead of the scenario's (see :func:`run_episode`).
    """
    robot = SimRobot(sc, start, seed, assets)
    with ServiceClient(server) as client:
        ep = run_episode(sc, cfg, client, robot, robot, goal, body=body)
    return ep, robot.rows


@dataclass
class NavRun:
    """Inputs of :func:`navigate` (one CLI call)."""

    server: str
    model_id: str
    scenario: str
    seed: int = 0
    out: Path | None = None
    #: a built-in footprint name, or "paper" (the scenario's own)
    footprint: str = C.DEFAULT_FOOTPRINT
    margin: float = C.DEFAULT_MARGIN
    #: body-frame command bounds [vx, vy, wz]; None: the model's robot profile's
    u_min: tuple[float, float, float] | None = None
    u_max: tuple[float, float, float] | None = None
    #: A* clearances beyond the footprint's half width tried first (NavConfig's)
    path_clearance_extra: tuple[float, ...] = C.PATH_CLEARANCE_EXTRA
    solver: str = "daqp"
    #: MPC sub-knots per segment; None: the service's default
    substeps: int | None = None
    replan_hz: float = 10.0
    deadline_s: float = 0.25
    assets: str | None = None
    #: draw start/goal this far from the walls (None: the footprint's half width)
    sample_clearance: float | None = None
    latency: bool = False
    #: write an episode recording (MCAP, :func:`sim_client.bags.write_episode`) to this file
    record: Path | None = None
    #: NavConfig's
    weight_yaw: float | None = None
    slow_distance: float | None = None
    on_relaxed: str = ON_RELAXED[0]
    max_escapes: int = DEFAULT_MAX_ESCAPES


def navigate(run: NavRun) -> dict[str, Any]:
    """One episode end to end: place, open a session, loop, summarize, write ``run.out``."""
    sc = load(run.scenario)
    if run.footprint != "paper":
        sc = sc.with_footprint(run.footprint)
    start, goal = sc.sample(run.seed, run.sample_clearance)
    cfg = NavConfig(model_id=run.model_id, solver=run.solver, margin=run.margin,
                    u_min=run.u_min, u_max=run.u_max,
                    path_clearance_extra=run.path_clearance_extra, replan_hz=run.replan_hz,
                    deadline_s=run.deadline_s, latency=run.latency, substeps=run.substeps,
                    weight_yaw=run.weight_yaw, slow_distance=run.slow_distance,
                    on_relaxed=run.on_relaxed,
                    max_escapes=run.max_escapes)
    ep, rows = drive(sc, cfg, run.server, start, goal, run.seed, run.assets)
    summary = summarize(sc, ep, rows)
    summary.update({"seed": run.seed, "start": [round(v, 3) for v in start],
                    "goal": [round(v, 3) for v in goal], "margin": run.margin,
                    "solver": run.solver, "model_id": run.model_id,
                    "sample_clearance": run.sample_clearance,
                    "config": {k: v for k, v in asdict(cfg).items() if k != "model_id"}})
    if run.out is not None:
        write_outputs(Path(run.out), summary, ep, rows)
    if run.record is not None:
        write_episode(run.record, sim_trace(sc, goal, ep, rows))
    summary["incident_log"] = ep.incidents
    return summary


def sim_trace(sc: Scenario, goal: tuple[float, float], ep: Episode,
              rows: list[dict[str, Any]]) -> EpisodeTrace:
    """What a simulated episode's recording shows: the 50 Hz tick rows (with wall contacts),
    the replans' waypoints and predictions, the scenario's walls and footprint."""
    states = np.array([[r.get(k, 0.0) for k in STATE_FIELDS] for r in rows], dtype=float)
    return EpisodeTrace(obstacles=sc.obstacles, footprint=sc.footprint, goal=goal,
                        states=states.reshape(-1, len(STATE_FIELDS)), plans=ep.plans,
                        wall_height=sc.wall_height)
