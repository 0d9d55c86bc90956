"""Table I on a folder of logs: fit the whole grid on one split and print the leaderboard.

Runs the same code path as ``POST /v1/sweeps`` (``service.koopman.fitting.run_sweep``), in
process, on logs written by ``koopnav-sim collect`` (or any logs in the service's format).

Usage: python benchmarks/bench_sweep.py --logs DIR [--out bench-results/sweep.json]
       [--mlp-samples 50000] [--window-stride 1]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from service.koopman.fitting import leaderboard, run_sweep
from service.koopman.spec import DatasetSpec, ModelSpec
from service.logs import parse_log

COLUMNS = ("model", "rmse_phys", "train_time_s", "lift_dim", "rmse_pos", "rmse_vel", "rmse_px",
           "rmse_py", "rmse_yaw", "rmse_vx", "rmse_vy", "rmse_wz", "rollout_rmse_pos_final")


def markdown(rows: list[dict]) -> str:
    head = "| " + " | ".join(COLUMNS) + " |\n|" + "---|" * len(COLUMNS) + "\n"
    body = ""
    for r in rows:
        cells = [r["model"]] + [
            "-" if r[c] is None else (f"{r[c]:.4f}" if isinstance(r[c], float) else str(r[c]))
            for c in COLUMNS[1:]
        ]
        body += "| " + " | ".join(cells) + " |\n"
    return head + body


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", required=True, type=Path)
    ap.add_argument("--out", default="bench-results/sweep.json", type=Path)
    ap.add_argument("--mlp-samples", type=int, default=50_000)
    ap.add_argument("--window-stride", type=int, default=1)
    ap.add_argument("--no-mlp", action="store_true")
    args = ap.parse_args()
    files = sorted(args.logs.glob("*.csv")) + sorted(args.logs.glob("*.npz"))
    trajs = [parse_log(f.read_bytes(), f.name, max_samples=10_000_000) for f in files]
    ds = DatasetSpec(window_stride=args.window_stride, validation_fraction=0.2, seed=0)
    t0 = time.perf_counter()
    results = run_sweep(trajs, ds, ModelSpec(max_train_samples=args.mlp_samples),
                        include_mlp=not args.no_mlp)
    rows = leaderboard(results)
    out = {
        "logs": len(files),
        "transitions": results[0].transitions,
        "sweep_seconds": time.perf_counter() - t0,
        "leaderboard": rows,
        "rollout_rmse_pos": {r.label: r.metrics["rollout_rmse_pos"] for r in results},
        "clipping": {r.label: getattr(r.model, "clip", None) for r in results},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    args.out.with_suffix(".md").write_text(markdown(rows))
    print(markdown(rows))
    print(f"{len(files)} logs, transitions {out['transitions']}, {out['sweep_seconds']:.1f} s")


if __name__ == "__main__":
    main()
