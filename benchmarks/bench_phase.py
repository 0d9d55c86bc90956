"""What the gait phase is worth to the default model (issue 12): se2_koopman with the true phase
vs without phase, on held-out simulator logs.

Hardware reports no gait phase (Unitree odometry, mocap), so a relay model is either fitted
without phase or needs an estimator. This fits the service's default model spec
(``ModelSpec()``: se2_koopman, Poly3+Cross+Trig) twice on the same logs, ``phase=True`` (the
simulator's true clock) and ``phase=False``, with the same dataset spec (``DatasetSpec()``:
dt 0.5 s, windows of 16, 20 % of the logs held out by trajectory, seed 0), through the
service's own ``run_fit`` (the path ``POST /v1/fits`` takes), and reports the held-out metrics:
one-step RMSE (phys, position, velocity, each component) and the 12-step rollout position and
phys RMSE, plus the ratios no-phase / phase; the integrator kind (no data, no phase) is fitted
too, as the floor.

Usage: python benchmarks/bench_phase.py --logs DIR [--out bench-results/phase.json]
(DIR: ``koopnav-sim collect`` output, e.g. 60 trajectories x 60 s; docs/relay.md).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import platform
import sys
import time
from pathlib import Path
from typing import Any

from service.koopman.fitting import run_fit
from service.koopman.spec import DatasetSpec, ModelSpec
from service.logs import parse_log


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", required=True, help="directory of traj_*.csv logs")
    ap.add_argument("--out", default="bench-results/phase.json")
    a = ap.parse_args()
    files = sorted(Path(a.logs).glob("traj_*.csv"))
    if not files:
        print(f"no traj_*.csv in {a.logs}", file=sys.stderr)
        return 2
    trajs = [parse_log(f.read_bytes(), f.name, max_samples=10**7) for f in files]
    dataset = DatasetSpec()
    results: dict[str, Any] = {}
    # the integrator (no data, no phase) as the floor any fitted model must beat
    for name, spec in (("phase", ModelSpec(phase=True)), ("no_phase", ModelSpec(phase=False)),
                       ("integrator", ModelSpec(kind="integrator", phase=False))):
        t0 = time.perf_counter()
        r = run_fit(trajs, spec, dataset)
        m = r.metrics
        results[name] = {
            "label": r.label, "fit_s": round(time.perf_counter() - t0, 2),
            "split": m["split"], "transitions": r.transitions,
            "rmse_phys": m["rmse_phys"], "rmse_pos": m["rmse_pos"], "rmse_vel": m["rmse_vel"],
            "rmse": m["rmse"], "rollout_windows": m["rollout_windows"],
            "rollout_rmse_pos": m["rollout_rmse_pos"],
            "rollout_rmse_phys": m["rollout_rmse_phys"],
            "rmse_pos_12": m["rollout_rmse_pos"][-1],
            "rmse_phys_12": m["rollout_rmse_phys"][-1],
        }
    p, n = results["phase"], results["no_phase"]
    out = {
        "logs": str(a.logs), "n_logs": len(files),
        "samples": int(sum(len(t.t) for t in trajs)),
        "dataset": dataset.to_dict(), "models": results,
        "ratio_no_phase_over_phase": {
            k: n[k] / p[k] for k in ("rmse_phys", "rmse_pos", "rmse_vel", "rmse_pos_12",
                                     "rmse_phys_12")},
        "machine": {"python": platform.python_version(), "cpu": platform.processor()},
    }
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps({"ratio_no_phase_over_phase": out["ratio_no_phase_over_phase"],
                      "rmse_pos_12": {k: v["rmse_pos_12"] for k, v in results.items()},
                      "rmse_phys": {k: v["rmse_phys"] for k, v in results.items()}}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
