"""MPC solve times (paper Fig. 6(c), section IV-B): condensed QPs against CasADi + IPOPT.

The same problems in one run: a 72-dim Koopman model (Koopman-PA, Poly3+Cross+Trig, fitted on
synthetic walking data), 40 obstacles (circles and yawed boxes) around a 12 m path, footprint
of one 0.3 m circle, H = 4 and H = 12 at dt = 0.5 s; every QP backend that is installed, the
paper's formulation with IPOPT (lifted states as variables, exact circle distances), and the
MLP baseline through IPOPT. Each problem is one robot state along the path; every QP problem is
solved ``--repeats`` times. Reported: median and p99 of the whole ``solve_mpc`` wall time and of
the time spent inside the solver, and the ratios IPOPT / QP.

IPOPT three ways (issue 16: a ratio means something only against the best version of the other
side): ``+ipopt`` the cached parametric NLP with its structure already built (each problem
solved twice untimed first: what a session pays while its constraint rows keep their
structure), ``+ipopt_cold`` with the cache emptied before every call (a structure seen for the
first time: the direct build), ``+ipopt_rebuild`` the former path that builds the NLP on every
call.
The paper's claim (section V-B, Fig. 6(c)): MLP through IPOPT averages > 1.2 s per solve, more
than 25x the 72-dim Koopman model's solver time.

Usage: python benchmarks/bench_mpc.py bench-results/mpc.json [--problems 20] [--repeats 5]
       [--ipopt-problems 8] [--mlp-problems 3] [--mlp-epochs 30]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import json
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from service.geometry import Box, Circle, Obstacle, min_signed_distance
from service.koopman.fitting import run_fit
from service.koopman.models.base import DynamicsModel
from service.koopman.spec import DatasetSpec, ModelSpec
from service.mpc import controller, nlp
from service.mpc.controller import solve_mpc
from service.mpc.problem import FootprintCircle, MPCRequest
from service.mpc.solvers import available
from tests.helpers import synthetic_trajectory

PATH = np.array([[0.0, 0.0], [6.0, 1.5], [12.0, 0.0]])
FOOTPRINT = (FootprintCircle((0.0, 0.0), 0.3),)


def fit_models(mlp_epochs: int) -> tuple[DynamicsModel, DynamicsModel]:
    trajs = [synthetic_trajectory(i, duration=60.0) for i in range(6)]
    ds = DatasetSpec(dt=0.5, window=16, window_stride=5, validation_fraction=0.0)
    koop = run_fit(trajs, ModelSpec(kind="koopman", poly_degree=3, cross=True, trig=True,
                                    phase=True), ds).model
    mlp = run_fit(trajs, ModelSpec(kind="mlp", phase=True, epochs=mlp_epochs,
                                   max_train_samples=20000), ds).model
    return koop, mlp


def obstacles(seed: int = 0, n: int = 40) -> tuple[Obstacle, ...]:
    """n shapes within 3 m of the path, none within 0.8 m of it (the path stays feasible)."""
    rng = np.random.default_rng(seed)
    out: list[Obstacle] = []
    seg = np.concatenate([np.linspace(PATH[i], PATH[i + 1], 50) for i in range(2)])
    while len(out) < n:
        c = rng.uniform([-1.0, -3.0], [13.0, 4.5])
        o: Obstacle = (Circle(tuple(c), float(rng.uniform(0.15, 0.4))) if len(out) % 4 else
                       Box(tuple(c), tuple(rng.uniform(0.3, 0.8, 2)), float(rng.uniform(0, 3))))
        d = min_signed_distance([o], seg).min()
        if 0.8 < d < 3.0:
            out.append(o)
    return tuple(out)


def states(n: int, seed: int = 1) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for s in np.linspace(0.5, 11.0, n):
        x = np.interp(s, [0, 6, 12], PATH[:, 0])
        y = np.interp(s, [0, 6, 12], PATH[:, 1]) + rng.uniform(-0.3, 0.3)
        yaw = rng.uniform(-0.4, 0.4)
        out.append(np.array([x, y, yaw, rng.uniform(0, 0.4), rng.uniform(-0.1, 0.1),
                             rng.uniform(-0.2, 0.2), rng.uniform()]))
    return out


def stats(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms)
    return {"p50_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)),
            "mean_ms": float(a.mean()), "max_ms": float(a.max()), "n": int(a.size)}


def run_case(base: MPCRequest, starts: list[np.ndarray], solver: str, repeats: int,
             ipopt: str = "cached") -> dict[str, Any]:
    """``ipopt``: "cached" (warm cache), "cold" (cache emptied per call), "rebuild" (old)."""
    total, inner, iters = [], [], []
    statuses: dict[str, int] = {}
    # the controller's IPOPT step function, swapped for the former build-per-call path
    setattr(controller, "nlp_step", nlp.nlp_step_rebuild if ipopt == "rebuild" else nlp.nlp_step)  # noqa: B010
    for st in starts:
        req = replace(base, state=st, solver=solver,
                      last_command=np.array([st[3], st[4], st[5]]))
        if solver == "ipopt" and ipopt == "cached":
            solve_mpc(req)  # first sighting of its structures: direct build (untimed)
            solve_mpc(req)  # second: built for the cache (untimed)
        for _ in range(repeats):
            if ipopt == "cold":
                nlp.clear_cache()
            res = solve_mpc(req)
            total.append(res.solve_ms)
            inner.append(res.timings.get("solver", float("nan")))
            iters.append(res.iterations)
            statuses[res.status] = statuses.get(res.status, 0) + 1
    setattr(controller, "nlp_step", nlp.nlp_step)  # noqa: B010
    return {"solve_mpc": stats(total), "solver_only": stats(inner),
            "iterations_mean": float(np.mean(iters)), "statuses": statuses}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--problems", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--ipopt-problems", type=int, default=8)
    ap.add_argument("--mlp-problems", type=int, default=3)
    ap.add_argument("--mlp-epochs", type=int, default=30)
    args = ap.parse_args()

    t0 = time.perf_counter()
    koop, mlp = fit_models(args.mlp_epochs)
    obs = obstacles()
    starts = states(args.problems)
    report: dict[str, Any] = {
        "machine": {"python": platform.python_version(), "platform": platform.platform(),
                    "cpus": os.cpu_count()},
        "koopman_lift_dim": koop.lift_dim, "obstacles": len(obs), "qp_backends": available(),
        "fit_s": time.perf_counter() - t0, "horizons": {},
        "paper_claim": {"source": "section V-B, Fig. 6(c) (open trajectory; horizon not stated)",
                        "mlp_ipopt_solver_mean_ms": "> 1200",
                        "mlp_ipopt / koopman_72dim solver time": "> 25"},
    }
    for H in (4, 12):
        base = MPCRequest(model=koop, state=starts[0], reference=PATH, obstacles=obs,
                          footprint=FOOTPRINT, horizon=H, speed=0.5)
        # one untimed solve per backend so that imports and first-call setup are not counted
        for s in [*available(), "ipopt"]:
            solve_mpc(replace(base, solver=s))
        res: dict[str, Any] = {}
        for s in available():
            res[f"koopman+{s}"] = run_case(base, starts, s, args.repeats)
        for mode in ("cached", "cold", "rebuild"):
            tag = "" if mode == "cached" else f"_{mode}"
            res[f"koopman+ipopt{tag}"] = run_case(base, starts[: args.ipopt_problems], "ipopt",
                                                  1, mode)
            if mode != "cold":
                res[f"mlp+ipopt{tag}"] = run_case(replace(base, model=mlp),
                                                  starts[: args.mlp_problems], "ipopt", 1, mode)

        def p50(name: str, part: str = "solve_mpc", res: dict[str, Any] = res) -> float:
            return float(res[name][part]["p50_ms"])

        ratios = {}
        for name in list(res):
            if name.startswith("koopman+") and "ipopt" not in name:
                for ip in ("koopman+ipopt", "koopman+ipopt_rebuild"):
                    ratios[f"{ip} / {name} (p50, solve_mpc)"] = p50(ip) / p50(name)
                    ratios[f"{ip} / {name} (p50, solver_only)"] = (
                        p50(ip, "solver_only") / p50(name, "solver_only"))
        for part in ("solve_mpc", "solver_only"):
            ratios[f"mlp+ipopt / koopman+ipopt (p50, {part})"] = (
                p50("mlp+ipopt", part) / p50("koopman+ipopt", part))
        ratios["koopman+ipopt_rebuild / koopman+ipopt (p50, solve_mpc)"] = (
            p50("koopman+ipopt_rebuild") / p50("koopman+ipopt"))
        res["ratios"] = ratios
        report["horizons"][str(H)] = res
        print(f"H={H}")
        for name, r in res.items():
            if name != "ratios":
                m = r["solve_mpc"]
                print(f"  {name:18s} p50 {m['p50_ms']:9.2f} ms  p99 {m['p99_ms']:9.2f} ms  "
                      f"(solver p50 {r['solver_only']['p50_ms']:8.2f} ms)  {r['statuses']}")
        for k, v in ratios.items():
            print(f"  {k}: {v:.1f}x")
    report["wall_s"] = time.perf_counter() - t0
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
