"""Capacity of one replica against two: sessions at 10 Hz with p99 < 50 ms (docs/scaling.md).

    nice -n 10 python benchmarks/bench_cluster.py --out bench-results/cluster.json \\
        [--duration 15] [--slices 5] [--sessions 2,4,6,8,10,12,15,20]

Everything on 127.0.0.1, started here and stopped at the end: a real redis-server, two
``koopnav-service`` replicas in cluster mode on one shared store, one ``koopnav-worker`` (it
fits the model), two real HAProxy instances (one in front of replica r1 alone, one in front of
r1 and r2, so the 1- and 2-replica configurations pay the same balancer and Redis costs and
differ in replica count only), and a single-machine server (no Redis, no balancer: the
default) as the reference.

For each session count N, each configuration gets N clients (one asyncio loop, one keep-alive
connection each, ``bench_load``'s raw client), each with its own MPC session, ``POST
/v1/sessions/{id}/step`` every 100 ms, for ``--duration`` s in all, cut into ``--slices``
interleaved slices (1 replica, 2 replicas, single machine, 1 replica, ...): the machine is
shared, and whatever else runs on it weighs on every configuration alike. Latencies are pooled
over the slices. A configuration meets the target when p99 < 50 ms, no error, and >= 95 % of
the ticks were sent; the result is the largest N meeting it, per configuration, and the ratio
2 replicas / 1 replica. CPU per answered step of each process (``/proc/<pid>/stat``) and the
load average and busiest processes before and after are recorded too.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import httpx  # noqa: E402
import numpy as np  # noqa: E402
from bench_load import P99_TARGET_MS, PERIOD_S, STATE, _client, wait_for_model  # noqa: E402

CONFIGS = ("1_replica", "2_replicas", "single_machine")


def _machine() -> dict[str, Any]:
    """Load average and the five busiest processes (what else is running)."""
    ps = subprocess.run(["ps", "-eo", "pcpu,etime,comm", "--sort=-pcpu"], capture_output=True,
                        text=True, timeout=10).stdout.splitlines()[1:6]
    return {"loadavg": os.getloadavg(), "cpus": os.cpu_count(), "top": [p.strip() for p in ps]}


def _meets(point: dict[str, Any]) -> bool:
    return (point["p99_ms"] is not None and point["p99_ms"] < P99_TARGET_MS
            and point["errors"] == 0
            and point["achieved_hz_per_client"] > 0.95 / PERIOD_S)


def _given_up(points: list[dict[str, Any]]) -> bool:
    """Two counts in a row far past the target (p99 > 4x): larger counts only cost time (one
    such count alone may be the shared machine's noise)."""
    return len(points) >= 2 and all((p["p99_ms"] or 1e9) > 4 * P99_TARGET_MS
                                    for p in points[-2:])


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (``/proc/<pid>/stat``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _sessions(base: str, model_id: str, n: int, solver: str) -> list[tuple[str, bytes]]:
    """``n`` fresh sessions, each stepped twice (every replica's first step of a session
    decodes its config and loads the model: not what is timed); their step paths and body."""
    body = json.dumps({"state": STATE}).encode()
    out = []
    with httpx.Client(base_url=base, timeout=30) as c:
        for _ in range(n):
            r = c.post("/v1/sessions", json={"model_id": model_id, "bounds": [0, 0, 10, 10],
                                              "start": [1, 1], "goal": [9, 9],
                                              "solver": solver})
            r.raise_for_status()
            out.append((f"/v1/sessions/{r.json()['id']}/step", body))
        for _ in range(2):
            for path, b in out:
                c.post(path, content=b,
                       headers={"content-type": "application/json"}).raise_for_status()
    return out


def _delete(base: str, steps: list[tuple[str, bytes]]) -> None:
    with httpx.Client(base_url=base, timeout=30) as c:
        for path, _ in steps:
            c.delete(path.removesuffix("/step"))


async def _slice(base: str, steps: list[tuple[str, bytes]], seconds: float,
                 lat: list[float], errors: list[str]) -> None:
    port = int(base.rsplit(":", 1)[1])
    stop_at = time.perf_counter() + seconds
    n = len(steps)
    await asyncio.gather(*[_client("127.0.0.1", port, p, b, stop_at, lat, errors,
                                   PERIOD_S * i / max(n, 1)) for i, (p, b) in enumerate(steps)])


def _summary(n: int, seconds: float, lat: list[float], errors: list[str],
             cpu: dict[str, float]) -> dict[str, Any]:
    steps = max(1, len(lat))
    return {
        "clients": n, "duration_s": seconds, "requests": len(lat), "errors": len(errors),
        "error_kinds": sorted(set(errors))[:5],
        "achieved_hz_per_client": len(lat) / seconds / max(n, 1),
        "p50_ms": float(np.percentile(lat, 50)) if lat else None,
        "p99_ms": float(np.percentile(lat, 99)) if lat else None,
        "max_ms": max(lat) if lat else None,
        "cpu_ms_per_step": {k: round(v * 1000 / steps, 3) for k, v in cpu.items()},
    }


def _count(targets: dict[str, tuple[str, str]], n: int, duration: float, slices: int,
           solver: str, pids: dict[str, int]) -> dict[str, dict[str, Any]]:
    """All configurations at ``n`` sessions, interleaved slice by slice (module doc)."""
    steps = {k: _sessions(base, mid, n, solver) for k, (base, mid) in targets.items()}
    lat: dict[str, list[float]] = {k: [] for k in targets}
    errors: dict[str, list[str]] = {k: [] for k in targets}
    cpu = {k: dict.fromkeys(pids, 0.0) for k in targets}
    seconds = duration / slices
    for _ in range(slices):
        for k, (base, _) in targets.items():
            before = {p: _cpu_s(pid) for p, pid in pids.items()}
            asyncio.run(asyncio.wait_for(_slice(base, steps[k], seconds, lat[k], errors[k]),
                                         seconds + 30))
            for p, pid in pids.items():
                cpu[k][p] += _cpu_s(pid) - before[p]
    for k, (base, _) in targets.items():
        _delete(base, steps[k])
    return {k: _summary(n, duration, lat[k], errors[k], cpu[k]) for k in targets}


def _fit(base: str) -> str:
    from tests.helpers import npz_bytes, synthetic_trajectory

    with httpx.Client(base_url=base, timeout=60) as c:
        files = [("file", (f"l{s}.npz", npz_bytes(synthetic_trajectory(s, duration=120.0))))
                 for s in range(3)]
        r = c.post("/v1/fits", files=files,
                   data={"spec": json.dumps({"model": {"kind": "se2_koopman"}})})
        r.raise_for_status()
        return wait_for_model(c, r.json()["job_id"])


def main(argv: list[str] | None = None) -> int:
    from tests.helpers import haproxy, redis_server, spawn_server, spawn_worker, stop_process

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="JSON result file")
    ap.add_argument("--duration", type=float, default=15.0,
                    help="seconds per configuration and count (<= 120)")
    ap.add_argument("--slices", type=int, default=5, help="interleaved slices per count")
    ap.add_argument("--sessions", default="2,4,6,8,10,12,15,20", help="session counts")
    ap.add_argument("--solver", default="osqp")
    args = ap.parse_args(argv)
    duration = min(max(args.duration, 1.0), 120.0)
    slices = min(max(args.slices, 1), 20)
    counts = [min(int(n), 400) for n in args.sessions.split(",") if n]
    env = {"KOOPNAV_MAX_SESSIONS": "2000", "OMP_NUM_THREADS": "1"}
    result: dict[str, Any] = {"period_s": PERIOD_S, "target_p99_ms": P99_TARGET_MS,
                              "duration_s": duration, "slices": slices, "solver": args.solver,
                              "argv": sys.argv[1:], "machine_before": _machine()}
    procs: list[subprocess.Popen[bytes]] = []
    pids: dict[str, int] = {}
    points: dict[str, list[dict[str, Any]]] = {k: [] for k in CONFIGS}
    with tempfile.TemporaryDirectory() as tmp, \
            redis_server(Path(tmp) / "redis", pids) as redis_url:
        store = Path(tmp) / "store"
        store.mkdir()
        try:
            replicas = [spawn_server(store, {**env, "KOOPNAV_REDIS_URL": redis_url})
                        for _ in range(2)]
            single, single_url = spawn_server(Path(tmp) / "single", env)
            procs += [p for p, _ in replicas] + [single]
            procs.append(spawn_worker(store, redis_url, "bench-w1", env))
            pids.update(r1=replicas[0][0].pid, r2=replicas[1][0].pid, single=single.pid)
            addrs = [b.removeprefix("http://") for _, b in replicas]
            with haproxy(Path(tmp) / "lb1", addrs[:1], pids) as one, \
                    haproxy(Path(tmp) / "lb2", addrs, pids) as two:
                pids["haproxy_1"] = pids.pop(str(Path(tmp) / "lb1"))
                pids["haproxy_2"] = pids.pop(str(Path(tmp) / "lb2"))
                shared_model = _fit(two)
                targets = {"1_replica": (one, shared_model), "2_replicas": (two, shared_model),
                           "single_machine": (single_url, _fit(single_url))}
                for n in counts:
                    live = {k: v for k, v in targets.items() if not _given_up(points[k])}
                    if not live:
                        break
                    for k, point in _count(live, n, duration, slices, args.solver,
                                           pids).items():
                        points[k].append(point)
                        print(f"{k:>15} {n:4d} sessions: p50 {point['p50_ms'] or 0:.1f} ms  "
                              f"p99 {point['p99_ms'] or 0:.1f} ms  errors {point['errors']}  "
                              f"({point['achieved_hz_per_client']:.1f} Hz/session)", flush=True)
        finally:
            for p in procs:
                stop_process(p)  # its process group: a worker's work horse too
    best = {k: max([p["clients"] for p in v if _meets(p)], default=0)
            for k, v in points.items()}
    result.update(points=points, max_sessions_p99_under_50ms=best,
                  ratio_2_over_1=(best["2_replicas"] / best["1_replica"]
                                  if best["1_replica"] else None),
                  machine_after=_machine())
    print(f"max sessions at 10 Hz with p99 < {P99_TARGET_MS:g} ms: {best}; ratio 2/1 = "
          f"{result['ratio_2_over_1']}", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
