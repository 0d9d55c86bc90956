"""``koopnav-sim relay``: drive the physical robot through the service (docs/relay.md)."""

from __future__ import annotations

import argparse
import json
import logging
import sys

from sim_client.cli.args import add_command, add_server, parse_range
from sim_client.g1 import constants as C
from sim_client.relay.homie import DEFAULT_HEIGHT, DEFAULT_URL
from sim_client.relay.run import RelayRun, relay
from sim_client.relay.watchdog import Limits


def _point(text: str) -> tuple[float, float]:
    x, y = map(float, text.split(","))
    return (x, y)


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    d = Limits()
    r = add_command(sub, "relay", "drive the physical robot through the service")
    add_server(r)
    r.add_argument("--model", required=True, help="model id; without phase unless the "
                   "backend provides it (Unitree odometry and mocap do not)")
    r.add_argument("--scenario", required=True, help="scenario name or JSON file, in the pose "
                   "source's frame")
    r.add_argument("--backend", choices=["unitree", "homie"], default="unitree",
                   help="what walks the robot: Unitree loco over DDS, or HOMIE over LCM")
    r.add_argument("--pose", choices=["odom", "mocap"], default="odom",
                   help="pose source: Unitree odometry or motion capture")
    r.add_argument("--dry-run", action="store_true", help="print commands instead of sending")
    r.add_argument("--deadline", type=float, default=0.3,
                   help="stop when the plan or the pose is older than this, s")
    r.add_argument("--request-deadline", type=float, default=0.25, help="HTTP timeout, s")
    r.add_argument("--replan-hz", type=float, default=10.0, help="replanning rate")
    for name in ("vx", "vy", "wz"):
        r.add_argument(f"--{name}", type=parse_range, default=getattr(d, name),
                       help="clamp the command to LO,HI (or A: -A,A)")
    r.add_argument("--goal", type=_point,
                   help="X,Y goal (default: drawn from the scenario with --seed)")
    r.add_argument("--seed", type=int, default=0, help="draws the goal when --goal is not given")
    r.add_argument("--solver", default="daqp", help="MPC QP backend")
    r.add_argument("--margin", type=float, default=C.DEFAULT_MARGIN,
                   help=f"MPC safety margin, m (default {C.DEFAULT_MARGIN:g})")
    r.add_argument("--domain", type=int, default=0, help="DDS domain id")
    r.add_argument("--interface", help="network interface of the robot, e.g. enp3s0 "
                   "(default: cyclonedds' choice)")
    r.add_argument("--peer", action="append", dest="peers",
                   help="unicast DDS peer address, repeatable (disables multicast; "
                   "default: multicast)")
    r.add_argument("--set-fsm", type=int,
                   help="SetFsmId before starting, unitree backend (default: leave it)")
    r.add_argument("--lcm-url", default=DEFAULT_URL, help="LCM URL of the HOMIE backend")
    r.add_argument("--height", type=float, default=DEFAULT_HEIGHT,
                   help="HOMIE height command, m")
    r.add_argument("--mocap-system", default="vicon",
                   help="motioncapture type: vicon, optitrack, qualisys, vrpn, ...")
    r.add_argument("--mocap-host", default="", help="mocap server hostname/IP")
    r.add_argument("--mocap-body", default="g1", help="rigid body name")
    r.add_argument("--record", metavar="FILE.mcap",
                   help="write an episode recording (ROS 2 bag, MCAP: pose, commands, walls, "
                   "footprint, A* path, MPC predictions) for Foxglove (default: none)")
    r.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Run one relay episode; summary JSON on stdout; 0 on goal reached, 1 otherwise, 130 on
    Ctrl-C/SIGTERM (after the robot was stopped)."""
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="koopnav-sim relay: %(message)s")
    logging.getLogger("httpx").setLevel(logging.WARNING)  # one line per request otherwise
    rr = RelayRun(
        server=args.server, model_id=args.model, scenario=args.scenario, backend=args.backend,
        pose=args.pose, dry_run=args.dry_run, deadline_s=args.deadline,
        request_deadline_s=args.request_deadline, replan_hz=args.replan_hz,
        limits=Limits(args.vx, args.vy, args.wz), goal=args.goal, seed=args.seed,
        solver=args.solver, margin=args.margin, domain=args.domain, interface=args.interface,
        peers=args.peers, set_fsm=args.set_fsm, lcm_url=args.lcm_url, height=args.height,
        mocap_system=args.mocap_system, mocap_host=args.mocap_host, mocap_body=args.mocap_body,
        record=args.record,
    )
    try:
        s = relay(rr)
    except KeyboardInterrupt:
        print(json.dumps({"outcome": "interrupted"}), flush=True)
        return 130
    for inc in s["incident_log"]:
        print(f"koopnav-sim relay: {inc.get('time', '')} t={inc['t']:.2f} s {inc['kind']}: "
              f"{inc['message']} -> {inc['action']}", file=sys.stderr)
    s.pop("incident_log")
    print(json.dumps(s), flush=True)
    return 0 if s["outcome"] == "goal_reached" else 1
