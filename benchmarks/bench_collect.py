"""Real-time factor of G1 data collection, and the paper-size dataset's wall time.

RTF = simulated robot-seconds per wall second of a whole ``sim_client.data.collect.collect`` run
(worker start-up, policy loading and CSV writing included). Each case runs ``workers x
batch_size`` trajectories so every worker gets exactly one batch. The extrapolation to the
paper's dataset (section V-B: 150 trajectories x 150 s at 50 Hz, plus our 1 s settle each) is
``robot_seconds / RTF`` of the best case.

Usage::

    KOOPNAV_G1_ASSETS=../shared/g1 python benchmarks/bench_collect.py out.json \
        [--duration 20] [--workers 1 2] [--batch-sizes 4 8 16]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

PAPER_TRAJECTORIES = 150
PAPER_DURATION_S = 150.0
TARGET_WALL_S = 600.0
# Run as a script from a checkout: make the repo's packages importable without an install.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_client.data.collect import CollectConfig, collect  # noqa: E402


def run_case(workers: int, batch_size: int, duration_s: float, assets: str | None) -> dict:
    cfg = CollectConfig(
        trajectories=workers * batch_size,
        duration_s=duration_s,
        strategy="all",
        seed=123,
        batch_size=batch_size,
    )
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        s = collect(cfg, d, assets, workers, progress=False)
        wall = time.perf_counter() - t0
    return {
        "workers": workers,
        "batch_size": batch_size,
        "trajectories": cfg.trajectories,
        "duration_s": duration_s,
        "simulated_robot_s": s["simulated_robot_s"],
        "falls": s["falls"],
        "wall_s": wall,
        "real_time_factor": s["simulated_robot_s"] / wall,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", help="JSON file to write the results to")
    p.add_argument("--duration", type=float, default=20.0, help="seconds per trajectory")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--batch-sizes", type=int, nargs="+", default=[4, 8, 16])
    p.add_argument("--assets", default=None, help="assets dir (default: $KOOPNAV_G1_ASSETS)")
    args = p.parse_args(argv)

    settle = CollectConfig(trajectories=1, duration_s=1.0).settle_s
    paper_robot_s = PAPER_TRAJECTORIES * (PAPER_DURATION_S + settle)
    cases = []
    for w in args.workers:
        for b in args.batch_sizes:
            c = run_case(w, b, args.duration, args.assets)
            c["paper_dataset_wall_s"] = paper_robot_s / c["real_time_factor"]
            cases.append(c)
            print(
                f"workers={w} batch={b:3d}: RTF {c['real_time_factor']:6.1f}  "
                f"({c['simulated_robot_s']:.0f} robot-s in {c['wall_s']:.1f} s) -> paper dataset "
                f"{c['paper_dataset_wall_s']:.0f} s",
                flush=True,
            )
    best = max(cases, key=lambda c: c["real_time_factor"])
    result = {
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
        },
        "paper_dataset": {
            "trajectories": PAPER_TRAJECTORIES,
            "duration_s": PAPER_DURATION_S,
            "settle_s": settle,
            "robot_s": paper_robot_s,
        },
        "cases": cases,
        "best": {
            "workers": best["workers"],
            "batch_size": best["batch_size"],
            "real_time_factor": best["real_time_factor"],
            "paper_dataset_wall_s": best["paper_dataset_wall_s"],
        },
        "target_wall_s": TARGET_WALL_S,
        "meets_target": best["paper_dataset_wall_s"] <= TARGET_WALL_S,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result["best"]), "meets target:", result["meets_target"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
