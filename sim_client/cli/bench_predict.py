"""``koopnav-sim bench-predict``: the prediction benchmark (Table I, Fig. 4, Fig. 5)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sim_client.cli.args import (
    add_assets,
    add_command,
    add_no_progress,
    add_server,
    command_line,
    optional_path,
)
from sim_client.experiments.predict import BenchConfig, run_bench


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    b = add_command(sub, "bench-predict", "prediction benchmark (Table I, Fig. 4, Fig. 5)")
    add_server(b)
    b.add_argument("--out", required=True, help="report directory")
    b.add_argument("--logs", help="reuse these logs instead of collecting (default: collect)")
    b.add_argument("--trajectories", type=int, default=150, help="when collecting")
    b.add_argument("--duration", type=float, default=150.0, help="when collecting, s")
    b.add_argument("--seed", type=int, default=0, help="collection seed")
    b.add_argument("--workers", type=int, default=2, help="collection processes")
    b.add_argument("--mlp-samples", type=int, default=50_000,
                   help="MLP training-sample cap (sweep base spec max_train_samples)")
    b.add_argument("--mlp-epochs", type=int, default=None,
                   help="MLP epochs (default: the service's, 400)")
    b.add_argument("--window-stride", type=int, default=1,
                   help="stride between the fit's window starts, in samples")
    b.add_argument("--job", help="reuse this finished (or running) sweep job: no upload/sweep "
                   "(default: upload the logs and run a new sweep)")
    b.add_argument("--timeout", type=float, default=7200.0, help="max seconds for the sweep")
    add_assets(b)
    add_no_progress(b)
    b.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """The report in --out; the structured model's bar checks as JSON on stdout."""
    cfg = BenchConfig(
        server=args.server, out=Path(args.out), logs=optional_path(args.logs),
        trajectories=args.trajectories, duration_s=args.duration, seed=args.seed,
        workers=args.workers, mlp_samples=args.mlp_samples, mlp_epochs=args.mlp_epochs,
        window_stride=args.window_stride, job=args.job, timeout_s=args.timeout,
        assets=args.assets, progress=not args.no_progress, command=command_line(args.argv),
    )
    report = run_bench(cfg)
    bar = report["bar"]
    print(f"report in {cfg.out / 'report.md'}; structured model bar: "
          f"{'PASS' if bar['pass'] else 'FAIL'}", file=sys.stderr)
    print(json.dumps({c["check"]: round(c["value"], 4) for c in bar["checks"]}
                     | {"pass": bar["pass"]}))
    return 0
