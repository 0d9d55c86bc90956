"""``koopnav-sim track``: follow a square or circle loop, one episode (section VI-C)."""

from __future__ import annotations

import argparse
import json

from sim_client.cli.args import LATENCY_HELP, add_assets, add_command, add_server, optional_path
from sim_client.experiments.tracking import SHAPES, TrackRun, track


def add_tracking_options(p: argparse.ArgumentParser) -> None:
    """The options ``track`` and ``bench-track`` share."""
    add_server(p)
    p.add_argument("--laps", type=int, default=3, help="laps of the loop")
    p.add_argument("--speed", type=float, default=0.4, help="nominal speed, m/s")
    p.add_argument("--horizon", type=int, default=8, help="MPC steps of 0.5 s")
    p.add_argument("--replan-hz", type=float, default=5.0, help="replanning rate, robot time")
    p.add_argument("--deadline", type=float, default=0.25,
                   help="per-request deadline, s (QP solvers)")
    p.add_argument("--seed", type=int, default=0, help="initial joint noise")
    add_assets(p)
    p.add_argument("--latency", action="store_true", help=LATENCY_HELP)


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    t = add_command(sub, "track", "follow a square or circle loop (one episode)")
    add_tracking_options(t)
    t.add_argument("--model", required=True, help="model id")
    t.add_argument("--shape", choices=SHAPES, default="square", help="reference loop")
    t.add_argument("--size", type=float,
                   help="square side / circle radius, m (default: 2 m square, 1 m circle)")
    t.add_argument("--solver", default="daqp", help="daqp, osqp, ... or ipopt")
    t.add_argument("--out", help="write summary.json, trajectory.csv, replans.csv here "
                   "(default: none written)")
    t.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """One tracking episode: the summary JSON on stdout; exit 0 when every lap was driven."""
    s = track(TrackRun(
        server=args.server, model_id=args.model, shape=args.shape, size=args.size,
        laps=args.laps, speed=args.speed, horizon=args.horizon, solver=args.solver,
        replan_hz=args.replan_hz, deadline_s=args.deadline, seed=args.seed,
        out=optional_path(args.out), assets=args.assets, latency=args.latency))
    print(json.dumps(s))
    return 0 if s["success"] else 1
