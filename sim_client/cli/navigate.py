"""``koopnav-sim navigate``: one closed-loop navigation episode (section VI-D)."""

from __future__ import annotations

import argparse
import json
import sys

from sim_client.cli.args import (
    LATENCY_HELP,
    add_assets,
    add_command,
    add_controller,
    add_server,
    optional_path,
)
from sim_client.g1 import constants as C
from sim_client.nav.navigate import NavRun, navigate


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    n = add_command(sub, "navigate", "one closed-loop navigation episode (section VI-D)")
    add_server(n)
    n.add_argument("--model", required=True, help="model id (GET /v1/models)")
    n.add_argument("--scenario", required=True, help="built-in name or scenario JSON file")
    n.add_argument("--seed", type=int, default=0, help="draws the start/goal and joint noise")
    n.add_argument("--out", help="directory for summary.json, trajectory.csv, replans.csv "
                   "(default: none written)")
    n.add_argument("--footprint", default=C.DEFAULT_FOOTPRINT,
                   help=f"a built-in footprint name, or paper (the scenario's own, the paper's "
                   f"circles); default {C.DEFAULT_FOOTPRINT} (the G1 measured in MuJoCo)")
    n.add_argument("--substeps", type=int, default=None,
                   help="MPC sub-knots per segment (the sessions API's substeps); default: the "
                   "service's")
    n.add_argument("--margin", type=float, default=C.DEFAULT_MARGIN,
                   help=f"MPC safety margin, m (default {C.DEFAULT_MARGIN:g}, "
                   "docs/navigation.md)")
    n.add_argument("--solver", default="daqp", help="MPC QP backend (daqp, osqp, ...)")
    n.add_argument("--replan-hz", type=float, default=10.0, help="replanning rate, robot time")
    n.add_argument("--deadline", type=float, default=0.25, help="per-request deadline, s")
    add_controller(n)
    add_assets(n)
    n.add_argument("--latency", action="store_true", help=LATENCY_HELP)
    n.add_argument("--record", metavar="FILE.mcap",
                   help="write an episode recording (ROS 2 bag, MCAP: pose, commands, walls, "
                   "footprint, A* path, MPC predictions, contacts) that Foxglove opens "
                   "(default: none)")
    n.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """One episode; the summary JSON on stdout, incidents on stderr; exit 0 on success, else 1."""
    s = navigate(NavRun(
        server=args.server, model_id=args.model, scenario=args.scenario, seed=args.seed,
        out=optional_path(args.out), footprint=args.footprint, margin=args.margin,
        substeps=args.substeps, weight_yaw=args.weight_yaw, slow_distance=args.slow_distance,
        on_relaxed=args.on_relaxed,
        max_escapes=args.max_escapes,
        solver=args.solver, replan_hz=args.replan_hz, deadline_s=args.deadline,
        assets=args.assets, latency=args.latency, record=optional_path(args.record),
    ))
    for inc in s.pop("incident_log"):
        print(f"koopnav-sim: t={inc['t']:.2f} s {inc['kind']}: {inc['message']} -> "
              f"{inc['action']}", file=sys.stderr)
    s.pop("config", None)
    print(json.dumps(s))
    return 0 if s["success"] else 1
