"""``koopnav-sim bench-nav``: the navigation benchmark (Table II, section VI-D)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sim_client.cli.args import (
    add_assets,
    add_command,
    add_dataset,
    add_model_id,
    add_no_progress,
    add_server,
    command_line,
    csv_list,
    model_ids,
    optional_path,
)
from sim_client.errors import ConfigError
from sim_client.experiments.bench_nav import (
    DEFAULT_MODELS,
    HARD_MAPS,
    PAPER_MAPS,
    BenchNavConfig,
    run_bench_nav,
)
from sim_client.experiments.common import MODELS
from sim_client.g1 import constants as C


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    b = add_command(sub, "bench-nav", "navigation benchmark (Table II, section VI-D)")
    add_server(b)
    b.add_argument("--out", required=True, help="report directory")
    b.add_argument("--models", type=csv_list, default=list(DEFAULT_MODELS),
                   help=f"comma-separated, of {','.join(MODELS)}")
    add_model_id(b)
    b.add_argument("--maps", type=csv_list, default=[*PAPER_MAPS, *HARD_MAPS],
                   help="comma-separated scenario names: the paper's, then the harder ones")
    b.add_argument("--pairs-corridor", type=int, default=20, help="start/goal pairs per corridor")
    b.add_argument("--pairs-maze", type=int, default=5, help="start/goal pairs per maze")
    b.add_argument("--seed", type=int, default=0, help="first pair seed")
    b.add_argument("--footprints", type=csv_list, default=[C.DEFAULT_FOOTPRINT],
                   help="comma-separated footprints: paper (each map's) or built-in names "
                   f"(default {C.DEFAULT_FOOTPRINT}; paper,{C.DEFAULT_FOOTPRINT} for Table II "
                   "beside the paper's footprints)")
    b.add_argument("--margin", type=float, nargs="+", default=[C.DEFAULT_MARGIN],
                   help="MPC safety margin(s), m; several values give one table each "
                   f"(default {C.DEFAULT_MARGIN:g})")
    b.add_argument("--solver", default="daqp", help="MPC QP backend")
    b.add_argument("--replan-hz", type=float, default=10.0, help="replanning rate, robot time")
    add_dataset(b, trajectories=30, duration=60.0)
    b.add_argument("--collect-seed", type=int, default=0, help="collection seed")
    add_assets(b)
    b.add_argument("--jobs", type=int, default=1, help="episodes at once (processes)")
    b.add_argument("--fresh", action="store_true",
                   help="re-run episodes already in --out (default: reuse them, i.e. resume)")
    b.add_argument("--record", action="store_true",
                   help="write each episode's recording (episode.mcap in its folder: a ROS 2 "
                   "bag that Foxglove opens)")
    add_no_progress(b)
    b.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Table II: the markdown/JSON/PNGs in --out, the total row per model on stdout."""
    given = model_ids(args.model_id)
    if args.pairs_corridor < 0 or args.pairs_maze < 0:
        raise ConfigError("--pairs-corridor / --pairs-maze must be >= 0")
    if args.jobs < 1:
        raise ConfigError("--jobs must be >= 1")
    cfg = BenchNavConfig(
        server=args.server, out=Path(args.out), models=tuple(args.models), model_ids=given,
        maps=tuple(args.maps), pairs_corridor=args.pairs_corridor, pairs_maze=args.pairs_maze,
        seed0=args.seed, footprints=tuple(args.footprints), margins=tuple(args.margin),
        solver=args.solver, replan_hz=args.replan_hz, logs=optional_path(args.logs),
        trajectories=args.trajectories, duration_s=args.duration,
        collect_seed=args.collect_seed, workers=args.workers, assets=args.assets,
        progress=not args.no_progress, jobs=args.jobs, fresh=args.fresh, record=args.record,
        command=command_line(args.argv),
    )
    report = run_bench_nav(cfg)
    print(f"report in {cfg.out / 'table2.md'}", file=sys.stderr)
    print(json.dumps({f"{t['footprint']} m{t['margin']:g}": {
        r["model"]: {k: r["total"].get(k) for k in ("n", "success", "collision_free",
                                                    "mean_violation", "max_violation")}
        for r in t["rows"]} for t in report["tables"]}))
    return 0
