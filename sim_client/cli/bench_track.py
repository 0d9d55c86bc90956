"""``koopnav-sim bench-track``: the path-tracking benchmark (Fig. 6, section VI-C)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sim_client.cli.args import (
    add_command,
    add_dataset,
    add_model_id,
    add_no_progress,
    command_line,
    csv_list,
    model_ids,
    optional_path,
)
from sim_client.cli.track import add_tracking_options
from sim_client.experiments.tracking import (
    DEFAULT_RUNS,
    SHAPES,
    BenchTrackConfig,
    parse_runs,
    run_bench_track,
)


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    b = add_command(sub, "bench-track", "path tracking benchmark (Fig. 6, section VI-C)")
    add_tracking_options(b)
    b.add_argument("--out", required=True, help="report directory")
    b.add_argument("--models", type=csv_list, default=list(DEFAULT_RUNS),
                   help="comma-separated KEY[@SOLVER]; the MLP needs ipopt")
    add_model_id(b)
    b.add_argument("--shapes", type=csv_list, default=list(SHAPES),
                   help="comma-separated reference loops")
    b.add_argument("--solver", default="daqp", help="QP solver for KEY without @SOLVER")
    b.add_argument("--nlp-deadline", type=float, default=30.0,
                   help="per-request deadline for ipopt runs, s (in simulation the physics "
                   "waits)")
    add_dataset(b, trajectories=30, duration=60.0)
    b.add_argument("--fresh", action="store_true", help="re-run episodes already in --out")
    add_no_progress(b)
    b.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Fig. 6: tracking.md/json and the PNGs in --out; per run the mean distance on stdout."""
    cfg = BenchTrackConfig(
        server=args.server, out=Path(args.out),
        runs=tuple(parse_runs(args.models, args.solver)),
        model_ids=model_ids(args.model_id), shapes=tuple(args.shapes), laps=args.laps,
        speed=args.speed, horizon=args.horizon, replan_hz=args.replan_hz,
        deadline_s=args.deadline, nlp_deadline_s=args.nlp_deadline, seed=args.seed,
        logs=optional_path(args.logs), trajectories=args.trajectories,
        duration_s=args.duration, workers=args.workers, assets=args.assets,
        progress=not args.no_progress, fresh=args.fresh, latency=args.latency,
        command=command_line(args.argv))
    report = run_bench_track(cfg)
    print(f"report in {cfg.out / 'tracking.md'}", file=sys.stderr)
    print(json.dumps({f"{e['shape']} {e['label']}": {
        k: e[k] for k in ("outcome", "laps", "mean_distance")} | {
        "solve_ms_mean": e["solve_ms"]["mean"]} for e in report["episodes"]}))
    return 0
