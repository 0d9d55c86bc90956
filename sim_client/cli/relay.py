"""``koopnav-sim relay``: drive the physical robot through the service, and ``koopnav-sim relay
collect``: collect training data on it (docs/relay.md)."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Callable
from typing import Any

from sim_client.cli.args import add_command, add_controller, parse_range
from sim_client.data.commands import CommandConfig
from sim_client.g1 import constants as C
from sim_client.relay.collect import CollectRun, collect
from sim_client.relay.homie import DEFAULT_HEIGHT, DEFAULT_MEMBER, DEFAULT_URL
from sim_client.relay.run import RelayRun, relay
from sim_client.relay.watchdog import Limits


def _point(text: str) -> tuple[float, float]:
    x, y = map(float, text.split(","))
    return (x, y)


def _ints(text: str) -> tuple[int, ...]:
    return tuple(int(v) for v in text.split(","))


def _add_robot_args(r: argparse.ArgumentParser) -> None:
    """The robot link, shared by ``relay`` and ``relay collect``."""
    d = Limits()
    # not required here: ``relay`` needs it, ``relay collect`` only with --upload (checked in
    # run/run_collect: a required option on the parent parser would reject ``relay collect``)
    r.add_argument("--server", help="service base URL, e.g. http://127.0.0.1:8000 (relay "
                   "needs it; relay collect only with --upload; default: none)")
    r.add_argument("--scenario", help="scenario name or JSON file, in the pose source's frame "
                   "(needed; default: none)")
    r.add_argument("--backend", choices=["unitree", "homie"], default="unitree",
                   help="what walks the robot: Unitree loco over DDS, or HOMIE over LCM")
    r.add_argument("--pose", choices=["odom", "mocap"], default="odom",
                   help="pose source: Unitree odometry or motion capture")
    r.add_argument("--dry-run", action="store_true", help="print commands instead of sending")
    r.add_argument("--deadline", type=float, default=0.3,
                   help="stop when the plan or the pose is older than this, s")
    for name in ("vx", "vy", "wz"):
        r.add_argument(f"--{name}", type=parse_range, default=getattr(d, name),
                       help="clamp the command to LO,HI (or A: -A,A)")
    r.add_argument("--domain", type=int, default=0, help="DDS domain id")
    r.add_argument("--interface", help="network interface of the robot, e.g. enp3s0 "
                   "(default: cyclonedds' choice)")
    r.add_argument("--peer", action="append", dest="peers",
                   help="unicast DDS peer address, repeatable (disables multicast; "
                   "default: multicast)")
    r.add_argument("--set-fsm", type=int,
                   help="SetFsmId before starting, unitree backend, e.g. 500 (the SDK's "
                   "Start()); default: leave it (start locomotion with the remote)")
    r.add_argument("--service-name", default="sport", choices=["sport", "loco"],
                   help="the G1's locomotion RPC service: 'sport' from ai_sport 8.2 on, "
                   "'loco' on older firmware")
    r.add_argument("--walking-fsm", type=_ints,
                   help="FSM ids in which velocities may be sent, comma-separated "
                   "(default: 500,501,801)")
    r.add_argument("--max-robot-errors", type=int, default=3,
                   help="SetVelocity error answers in a row before giving up")
    r.add_argument("--lcm-url", default=DEFAULT_URL, help="LCM URL of the HOMIE backend")
    r.add_argument("--height", type=float, default=DEFAULT_HEIGHT,
                   help="HOMIE height command, m")
    r.add_argument("--homie-member", default=DEFAULT_MEMBER,
                   help="member name of HOMIE's command_lcmt (it enters the LCM fingerprint; "
                   "a wrong one kills HOMIE's receive thread)")
    r.add_argument("--mocap-system", default="vicon",
                   help="motioncapture type: vicon, optitrack, qualisys, vrpn, ...")
    r.add_argument("--mocap-host", default="", help="mocap server hostname/IP")
    r.add_argument("--mocap-body", default="g1", help="rigid body name")


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    r = add_command(sub, "relay", "drive the physical robot through the service "
                    "(and 'relay collect': collect data on it)")
    _add_robot_args(r)
    r.add_argument("--model", help="model id (needed; default: none); without phase unless the "
                   "backend provides it (Unitree odometry and mocap do not)")
    r.add_argument("--request-deadline", type=float, default=0.25, help="HTTP timeout, s")
    r.add_argument("--replan-hz", type=float, default=10.0, help="replanning rate")
    r.add_argument("--goal", type=_point,
                   help="X,Y goal (default: drawn from the scenario with --seed)")
    r.add_argument("--seed", type=int, default=0, help="draws the goal when --goal is not given")
    r.add_argument("--solver", default="daqp", help="MPC QP backend")
    r.add_argument("--margin", type=float, default=C.DEFAULT_MARGIN,
                   help=f"MPC safety margin, m (default {C.DEFAULT_MARGIN:g})")
    add_controller(r)
    r.add_argument("--footprint", default=C.DEFAULT_FOOTPRINT,
                   help="footprint: a built-in name or paper (the scenario's own); default "
                   f"{C.DEFAULT_FOOTPRINT} (the G1 measured in MuJoCo)")
    r.add_argument("--record", metavar="FILE.mcap",
                   help="write an episode recording (ROS 2 bag, MCAP: pose, commands, walls, "
                   "footprint, A* path, MPC predictions) for Foxglove (default: none)")
    r.set_defaults(run=run, parser=r)
    rsub = r.add_subparsers(dest="relay_command", metavar="{collect}")
    c = rsub.add_parser("collect", help="collect training logs on the robot (the simulator's "
                        "command strategies inside a geofence)",
                        formatter_class=r.formatter_class)
    _add_robot_args(c)
    c.add_argument("--out", required=True, help="output directory")
    c.add_argument("--trajectories", type=int, required=True, help="number of trajectories")
    c.add_argument("--duration", type=float, required=True,
                   help="logged seconds per trajectory (a multiple of 0.02)")
    c.add_argument("--strategy", default="all", choices=["uniform", "linear", "normal", "all"],
                   help="command schedule (the simulator's); all: the three in turn")
    c.add_argument("--seed", type=int, default=0, help="run seed (schedules)")
    for name in ("vx", "vy", "wz"):
        c.add_argument(f"--range-{name}", type=parse_range,
                       help=f"draw {name} within LO,HI (or A: -A,A); default: --{name}")
    c.add_argument("--interval", type=float, default=CommandConfig().interval_s,
                   help="command hold, s")
    c.add_argument("--settle", type=float, default=1.0,
                   help="zero command before each trajectory, s")
    c.add_argument("--fence-margin", type=float, default=0.5,
                   help="geofence: the scenario's free space minus this, m")
    c.add_argument("--fence-soft", type=float, default=0.5,
                   help="within this of the fence, commands are steered back inward, m")
    c.add_argument("--home-speed", type=float, default=0.2,
                   help="speed of the walk back inward at the fence, m/s")
    c.add_argument("--max-tick-error", type=float, default=0.01,
                   help="a tick further than this from its nominal time (k x 0.02 s) ends the "
                   "trajectory, s")
    c.add_argument("--stop-file", help="end the run when this file appears (operator stop; "
                   "default: none, Ctrl-C or SIGTERM only)")
    c.add_argument("--upload", action="store_true",
                   help="POST each log to the service (--server) at the end")
    c.add_argument("--fit", action="store_true",
                   help="after --upload, fit a model on the logs: se2_koopman without phase "
                   "(hardware has no gait phase; docs/relay.md has the cost)")
    c.add_argument("--fit-spec", default="{}",
                   help="JSON merged into the fit body, e.g. '{\"window\": 8}'; its \"model\" "
                   "into the model (phase stays false unless set)")
    c.set_defaults(run=run_collect, parser=c)


def _robot(args: argparse.Namespace, **extra: Any) -> RelayRun:
    if not args.scenario:
        args.parser.error("--scenario is required")
    return RelayRun(
        server=args.server or "", scenario=args.scenario, backend=args.backend,
        pose=args.pose, dry_run=args.dry_run, deadline_s=args.deadline,
        limits=Limits(args.vx, args.vy, args.wz), domain=args.domain,
        interface=args.interface, peers=args.peers, set_fsm=args.set_fsm,
        service_name=args.service_name, walking_fsm=args.walking_fsm,
        max_robot_errors=args.max_robot_errors, lcm_url=args.lcm_url, height=args.height,
        homie_member=args.homie_member, mocap_system=args.mocap_system,
        mocap_host=args.mocap_host, mocap_body=args.mocap_body, **extra)


def _logging() -> None:
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="koopnav-sim relay: %(message)s")
    logging.getLogger("httpx").setLevel(logging.WARNING)  # one line per request otherwise


def _print_incidents(s: dict[str, Any]) -> None:
    for inc in s.pop("incident_log"):
        print(f"koopnav-sim relay: {inc.get('time', '')} t={inc['t']:.2f} s {inc['kind']}: "
              f"{inc['message']} -> {inc['action']}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    """Run one relay episode; summary JSON on stdout; 0 on goal reached, 1 otherwise (including
    ``robot_error``), 130 on Ctrl-C/SIGTERM (after the robot was stopped), 2 when it cannot
    start (no answer, not a walking mode)."""
    _logging()
    if not args.model or not args.server:
        args.parser.error("--model and --server are required")
    rr = _robot(args, model_id=args.model, request_deadline_s=args.request_deadline,
                replan_hz=args.replan_hz, goal=args.goal, seed=args.seed, solver=args.solver,
                margin=args.margin, footprint=args.footprint,
                weight_yaw=args.weight_yaw, slow_distance=args.slow_distance,
                on_relaxed=args.on_relaxed,
                max_escapes=args.max_escapes,
                record=args.record)
    return _run_and_report(lambda: relay(rr), ("goal_reached",))


def run_collect(args: argparse.Namespace) -> int:
    """Collect on the robot; summary JSON on stdout; 0 when every trajectory was collected or
    the operator stopped the run, 1 for any other end (geofence, robot_error), 130 on
    Ctrl-C/SIGTERM (after the robot was stopped), 2 when it cannot start."""
    _logging()
    if args.upload and not args.server:
        args.parser.error("--upload needs --server")
    if args.fit and not args.upload:
        args.parser.error("--fit needs --upload")
    try:
        fit_body = json.loads(args.fit_spec)
        assert isinstance(fit_body, dict)
    except (ValueError, AssertionError):
        args.parser.error(f"--fit-spec is not a JSON object: {args.fit_spec!r}")
    cr = CollectRun(
        robot=_robot(args, model_id=""), out=args.out, trajectories=args.trajectories,
        duration_s=args.duration, strategy=args.strategy, seed=args.seed,
        commands=CommandConfig(vx=args.range_vx or args.vx, vy=args.range_vy or args.vy,
                               wz=args.range_wz or args.wz, interval_s=args.interval),
        settle_s=args.settle, margin=args.fence_margin, soft=args.fence_soft,
        home_speed=args.home_speed, stop_file=args.stop_file, upload=args.upload,
        max_tick_error_s=args.max_tick_error, fit=args.fit, fit_body=fit_body)
    return _run_and_report(lambda: collect(cr), ("completed", "operator_stop"))


def _run_and_report(run: Callable[[], dict[str, Any]], ok: tuple[str, ...]) -> int:
    """Run on the robot; the incidents on stderr and the summary JSON on stdout; 0 for an
    outcome in ``ok``, 1 for any other, 130 on Ctrl-C/SIGTERM (the robot already stopped)."""
    try:
        s = run()
    except KeyboardInterrupt:
        print(json.dumps({"outcome": "interrupted"}), flush=True)
        return 130
    _print_incidents(s)
    print(json.dumps(s), flush=True)
    return 0 if s["outcome"] in ok else 1
