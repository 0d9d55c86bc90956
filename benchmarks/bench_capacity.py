"""Sessions per server at 10 Hz: p99 step latency against the number of sessions (issue 16).

    python benchmarks/bench_capacity.py benchmarks/results/capacity.json
           [--sessions 10,20,30,40,60] [--duration 10] [--solver default]

One real server (``python -m service`` on 127.0.0.1), an se2_koopman model fitted on synthetic
logs, N sessions opened as ``bench_load.py`` opens them, each stepped by its own keep-alive
client every 100 ms (``bench_load``'s clients: one asyncio loop, raw streams, skip rather than
burst) for ``--duration`` s per N. Reported per N: p50 / p99 / max latency, achieved rate,
errors, and the server's CPU per step (/proc); the largest N with p99 < 50 ms, no errors and
>= 95 % of the rate. The client loop shares the machine with the server (2 cores here): what it
costs is part of what is measured. Writes the JSON and a PNG of p99 against N next to it.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import httpx  # noqa: E402
from bench_http_step import cpu_s, fit_synthetic  # noqa: E402
from bench_load import P99_TARGET_MS, PERIOD_S, STATE, _run_point  # noqa: E402


def plot(points: list[dict[str, Any]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    xs = [p["clients"] for p in points]
    ax.plot(xs, [p["p99_ms"] for p in points], "o-", label="p99")
    ax.plot(xs, [p["p50_ms"] for p in points], "s--", label="p50")
    ax.axhline(P99_TARGET_MS, color="k", lw=0.8, ls=":", label="50 ms target")
    ax.set_xlabel("sessions at 10 Hz")
    ax.set_ylabel("step latency (ms)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def main() -> None:
    from tests.helpers import spawn_server, stop_server

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--sessions", default="10,20,30,40,60")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--solver", default="default")
    args = ap.parse_args()
    counts = [min(int(c), 400) for c in args.sessions.split(",") if c]
    duration = min(max(args.duration, 2.0), 120.0)
    report: dict[str, Any] = {"machine": {"cpus": os.cpu_count()}, "period_s": PERIOD_S,
                              "solver": args.solver, "points": []}
    with tempfile.TemporaryDirectory() as tmp:
        proc, base = spawn_server(Path(tmp) / "store")
        port = int(base.rsplit(":", 1)[1])
        try:
            with httpx.Client(base_url=base, timeout=60) as c:
                model_id = fit_synthetic(c, "se2_koopman")
                body = json.dumps({"state": STATE}).encode()
                for n in counts:
                    paths = []
                    for _ in range(n):
                        create: dict[str, Any] = {"model_id": model_id,
                                                  "bounds": [0, 0, 10, 10], "start": [1, 1],
                                                  "goal": [9, 9]}
                        if args.solver != "default":
                            create["solver"] = args.solver
                        r = c.post("/v1/sessions", json=create)
                        r.raise_for_status()
                        paths.append((f"/v1/sessions/{r.json()['id']}/step", body))
                    c0 = cpu_s(proc.pid)
                    point = asyncio.run(_run_point("127.0.0.1", port, paths, duration))
                    point["server_cpu_ms_per_step"] = (1e3 * (cpu_s(proc.pid) - c0)
                                                       / max(point["requests"], 1))
                    point["load_average"] = os.getloadavg()
                    report["points"].append(point)
                    print(f"{n:4d} sessions: p50 {point['p50_ms']:.1f} ms  p99 "
                          f"{point['p99_ms']:.1f} ms  {point['achieved_hz_per_client']:.1f} Hz"
                          f"  errors {point['errors']}  server CPU/step "
                          f"{point['server_cpu_ms_per_step']:.2f} ms", flush=True)
                    for p, _ in paths:
                        c.delete(p.rsplit("/", 1)[0])
                    if point["p99_ms"] is None or point["p99_ms"] > 8 * P99_TARGET_MS:
                        break
        finally:
            stop_server(proc)
    ok = [p["clients"] for p in report["points"]
          if p["p99_ms"] is not None and p["p99_ms"] < P99_TARGET_MS and p["errors"] == 0
          and p["achieved_hz_per_client"] > 0.95 / PERIOD_S]
    report["max_sessions_p99_under_50ms"] = max(ok) if ok else 0
    print("max sessions with p99 < 50 ms:", report["max_sessions_p99_under_50ms"])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    plot(report["points"], args.out.with_suffix(".png"),
         f"session steps, solver {args.solver}, 2 shared cores")
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
