"""``koopnav-sim relay``: the shared navigation loop in wall-clock time against a real robot.

Wiring only: build the pose source and the backend, wrap them in a :class:`Watchdog`, run
:func:`sim_client.nav.loop.run_episode` and stop the robot in ``finally`` whatever happened.
"""

from __future__ import annotations

import logging
import sys
from contextlib import ExitStack
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any

from sim_client.bags import loop_trace, write_episode
from sim_client.client import ServiceClient
from sim_client.g1 import constants as C
from sim_client.nav.loop import (
    DEFAULT_MAX_ESCAPES,
    ON_RELAXED,
    Episode,
    NavConfig,
    run_episode,
)
from sim_client.nav.scenarios import load
from sim_client.relay.base import Backend, PoseSource, RelayError
from sim_client.relay.homie import DEFAULT_MEMBER, HomieBackend
from sim_client.relay.mocap import MocapSource
from sim_client.relay.watchdog import DryRunBackend, Limits, Watchdog, stopping_the_robot

if TYPE_CHECKING:
    from sim_client.relay.unitree import DdsDomain

log = logging.getLogger("koopnav.relay")


@dataclass
class RelayRun:
    """Inputs of one relay episode (the CLI flags)."""

    server: str
    model_id: str
    scenario: str
    backend: str = "unitree"  # unitree | homie
    pose: str = "odom"  # odom | mocap
    dry_run: bool = False
    deadline_s: float = 0.3
    request_deadline_s: float = 0.25
    replan_hz: float = 10.0
    limits: Limits = field(default_factory=Limits)
    goal: tuple[float, float] | None = None
    seed: int = 0
    solver: str = "daqp"
    margin: float = C.DEFAULT_MARGIN
    #: a built-in footprint name, or "paper" (the scenario's own); the MPC and the A* clearance
    #: use it, as in the simulator's episodes
    footprint: str = C.DEFAULT_FOOTPRINT
    #: NavConfig's: None, the service's heading weight; what a relaxed answer does
    weight_yaw: float | None = None
    slow_distance: float | None = None
    on_relaxed: str = ON_RELAXED[0]
    #: NavConfig's: steps out of the margin on refused relaxed answers (0: stand instead)
    max_escapes: int = DEFAULT_MAX_ESCAPES
    domain: int = 0
    interface: str | None = None
    peers: list[str] | None = None
    set_fsm: int | None = None
    #: the loco RPC service: "sport" from ai_sport 8.2 on, "loco" before (docs/relay.md)
    service_name: str = "sport"
    #: FSM ids in which velocities may be sent (None: unitree.WALKING_FSM_IDS)
    walking_fsm: tuple[int, ...] | None = None
    #: SetVelocity error answers in a row before the relay gives up
    max_robot_errors: int = 3
    lcm_url: str = "udpm://239.255.76.67:7667?ttl=255"
    height: float = 0.74
    homie_member: str = DEFAULT_MEMBER  # the member name of HOMIE's command_lcmt
    mocap_system: str = "vicon"
    mocap_host: str = ""
    mocap_body: str = "g1"
    #: write an episode recording (MCAP, :func:`sim_client.bags.write_episode`) to this file
    record: str | None = None


def _domain(run: RelayRun) -> DdsDomain:
    # Imported here: the Unitree modules need the optional cyclonedds at import time.
    from sim_client.relay.unitree import DdsDomain, dds_config

    config = dds_config(run.interface, run.peers) if (run.interface or run.peers) else None
    return DdsDomain(run.domain, config)


def _pose_source(run: RelayRun, domain: DdsDomain | None) -> PoseSource:
    """The ``--pose`` source (odometry needs the DDS domain)."""
    if run.pose == "odom":
        from sim_client.relay.odom import UnitreeOdometry  # needs the optional cyclonedds

        assert domain is not None  # relay() opens it whenever the pose is odom
        return UnitreeOdometry(domain)
    if run.pose == "mocap":
        return MocapSource(run.mocap_system, run.mocap_host, run.mocap_body)
    raise RelayError(f"unknown pose source {run.pose!r} (odom | mocap)")


