"""The ``relay`` subcommand of ``koopnav-sim`` (parser and handler live here so that
``sim_client/cli.py`` only needs two hooks)."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from typing import Any


def add_parser(sub: Any) -> None:
    """Register ``koopnav-sim relay``."""
    # Lazy: sim_client.cli imports this module while building its parser.
    from sim_client.cli import parse_range
    from sim_client.relay.watchdog import Limits

    d = Limits()
    r = sub.add_parser("relay", help="drive the physical robot through the service (issue 7)")
    r.add_argument("--server", required=True, help="service base URL")
    r.add_argument("--model", required=True, help="model id; without phase unless the "
                   "backend provides it (Unitree odometry and mocap do not)")
    r.add_argument("--scenario", required=True, help="scenario name or JSON file, in the pose "
                   "source's frame")
    r.add_argument("--backend", choices=["unitree", "homie"], default="unitree")
    r.add_argument("--pose", choices=["odom", "mocap"], default="odom")
    r.add_argument("--dry-run", action="store_true", help="print commands instead of sending")
    r.add_argument("--deadline", type=float, default=0.3,
                   help="stop when the plan or the pose is older than this, s")
    r.add_argument("--request-deadline", type=float, default=0.25, help="HTTP timeout, s")
    r.add_argument("--replan-hz", type=float, default=10.0)
    r.add_argument("--vx", type=parse_range, default=d.vx, help=f"clamp LO,HI (default {d.vx})")
    r.add_argument("--vy", type=parse_range, default=d.vy, help=f"clamp LO,HI (default {d.vy})")
    r.add_argument("--wz", type=parse_range, default=d.wz, help=f"clamp LO,HI (default {d.wz})")
    r.add_argument("--goal", type=lambda s: tuple(map(float, s.split(","))),
                   help="X,Y goal (default: drawn from the scenario with --seed)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--solver", default="daqp")
    r.add_argument("--margin", type=float, default=0.0)
    r.add_argument("--domain", type=int, default=0, help="DDS domain id")
    r.add_argument("--interface", help="network interface of the robot (e.g. enp3s0)")
    r.add_argument("--peer", action="append", dest="peers",
                   help="unicast DDS peer address, repeatable (disables multicast)")
    r.add_argument("--set-fsm", type=int, help="SetFsmId before starting (unitree backend)")
    r.add_argument("--lcm-url", default="udpm://239.255.76.67:7667?ttl=255")
    r.add_argument("--height", type=float, default=0.74, help="HOMIE height command, m")
    r.add_argument("--mocap-system", default="vicon",
                   help="motioncapture type: vicon, optitrack, qualisys, vrpn, ...")
    r.add_argument("--mocap-host", default="", help="mocap server hostname/IP")
    r.add_argument("--mocap-body", default="g1", help="rigid body name")


def run(args: argparse.Namespace) -> int:
    """Run one relay episode; summary JSON on stdout; 0 on goal reached, 1 otherwise, 130 on
    Ctrl-C/SIGTERM (after the robot was stopped)."""
    from sim_client.relay.run import RelayRun, relay
    from sim_client.relay.watchdog import Limits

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
