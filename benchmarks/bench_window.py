"""How the fit window trades one-step for multi-step accuracy (the paper's models vs SE(2)).

Each window of ``window`` states is expressed in the frame of its first state
(docs/dataset.md), so a model fitted on 2-state windows only ever sees transitions from heading
0, while one fitted on 16-state windows sees the heading turn along the window. A lifting that
cannot rotate body-frame velocity by the heading (the paper's, section V-C) can then be right
at one step (window 2) or roughly right on average over the window (window 16), not both; the
SE(2)-structured model does not depend on the window. Every model is fitted in process on the
same training logs and scored on the same held-out 13-state windows (1..12 steps).

Usage: python benchmarks/bench_window.py --logs DIR [--windows 2 4 8 16]
       [--out bench-results/window.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from service.koopman.dataset import build_windows, split_by_trajectory
from service.koopman.fitting import run_fit
from service.koopman.metrics import evaluate
from service.koopman.models import uses_phase
from service.koopman.spec import DatasetSpec, ModelSpec
from service.logs import parse_log

SPECS = {
    "Linear NP": ModelSpec(kind="linear", phase=False),
    "Linear PA": ModelSpec(kind="linear", phase=True),
    "Koopman PA (Poly3+Cross+Trig)": ModelSpec(kind="koopman", phase=True),
    "SE2-Koopman PA (Poly3+Cross+Trig)": ModelSpec(kind="se2_koopman", phase=True),
}
STEPS = (1, 2, 4, 8, 12)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", required=True, help="folder of CSV/NPZ logs")
    ap.add_argument("--windows", type=int, nargs="+", default=[2, 4, 8, 16])
    ap.add_argument("--validation-fraction", type=float, default=0.2)
    ap.add_argument("--out", default="bench-results/window.json")
    args = ap.parse_args()
    files = sorted(p for p in Path(args.logs).iterdir() if p.suffix in (".csv", ".npz"))
    trajs = [parse_log(p.read_bytes(), p.name, max_samples=10**8) for p in files]
    tr, va = split_by_trajectory(len(trajs), args.validation_fraction, 0)
    train, val = [trajs[i] for i in tr], [trajs[i] for i in va]
    rows = []
    print("| model | window | " + " | ".join(f"pos RMSE @{k} (m)" for k in STEPS) + " |")
    print("|---|---|" + "---|" * len(STEPS))
    for label, spec in SPECS.items():
        held_out = build_windows(val, DatasetSpec(window=13), uses_phase(spec))
        for w in args.windows:
            fit = run_fit(train, spec, DatasetSpec(window=w, validation_fraction=0.0,
                                                   rollout_horizon=1))
            pos = evaluate(fit.model, held_out, 12)["rollout_rmse_pos"]
            rows.append({"model": label, "window": w, "rollout_rmse_pos": pos,
                         "train_transitions": fit.transitions["train"]})
            print(f"| {label} | {w} | " + " | ".join(f"{pos[k - 1]:.3f}" for k in STEPS) + " |",
                  flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"logs": str(args.logs), "train_logs": len(train),
                               "validation_logs": len(val), "rows": rows}, indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
