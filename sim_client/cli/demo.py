"""``koopnav-sim demo``: service, data, fits, corridor and maze, report (the newcomer's run)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sim_client.cli.args import add_assets, add_command, add_no_progress, csv_list
from sim_client.experiments.demo import (
    DEMO_MAPS,
    DEMO_MODELS,
    DemoConfig,
    collision_free_line,
    run_demo,
)


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    d = add_command(sub, "demo", "end-to-end demo: service, data, fits, corridor and maze")
    d.add_argument("--out", default="koopnav_demo", help="report directory")
    d.add_argument("--server", help="service base URL (default: start one on 127.0.0.1)")
    d.add_argument("--trajectories", type=int, default=20, help="trajectories to collect")
    d.add_argument("--duration", type=float, default=60.0, help="s per trajectory")
    d.add_argument("--seed", type=int, default=0, help="collection seed")
    d.add_argument("--episode-seed", type=int, default=0, help="start/goal draw")
    d.add_argument("--workers", type=int, default=2, help="collection processes")
    d.add_argument("--maps", type=csv_list, default=list(DEMO_MAPS),
                   help="comma-separated scenario names")
    d.add_argument("--models", type=csv_list, default=list(DEMO_MODELS),
                   help="comma-separated model keys (as bench-nav's --models)")
    add_assets(d)
    add_no_progress(d)
    d.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """``koopnav-sim demo``: the report path on stderr; on stdout the episodes' verdicts
    (collision-free / touched the walls N ticks / stuck / fell / time limit) and the summary
    (N of M collision-free, footprint and margin)."""
    r = run_demo(DemoConfig(
        out=Path(args.out), server=args.server, trajectories=args.trajectories,
        duration_s=args.duration, seed=args.seed, workers=args.workers, maps=tuple(args.maps),
        models=tuple(args.models), episode_seed=args.episode_seed, assets=args.assets,
        progress=not args.no_progress,
    ))
    print(json.dumps({**{f"{e['scenario']} {e['model_key']}": e["verdict"]
                         for e in r["episodes"]}, "summary": collision_free_line(r)}))
    return 0
