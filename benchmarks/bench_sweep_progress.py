"""Where a sweep's time goes, stage by stage, against the progress it reports.

Runs ``service.koopman.fitting.run_sweep`` (the code path of ``POST /v1/sweeps``) in process, one
BLAS thread, with a progress callback that records (CPU time, wall time, fraction, message), then
prints for every stage (each family's sums pass, each grid member) its CPU seconds, its expected
seconds from ``service.koopman.fitting.stage_costs`` and their ratio, and the median ratio per
kind. CPU time, not wall time: on a shared machine the wall time of a niced process says more
about the neighbours than about the work. The ``COST_*`` weights in ``fitting.py`` were set so
that these ratios are about 1 (the comment above them says from which runs). Also reported: the
fraction shown when the closed-form part ended (the first MLP stage started) against the share
of the CPU time (and of the wall time) spent until then.

Data: ``--logs DIR`` (CSV/NPZ logs, e.g. from ``koopnav-sim collect``), or synthetic walking
logs (random held commands through a first-order lag plus a gait sway; the same sizes as G1
logs at 50 Hz, which is what the costs depend on).

Usage: nice -n 10 python benchmarks/bench_sweep_progress.py [--logs DIR | --synthetic 8
       --duration 150] [--epochs 400] [--mlp-samples 200000]
       [--out bench-results/sweep_progress.json]
"""

from __future__ import annotations

import os

# one BLAS thread, as in the fit workers (threadpoolctl): CPU time is then one core's work
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from service.koopman.fitting import run_sweep, stage_costs, sweep_specs
from service.koopman.spec import DatasetSpec, ModelSpec
from service.koopman.trajectory import Trajectory
from service.logs import parse_log


def synthetic(seed: int, duration: float, rate: float = 50.0) -> Trajectory:
    """A walking-base stand-in: body velocities follow commands held 0.5 s with a 0.3 s lag,
    plus a gait sway of period 0.8 s; the pose integrates the body velocities."""
    rng = np.random.default_rng(seed)
    n = round(duration * rate) + 1
    t = np.arange(n) / rate
    k = (t / 0.5).astype(int)
    cmd = rng.uniform([-0.8, -0.3, -0.8], [0.8, 0.3, 0.8], size=(k.max() + 1, 3))[k]
    phase = np.mod(t / 0.8, 1.0)
    x = np.zeros((n, 6))
    v, p = np.zeros(3), np.zeros(3)
    for i in range(n):
        x[i, :3] = p
        x[i, 3:] = v + 0.03 * np.array([np.sin(2 * np.pi * phase[i]), 0.0, 0.0])
        v = v + (cmd[i] - v) / (0.3 * rate)
        c, s = np.cos(p[2]), np.sin(p[2])
        p = p + np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]]) / rate
    return Trajectory(t=t, state=x, command=cmd, phase=phase)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", type=Path, default=None, help="folder of CSV/NPZ logs")
    ap.add_argument("--synthetic", type=int, default=8, help="synthetic logs (without --logs)")
    ap.add_argument("--duration", type=float, default=150.0, help="seconds per synthetic log")
    ap.add_argument("--epochs", type=int, default=400, help="MLP epochs")
    ap.add_argument("--mlp-samples", type=int, default=200_000, help="MLP max_train_samples")
    ap.add_argument("--window-stride", type=int, default=1, help="dataset window stride")
    ap.add_argument("--out", type=Path, default=Path("bench-results/sweep_progress.json"),
                    help="JSON result")
    args = ap.parse_args()
    if args.logs:
        files = sorted(args.logs.glob("*.csv")) + sorted(args.logs.glob("*.npz"))
        trajs = [parse_log(f.read_bytes(), f.name, max_samples=10_000_000) for f in files]
    else:
        trajs = [synthetic(s, args.duration) for s in range(args.synthetic)]
    ds = DatasetSpec(window_stride=args.window_stride, validation_fraction=0.2, seed=0)
    base = ModelSpec(epochs=args.epochs, max_train_samples=args.mlp_samples)

    torch_loaded = "torch" in sys.modules  # as run_sweep's own estimate sees it
    events: list[tuple[float, float, float, str]] = []  # cpu, wall, fraction, message
    c0, t0 = time.process_time(), time.perf_counter()
    results = run_sweep(trajs, ds, base, progress=lambda f, m: events.append(
        (time.process_time() - c0, time.perf_counter() - t0, f, m)))
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0

    # stage starts: a new "fitting ..." message, or an "accumulating k/n" count going back
    starts: list[tuple[float, float, float, str]] = []
    prev_k = -1
    for c, t, f, m in events:
        if m.startswith("fitting"):
            key = m.rsplit(" (", 1)[0]
        elif m.startswith("accumulating"):
            k = int(m.split()[1].split("/")[0])
            key = "accumulating" if prev_k < 0 or k > prev_k else "accumulating (next family)"
            prev_k = k
            if starts and starts[-1][3].startswith("accumulating") and key == "accumulating":
                continue
        else:
            continue
        if not starts or starts[-1][3] != key:
            starts.append((c, t, f, key))
    ends = [(s[0], s[1]) for s in starts[1:]] + [(cpu, wall)]

    specs = sweep_specs(base, True)
    n_train = results[0].transitions["train"]
    n_val = results[0].transitions["validation"] or n_train
    costs = stage_costs(specs, n_train, n_val, ds, torch_loaded=torch_loaded)
    expected = [*costs.sums.values(), *costs.members]
    rows: list[dict[str, Any]] = []
    for (c, t, f, key), (c1, t1), e in zip(starts, ends, expected, strict=True):
        rows.append({"stage": key, "cpu_s": c1 - c, "wall_s": t1 - t, "fraction_at_start": f,
                     "expected_s": e, "ratio": (c1 - c) / e})
    first_mlp = next(i for i, r in enumerate(rows) if r["stage"].startswith("fitting MLP"))
    by_kind: dict[str, list[float]] = {}
    for r in rows:
        kind = r["stage"].removeprefix("fitting ").split(" (")[0].split("-PA")[0]
        by_kind.setdefault(kind.split("-NP")[0], []).append(r["ratio"])
    out = {
        "logs": len(trajs), "train_transitions": n_train, "validation_transitions": n_val,
        "epochs": args.epochs, "mlp_samples": args.mlp_samples, "cpu_s": cpu, "wall_s": wall,
        "closed_form_share_of_cpu": starts[first_mlp][0] / cpu,
        "closed_form_share_of_wall": starts[first_mlp][1] / wall,
        "fraction_shown_when_closed_form_done": rows[first_mlp]["fraction_at_start"],
        "median_cpu_per_expected_s": {k: statistics.median(v) for k, v in by_kind.items()},
        "stages": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    for r in rows:
        print(f"{r['stage']:42s} cpu {r['cpu_s']:8.3f} s  expected {r['expected_s']:8.3f} s  "
              f"ratio {r['ratio']:6.2f}  at {r['fraction_at_start']:.3f}")
    print(json.dumps({k: v for k, v in out.items() if k != "stages"}, indent=2))


if __name__ == "__main__":
    main()
