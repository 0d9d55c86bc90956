"""The MPC controller's own overhead against its QP solver, and how both grow (issue 16).

Problems of ``bench_mpc.py`` (obstacles around a 12 m path, one 0.3 m circle, dt = 0.5 s,
DAQP), for the 72-dim Koopman-PA model (one condensed QP per linearisation) and for the
se2_koopman model (sequential QPs). Reported, per model, for H in 4..32 at 40 obstacles and
for 0..200 obstacles at H = 12: p50 of the whole ``solve_mpc`` call and of the time inside the
QP backend (``MPCResult.timings["solver"]``), each the minimum over ``--repeats`` solves of a
problem and then the median over problems, and their ratio; the goals of issue 16 are the
ratio at H = 12 with 40 obstacles (<= 5) and se2_koopman's whole call over the Koopman model's
(<= 2, measured interleaved: both models problem by problem in one loop). Both sides of every
ratio come from the same run.

Sub-knots (issue 13): the whole call with ``substeps`` S against S = 0 on the same problems,
interleaved (every S problem by problem in one loop), at H = 8 (the navigation scenarios') and
H = 12 with 40 obstacles and the G1's 5-circle footprint, per model: ``vs_substeps``.

Usage: python benchmarks/bench_mpc_overhead.py benchmarks/results/mpc_overhead.json
       [--problems 10] [--repeats 5] [--substeps 0,1,2,3] [--only-substeps]
       (writes the PNG next to the JSON)
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import dataclasses
import json
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from profile_mpc import fit, requests

from service.koopman.models.base import DynamicsModel
from service.mpc.controller import solve_mpc
from service.robot import G1

HORIZONS = (4, 8, 12, 16, 24, 32)
OBSTACLE_COUNTS = (0, 10, 20, 40, 80, 120, 200)


def measure(model: DynamicsModel, H: int, n_obs: int, problems: int, repeats: int
            ) -> dict[str, Any]:
    reqs = requests(model, problems, H=H, n_obstacles=n_obs)
    for r in reqs:
        solve_mpc(r)  # warm-up: caches per (model, horizon) and obstacle tuple
    # per problem, the least disturbed of ``repeats`` solves (min), then the median over
    # problems: on 2 shared cores a median over all solves mostly measures the neighbours
    per_total = np.full((len(reqs), repeats), np.inf)
    per_solver = np.full((len(reqs), repeats), np.inf)
    iters = []
    for k in range(repeats):
        for i, r in enumerate(reqs):
            res = solve_mpc(r)
            per_total[i, k] = res.timings["total"]
            per_solver[i, k] = res.timings.get("solver", 0.0)
            iters.append(res.iterations)
    total, solver = per_total.min(axis=1), per_solver.min(axis=1)
    t50, s50 = float(np.median(total)), float(np.median(solver))
    return {"horizon": H, "obstacles": n_obs, "total_p50_ms": t50,
            "total_max_ms": float(total.max()), "solver_p50_ms": s50,
            "ratio_total_to_solver": t50 / s50 if s50 > 0 else float("nan"),
            "iterations_mean": float(np.mean(iters)), "problems": len(reqs),
            "repeats": repeats}


def measure_substeps(model: DynamicsModel, H: int, n_obs: int, substeps: list[int],
                     problems: int, repeats: int) -> list[dict[str, Any]]:
    """p50 over problems of the least disturbed whole call, for each S on the same problems
    (interleaved), and its ratio to S = substeps[0]."""
    base = requests(model, problems, H=H, n_obstacles=n_obs)
    # the G1's 5 circles (the robot profile's): the footprint navigation constrains
    reqs = {S: [dataclasses.replace(r, substeps=S, footprint=G1.footprint) for r in base]
            for S in substeps}
    best = {S: np.full(problems, np.inf) for S in substeps}
    iters: dict[int, list[int]] = {S: [] for S in substeps}
    for k in range(repeats + 1):  # the first round warms the caches
        for i in range(problems):
            for S in substeps:
                res = solve_mpc(reqs[S][i])
                best[S][i] = min(best[S][i], res.timings["total"])
                if k:
                    iters[S].append(res.iterations)
    p50 = {S: float(np.median(v)) for S, v in best.items()}
    return [{"horizon": H, "obstacles": n_obs, "substeps": S, "total_p50_ms": p50[S],
             "ratio_to_first": p50[S] / p50[substeps[0]],
             "iterations_mean": float(np.mean(iters[S]))} for S in substeps]


def plot(report: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for kind, style in (("koopman", "-"), ("se2_koopman", "--")):
        for key, ax, x in (("vs_horizon", axes[0], "horizon"),
                           ("vs_obstacles", axes[1], "obstacles")):
            rows = report[kind][key]
            xs = [r[x] for r in rows]
            ax.plot(xs, [r["total_p50_ms"] for r in rows], "o" + style, label=f"{kind} solve_mpc")
            ax.plot(xs, [r["solver_p50_ms"] for r in rows], "s" + style, label=f"{kind} DAQP")
    axes[0].set_xlabel("horizon H (40 obstacles)")
    axes[1].set_xlabel("obstacles (H = 12)")
    for ax in axes:
        ax.set_ylabel("p50 ms")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("MPC whole call vs QP solver (same run; 2 shared cores, absolute times noisy)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--problems", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--substeps", default="0,1,2,3",
                    help="comma-separated sub-knot counts, the first the baseline")
    ap.add_argument("--only-substeps", action="store_true",
                    help="measure the sub-knots' cost only (no horizon/obstacle sweeps)")
    args = ap.parse_args()
    substeps = [int(v) for v in args.substeps.split(",")]
    t0 = time.perf_counter()
    report: dict[str, Any] = {"machine": {"python": platform.python_version(),
                                          "platform": platform.platform(),
                                          "cpus": os.cpu_count()}, "solver": "daqp"}
    models = {kind: fit(kind) for kind in ("koopman", "se2_koopman")}
    report["vs_substeps"] = {k: [r for H in (8, 12) for r in measure_substeps(
        m, H, 40, substeps, args.problems, args.repeats)] for k, m in models.items()}
    for k, rows in report["vs_substeps"].items():
        for r in rows:
            print(f"{k} H={r['horizon']} substeps={r['substeps']}: solve_mpc "
                  f"{r['total_p50_ms']:.3f} ms, x{r['ratio_to_first']:.2f} of "
                  f"substeps={substeps[0]}, {r['iterations_mean']:.2f} iterations")
    if args.only_substeps:
        report["wall_s"] = time.perf_counter() - t0
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2))
        print(f"wrote {args.out}")
        return
    # the structured model against the lifted one, interleaved problem by problem (the same
    # moments of the shared machine for both), least disturbed of the repeats, then the median
    pair = {k: requests(m, args.problems, H=12, n_obstacles=40) for k, m in models.items()}
    best = {k: np.full(args.problems, np.inf) for k in pair}
    for _ in range(args.repeats + 1):  # the first round warms the caches
        for i in range(args.problems):
            for k in pair:
                best[k][i] = min(best[k][i], solve_mpc(pair[k][i]).timings["total"])
    interleaved = {k: float(np.median(v)) for k, v in best.items()}
    report["interleaved_H12_40_obstacles_p50_ms"] = interleaved
    for kind, model in models.items():
        report[kind] = {
            "lift_dim": model.lift_dim,
            "vs_horizon": [measure(model, H, 40, args.problems, args.repeats)
                           for H in HORIZONS],
            "vs_obstacles": [measure(model, 12, n, args.problems, args.repeats)
                             for n in OBSTACLE_COUNTS],
        }
        print(kind)
        for key in ("vs_horizon", "vs_obstacles"):
            for r in report[kind][key]:
                print(f"  H={r['horizon']:3d} obstacles={r['obstacles']:4d}  solve_mpc "
                      f"{r['total_p50_ms']:7.3f} ms  DAQP {r['solver_p50_ms']:7.3f} ms  "
                      f"ratio {r['ratio_total_to_solver']:5.1f}")
    at = {k: next(r for r in report[k]["vs_horizon"] if r["horizon"] == 12)
          for k in ("koopman", "se2_koopman")}
    report["goals"] = {
        "koopman solve_mpc / DAQP at H=12, 40 obstacles (goal <= 5)":
            at["koopman"]["ratio_total_to_solver"],
        "se2_koopman solve_mpc / DAQP at H=12, 40 obstacles":
            at["se2_koopman"]["ratio_total_to_solver"],
        "se2_koopman solve_mpc / koopman solve_mpc at H=12, interleaved (goal <= 2)":
            interleaved["se2_koopman"] / interleaved["koopman"],
    }
    report["wall_s"] = time.perf_counter() - t0
    for k, v in report["goals"].items():
        print(f"{k}: {v:.2f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    plot(report, args.out.with_suffix(".png"))
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
