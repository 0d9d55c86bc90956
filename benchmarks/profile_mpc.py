"""Profile of one MPC solve (issue 16): where the time of ``solve_mpc`` goes.

The problems of ``bench_mpc.py`` (40 obstacles around a 12 m path, one 0.3 m circle, dt = 0.5 s)
at H = 12 with DAQP, for the 72-dim Koopman-PA model (one QP per linearisation, exact affine
prediction) and for the se2_koopman model (sequential QPs). Each problem is solved ``--repeats``
times under cProfile; the top functions by cumulative and by own time are written as text, and
the phase split (``MPCResult.timings``: build, solver, total) as JSON.

Usage: python benchmarks/profile_mpc.py benchmarks/results/profile_mpc [--problems 10]
       [--repeats 20]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import cProfile
import io
import json
import pstats
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_mpc import FOOTPRINT, PATH, obstacles, states

from service.koopman.fitting import run_fit
from service.koopman.models.base import DynamicsModel
from service.koopman.spec import DatasetSpec, ModelSpec
from service.mpc.controller import solve_mpc
from service.mpc.problem import MPCRequest
from tests.helpers import synthetic_trajectory


def fit(kind: str) -> DynamicsModel:
    trajs = [synthetic_trajectory(i, duration=60.0) for i in range(6)]
    ds = DatasetSpec(dt=0.5, window=16, window_stride=5, validation_fraction=0.0)
    spec = (ModelSpec(kind="koopman", poly_degree=3, cross=True, trig=True, phase=True)
            if kind == "koopman" else ModelSpec(kind=kind, phase=True))
    return run_fit(trajs, spec, ds).model


def requests(model: DynamicsModel, n: int, H: int = 12, solver: str = "daqp",
             n_obstacles: int = 40) -> list[MPCRequest]:
    base = MPCRequest(model=model, state=np.zeros(7), reference=PATH,
                      obstacles=obstacles(n=n_obstacles) if n_obstacles else (),
                      footprint=FOOTPRINT, horizon=H, speed=0.5, solver=solver)
    return [replace(base, state=st, last_command=np.array(st[3:6])) for st in states(n)]


def profile(reqs: list[MPCRequest], repeats: int) -> tuple[str, dict[str, Any]]:
    for r in reqs:
        solve_mpc(r)  # warm-up (imports, first calls)
    phases: dict[str, list[float]] = {}
    pr = cProfile.Profile()
    pr.enable()
    for _ in range(repeats):
        for r in reqs:
            res = solve_mpc(r)
            for k, v in res.timings.items():
                phases.setdefault(k, []).append(v)
    pr.disable()
    out = io.StringIO()
    st = pstats.Stats(pr, stream=out)
    st.sort_stats("cumulative").print_stats(35)
    st.sort_stats("tottime").print_stats(25)
    # without the profiler: its overhead distorts the per-call figures
    plain: dict[str, list[float]] = {}
    for _ in range(repeats):
        for r in reqs:
            res = solve_mpc(r)
            for k, v in res.timings.items():
                plain.setdefault(k, []).append(v)
    summary: dict[str, Any] = {k: {"p50_ms": float(np.median(v)), "mean_ms": float(np.mean(v))}
               for k, v in plain.items()}
    summary["ratio_total_to_solver_p50"] = (summary["total"]["p50_ms"]
                                            / summary["solver"]["p50_ms"])
    return out.getvalue(), summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path, help="prefix: writes <out>_<model>.txt and <out>.json")
    ap.add_argument("--problems", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    report: dict[str, Any] = {}
    for kind in ("koopman", "se2_koopman"):
        model = fit(kind)
        text, summary = profile(requests(model, args.problems), args.repeats)
        Path(f"{args.out}_{kind}.txt").write_text(text)
        report[kind] = {"lift_dim": model.lift_dim, **summary}
        print(kind, json.dumps(report[kind], indent=1))
    report["se2_total / koopman_total (p50)"] = (report["se2_koopman"]["total"]["p50_ms"]
                                                 / report["koopman"]["total"]["p50_ms"])
    Path(f"{args.out}.json").write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
