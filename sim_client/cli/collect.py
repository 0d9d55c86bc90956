"""``koopnav-sim collect``: G1 trajectories under random command schedules (section V-B)."""

from __future__ import annotations

import argparse
import json

from sim_client.cli.args import add_assets, add_command, add_no_progress, parse_range
from sim_client.data.collect import LOG_FORMATS, CollectConfig, collect
from sim_client.data.commands import CommandConfig


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    d = CommandConfig()
    c = add_command(sub, "collect", "collect trajectories (paper section V-B)")
    c.add_argument("--out", required=True, help="output directory")
    c.add_argument("--trajectories", type=int, required=True, help="number of trajectories")
    c.add_argument("--duration", type=float, required=True, help="logged seconds per trajectory")
    c.add_argument("--strategy", default="all", choices=["uniform", "linear", "normal", "all"],
                   help="command schedule; all: the three in turn")
    c.add_argument("--seed", type=int, default=0, help="run seed")
    c.add_argument("--workers", type=int, default=1, help="worker processes")
    c.add_argument("--batch-size", type=int, default=8,
                   help="robots per batched policy call (the logs depend on it)")
    c.add_argument("--sim-batches", type=int, default=CollectConfig.sim_batches,
                   help="batches simulated together in one simulator (speed only: the logs "
                   "do not depend on it); a worker's unit of work")
    add_assets(c)
    for name in ("vx", "vy", "wz"):
        c.add_argument(f"--{name}", type=parse_range, default=getattr(d, name),
                       help="command range LO,HI or A (-A,A)")
    c.add_argument("--interval", type=float, default=d.interval_s, help="command hold, s")
    c.add_argument("--format", choices=LOG_FORMATS, default="csv", dest="log_format",
                   help="log files: csv, or mcap (ROS 2 bags: /odom, /cmd_vel, /phase; "
                   "POST /v1/logs takes both)")
    add_no_progress(c)
    c.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Collect into ``--out``; the summary's counts and timing as JSON on stdout."""
    cfg = CollectConfig(
        trajectories=args.trajectories,
        duration_s=args.duration,
        strategy=args.strategy,
        seed=args.seed,
        commands=CommandConfig(vx=args.vx, vy=args.vy, wz=args.wz, interval_s=args.interval),
        batch_size=args.batch_size,
        sim_batches=args.sim_batches,
    )
    summary = collect(cfg, args.out, args.assets, args.workers, progress=not args.no_progress,
                      log_format=args.log_format)
    keys = ("trajectories", "logs_written", "falls", "fall_rate", "wall_s", "real_time_factor")
    print(json.dumps({k: summary[k] for k in keys}))
    return 0
