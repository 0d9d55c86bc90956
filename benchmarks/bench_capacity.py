"""Sessions per server at 10 Hz: p99 step latency against the number of sessions (issue 16).

    python benchmarks/bench_capacity.py benchmarks/results/capacity.json
           [--sessions 10,20,30,40,60] [--duration 10] [--slices 4] [--workers 0,1]
           [--solver default]

One real server (``python -m service`` on 127.0.0.1) per ``--workers`` entry (``W`` sets
KOOPNAV_SESSION_WORKERS, ``W:LOAD`` also KOOPNAV_SESSION_POOL_LOAD; none: the defaults), each
with an se2_koopman model fitted on synthetic logs. For each count N, every server gets N
sessions opened as ``bench_load.py`` opens them, each stepped once (its first, cold solve is
not what a robot pays at every tick), then each stepped by its own keep-alive client every
100 ms (``bench_load``'s clients: one asyncio loop, raw streams, skip rather than burst) for
``--duration`` s in all, cut into ``--slices`` slices that alternate between the servers, so
that the machine's varying speed weighs on every configuration alike; latencies are pooled.
Reported per N and configuration: p50 / p99 / max latency, each slice's p99 and the CPU time
the hypervisor stole during it (/proc/stat), achieved rate,
errors, and the CPU per step of the server and its children (/proc); the largest N with
p99 < 50 ms, no errors and >= 95 % of the rate. The client loop shares the machine with the
servers (2 cores here): what it costs is part of what is measured. Writes the JSON and a PNG
of p99 and p50 against N next to it.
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
import numpy as np  # noqa: E402
from bench_http_step import cpu_s, fit_synthetic  # noqa: E402
from bench_load import P99_TARGET_MS, PERIOD_S, STATE, _run_point  # noqa: E402


def plot(configs: dict[str, dict[str, Any]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for w, cfg in configs.items():
        pts = cfg["points"]
        xs = [p["clients"] for p in pts]
        line, = ax.plot(xs, [p["p99_ms"] for p in pts], "o-", label=f"p99, workers={w}")
        ax.plot(xs, [p["p50_ms"] for p in pts], "s--", color=line.get_color(), alpha=0.6,
                label=f"p50, workers={w}")
    ax.axhline(P99_TARGET_MS, color="k", lw=0.8, ls=":", label="50 ms target")
    ax.set_xlabel("sessions at 10 Hz")
    ax.set_ylabel("step latency (ms)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def steal_s() -> float:
    """CPU seconds the hypervisor ran something else while this VM's CPUs wanted to run, all
    CPUs together (/proc/stat's ``steal``; 0 on bare metal): the host's share of the noise."""
    fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()
    return int(fields[8]) / os.sysconf("SC_CLK_TCK") if len(fields) > 8 else 0.0


def tree_cpu_s(pid: int) -> float:
    """CPU seconds of ``pid`` and its live children (the solver processes) so far."""
    total = cpu_s(pid)
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # exited meanwhile
        if int(fields[1]) == pid:
            total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return total


def main() -> None:
    from tests.helpers import spawn_server, stop_server

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--sessions", default="10,20,30,40,60")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--solver", default="default")
    ap.add_argument("--slices", type=int, default=4,
                    help="each count's --duration cut into this many slices, the "
                    "configurations interleaved slice by slice, latencies pooled")
    ap.add_argument("--workers", default="",
                    help="comma-separated server configurations, one server each, measured in "
                    "turn at every session count: W (KOOPNAV_SESSION_WORKERS) or W:LOAD (and "
                    "KOOPNAV_SESSION_POOL_LOAD); default: the server's defaults")
    args = ap.parse_args()
    counts = [min(int(c), 400) for c in args.sessions.split(",") if c]
    duration = min(max(args.duration, 2.0), 120.0)
    configs = [w.strip() for w in args.workers.split(",") if w.strip()] or ["default"]
    report: dict[str, Any] = {"machine": {"cpus": os.cpu_count()}, "period_s": PERIOD_S,
                              "solver": args.solver, "configs": {}}
    with tempfile.TemporaryDirectory() as tmp:
        servers: dict[str, tuple[Any, str, str]] = {}
        try:
            for w in configs:
                # the default cap (64) would refuse the larger counts
                env = {"KOOPNAV_MAX_SESSIONS": str(max(counts) + 8)}
                if w != "default":
                    workers, _, load = w.partition(":")
                    env["KOOPNAV_SESSION_WORKERS"] = workers
                    if load:
                        env["KOOPNAV_SESSION_POOL_LOAD"] = load
                proc, base = spawn_server(Path(tmp) / f"store-{w}", env=env)
                with httpx.Client(base_url=base, timeout=60) as c:
                    servers[w] = (proc, base, fit_synthetic(c, "se2_koopman"))
                report["configs"][w] = {"points": []}
            body = json.dumps({"state": STATE}).encode()
            live = list(configs)
            slices = min(max(args.slices, 1), 20)
            for n in counts:
                clients = {w: httpx.Client(base_url=servers[w][1], timeout=60) for w in live}
                paths: dict[str, list[tuple[str, bytes]]] = {}
                for w in live:
                    paths[w] = []
                    for _ in range(n):
                        create: dict[str, Any] = {"model_id": servers[w][2],
                                                  "bounds": [0, 0, 10, 10], "start": [1, 1],
                                                  "goal": [9, 9]}
                        if args.solver != "default":
                            create["solver"] = args.solver
                        r = clients[w].post("/v1/sessions", json=create)
                        r.raise_for_status()
                        paths[w].append((f"/v1/sessions/{r.json()['id']}/step", body))
                        # one step each before timing: a session's first solve builds its
                        # caches (cold start, ~10x a step), which 60 robots do not do at once
                        clients[w].post(paths[w][-1][0], content=body,
                                        headers={"content-type": "application/json"}
                                        ).raise_for_status()
                lat: dict[str, list[float]] = {w: [] for w in live}
                parts: dict[str, list[dict[str, Any]]] = {w: [] for w in live}
                cpu: dict[str, float] = dict.fromkeys(live, 0.0)
                steal: dict[str, list[float]] = {w: [] for w in live}
                for _ in range(slices):  # interleaved: host noise weighs on every config
                    for w in live:
                        proc, base = servers[w][0], servers[w][1]
                        c0, s0 = tree_cpu_s(proc.pid), steal_s()
                        parts[w].append(asyncio.run(_run_point(
                            "127.0.0.1", int(base.rsplit(":", 1)[1]), paths[w],
                            duration / slices, lat[w])))
                        cpu[w] += tree_cpu_s(proc.pid) - c0
                        steal[w].append((steal_s() - s0) / (duration / slices))
                for w in list(live):
                    done = sum(p["requests"] for p in parts[w])
                    point: dict[str, Any] = {
                        "clients": n, "duration_s": duration, "slices": slices,
                        "requests": done,
                        "achieved_hz_per_client": done / duration / max(n, 1),
                        "errors": sum(p["errors"] for p in parts[w]),
                        "error_kinds": sorted({k for p in parts[w] for k in p["error_kinds"]}),
                        "p50_ms": float(np.percentile(lat[w], 50)) if lat[w] else None,
                        "p99_ms": float(np.percentile(lat[w], 99)) if lat[w] else None,
                        "max_ms": max(lat[w]) if lat[w] else None,
                        "slice_p99_ms": [p["p99_ms"] for p in parts[w]],
                        # stolen CPU seconds per second of each slice (of 2 on 2 CPUs)
                        "slice_steal": steal[w],
                        "server_cpu_ms_per_step": 1e3 * cpu[w] / max(done, 1),
                        "load_average": os.getloadavg(),
                    }
                    report["configs"][w]["points"].append(point)
                    print(f"workers {w:>7}: {n:4d} sessions: p50 {point['p50_ms']:.1f} ms  "
                          f"p99 {point['p99_ms']:.1f} ms  "
                          f"{point['achieved_hz_per_client']:.1f} Hz  errors "
                          f"{point['errors']}  server CPU/step "
                          f"{point['server_cpu_ms_per_step']:.2f} ms", flush=True)
                    for p, _ in paths[w]:
                        clients[w].delete(p.rsplit("/", 1)[0])
                    clients[w].close()
                    if point["p99_ms"] is None or point["p99_ms"] > 8 * P99_TARGET_MS:
                        live.remove(w)  # far past the target: larger counts only take time
        finally:
            for proc, _, _ in servers.values():
                stop_server(proc)
    for w, cfg in report["configs"].items():
        ok = [p["clients"] for p in cfg["points"]
              if p["p99_ms"] is not None and p["p99_ms"] < P99_TARGET_MS and p["errors"] == 0
              and p["achieved_hz_per_client"] > 0.95 / PERIOD_S]
        cfg["max_sessions_p99_under_50ms"] = max(ok) if ok else 0
        print(f"workers {w}: max sessions with p99 < 50 ms:", cfg["max_sessions_p99_under_50ms"])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    plot(report["configs"], args.out.with_suffix(".png"),
         f"session steps, solver {args.solver}, 2 shared cores")
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