def _backend(run: RelayRun, domain: DdsDomain | None, stack: ExitStack) -> Backend:
    """The ``--backend`` (or the dry run); a real backend is closed by ``stack``."""
    if run.dry_run:
        return DryRunBackend(sys.stdout)
    if run.backend == "unitree":
        from sim_client.relay.unitree import UnitreeLoco  # needs the optional cyclonedds

        assert domain is not None  # relay() opens it whenever the backend is unitree
        loco = UnitreeLoco(domain, service=run.service_name, max_errors=run.max_robot_errors,
                           walking=run.walking_fsm)
        stack.callback(loco.close)
        if run.set_fsm is not None:
            loco.set_fsm(run.set_fsm)
        log.info("%s service: FSM id %d (a walking mode)", run.service_name,
                 loco.require_walking())
        return loco
    if run.backend == "homie":
        homie = HomieBackend(run.lcm_url, height=run.height, member=run.homie_member)
        stack.callback(homie.close)
        return homie
    raise RelayError(f"unknown backend {run.backend!r} (unitree | homie)")


def open_robot(run: RelayRun, stack: ExitStack) -> Watchdog:
    """The pose source and the backend of ``run`` behind a :class:`Watchdog` (the backend's
    own incidents go to the watchdog's log); ``stack`` closes them. Shared by ``relay`` and
    ``relay collect``."""
    domain = _domain(run) if run.backend == "unitree" or run.pose == "odom" else None
    source = _pose_source(run, domain)
    stack.callback(source.close)
    backend = _backend(run, domain, stack)
    wd = Watchdog(source, backend, run.limits, run.deadline_s)
    if hasattr(backend, "report"):
        backend.report = wd.incident
    return wd


def relay(run: RelayRun) -> dict[str, Any]:
    """One episode on the robot; returns the summary (outcome, incidents, sent commands)."""
    sc = load(run.scenario)
    if run.footprint != "paper":
        sc = sc.with_footprint(run.footprint)
    goal = run.goal if run.goal is not None else sc.sample(run.seed)[1]
    cfg = NavConfig(model_id=run.model_id, solver=run.solver, margin=run.margin,
                    replan_hz=run.replan_hz, deadline_s=run.request_deadline_s,
                    weight_yaw=run.weight_yaw, slow_distance=run.slow_distance,
                    on_relaxed=run.on_relaxed,
                    max_escapes=run.max_escapes)
    with ExitStack() as stack:
        wd = open_robot(run, stack)
        backend = wd.backend
        client = stack.enter_context(ServiceClient(run.server))
        ep: Episode | None = None
        with stopping_the_robot(wd, "episode", "interrupted") as run_state:
            ep = run_episode(sc, cfg, client, wd, wd, goal)
            run_state.outcome = ep.summary["outcome"]
    outcome = run_state.outcome
    if run.record is not None and ep is not None and ep.trace:
        write_episode(run.record, loop_trace(ep.trace, ep.plans, sc.obstacles, sc.footprint,
                                             goal, sc.wall_height))
        log.info("episode recording in %s", run.record)
    return {"outcome": outcome, "goal": [round(v, 3) for v in goal],
            "t_end": ep.summary["t_end"] if ep else None, "commands_sent": len(wd.sent),
            "replans": len(ep.replans) if ep else 0,
            **({"robot": backend.stats()} if hasattr(backend, "stats") else {}),
            "incident_log": sorted([*_stamped(ep.incidents if ep else [], wd.wall0),
                                    *wd.incidents], key=lambda i: i["t"])}


def _stamped(incidents: list[dict[str, Any]], wall0: float) -> list[dict[str, Any]]:
    """The loop's incidents (relay time ``t`` only) with a wall-clock timestamp added."""
    return [{"time": datetime.fromtimestamp(wall0 + i["t"], UTC).isoformat(
        timespec="milliseconds"), **i} for i in incidents]
