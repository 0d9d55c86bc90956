"""Capacity of one replica against two: sessions at 10 Hz with p99 < 50 ms (docs/scaling.md).

    nice -n 10 python benchmarks/bench_cluster.py --out bench-results/cluster.json \\
        [--duration 15] [--sessions 5,10,15,20,25,30,40]

Everything on 127.0.0.1, started here and stopped at the end: a real redis-server, two
``koopnav-service`` replicas in cluster mode on one shared store, one ``koopnav-worker`` (it
fits the model), and two real HAProxy instances: one in front of replica r1 alone, one in front
of r1 and r2. So the 1- and 2-replica points pay the same balancer and Redis costs and differ
in replica count only. For each session count N the two points run back to back (1 replica,
then 2), so that whatever else the shared machine is doing weighs on both alike; the result is
the largest N meeting the target for each, and their ratio. The single-machine default (no
Redis, no balancer, in-memory sessions) is measured the same way as a reference.

A point: N clients (one asyncio loop, one keep-alive connection each, ``bench_load``'s raw
client), each with its own MPC session, ``POST /v1/sessions/{id}/step`` every 100 ms for
``--duration`` s; it meets the target when p99 < 50 ms, no error, and >= 95 % of the ticks
were sent. The load average and the busiest other processes are recorded before and after
(the machine is shared: say what else ran).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import httpx  # noqa: E402
from bench_load import P99_TARGET_MS, PERIOD_S, STATE, _run_point, wait_for_model  # noqa: E402


def _machine() -> dict[str, Any]:
    """Load average and the five busiest processes (what else is running)."""
    ps = subprocess.run(["ps", "-eo", "pcpu,etime,comm", "--sort=-pcpu"], capture_output=True,
                        text=True, timeout=10).stdout.splitlines()[1:6]
    return {"loadavg": os.getloadavg(), "cpus": os.cpu_count(), "top": [p.strip() for p in ps]}


def _meets(point: dict[str, Any]) -> bool:
    return (point["p99_ms"] is not None and point["p99_ms"] < P99_TARGET_MS
            and point["errors"] == 0
            and point["achieved_hz_per_client"] > 0.95 / PERIOD_S)


def _far_past(point: dict[str, Any]) -> bool:
    return point["p99_ms"] is None or point["p99_ms"] > 4 * P99_TARGET_MS


def _sessions(client: httpx.Client, model_id: str, n: int, solver: str) -> list[str]:
    ids = []
    for _ in range(n):
        r = client.post("/v1/sessions", json={"model_id": model_id, "bounds": [0, 0, 10, 10],
                                               "start": [1, 1], "goal": [9, 9],
                                               "solver": solver})
        r.raise_for_status()
        ids.append(r.json()["id"])
    return ids


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (``/proc/<pid>/stat``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _point(base: str, model_id: str, n: int, duration: float, solver: str,
           pids: dict[str, int]) -> dict[str, Any]:
    """One load point; ``cpu_ms_per_step``: CPU each process in ``pids`` spent per answered
    step (the cost model of docs/scaling.md)."""
    port = int(base.rsplit(":", 1)[1])
    with httpx.Client(base_url=base, timeout=30) as client:
        ids = _sessions(client, model_id, n, solver)
        body = json.dumps({"state": STATE}).encode()
        for _ in range(2):  # each replica's first step of a session decodes its config
            for sid in ids:  # and loads the model: not what is timed
                client.post(f"/v1/sessions/{sid}/step", content=body,
                            headers={"content-type": "application/json"}).raise_for_status()
        cpu0 = {k: _cpu_s(pid) for k, pid in pids.items()}
        point = asyncio.run(_run_point("127.0.0.1", port,
                                       [(f"/v1/sessions/{sid}/step", body) for sid in ids],
                                       duration))
        steps = max(1, point["requests"])
        point["cpu_ms_per_step"] = {k: round((_cpu_s(pid) - cpu0[k]) * 1000 / steps, 3)
                                    for k, pid in pids.items()}
        for sid in ids:
            client.delete(f"/v1/sessions/{sid}")
    return point


def _fit(base: str) -> str:
    from tests.helpers import npz_bytes, synthetic_trajectory

    with httpx.Client(base_url=base, timeout=60) as c:
        files = [("file", (f"l{s}.npz", npz_bytes(synthetic_trajectory(s, duration=120.0))))
                 for s in range(3)]
        r = c.post("/v1/fits", files=files,
                   data={"spec": json.dumps({"model": {"kind": "se2_koopman"}})})
        r.raise_for_status()
        return wait_for_model(c, r.json()["job_id"])


def _log(label: str, n: int, p: dict[str, Any]) -> None:
    print(f"{label:>14} {n:4d} sessions: p50 {p['p50_ms'] or float('nan'):.1f} ms  p99 "
          f"{p['p99_ms'] or float('nan'):.1f} ms  errors {p['errors']}  "
          f"({p['achieved_hz_per_client']:.1f} Hz/session)", flush=True)


def main(argv: list[str] | None = None) -> int:
    from tests.helpers import (
        haproxy,
        redis_server,
        spawn_server,
        spawn_worker,
        stop_process,
        stop_server,
    )

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="JSON result file")
    ap.add_argument("--duration", type=float, default=15.0, help="seconds per point (<= 120)")
    ap.add_argument("--sessions", default="5,10,15,20,25,30,40", help="session counts")
    ap.add_argument("--solver", default="osqp")
    ap.add_argument("--no-single-machine", action="store_true",
                    help="skip the single-machine reference")
    args = ap.parse_args(argv)
    duration = min(max(args.duration, 1.0), 120.0)
    counts = [min(int(n), 400) for n in args.sessions.split(",") if n]
    env = {"KOOPNAV_MAX_SESSIONS": "2000", "OMP_NUM_THREADS": "1"}
    result: dict[str, Any] = {"period_s": PERIOD_S, "target_p99_ms": P99_TARGET_MS,
                              "duration_s": duration, "solver": args.solver,
                              "machine_before": _machine()}
    procs: list[subprocess.Popen[bytes]] = []
    pids: dict[str, int] = {}
    with tempfile.TemporaryDirectory() as tmp, \
            redis_server(Path(tmp) / "redis", pids) as redis_url:
        store = Path(tmp) / "store"
        store.mkdir()
        cluster_env = {**env, "KOOPNAV_REDIS_URL": redis_url}
        try:
            replicas = [spawn_server(store, cluster_env) for _ in range(2)]
            procs += [p for p, _ in replicas]
            pids.update(r1=replicas[0][0].pid, r2=replicas[1][0].pid)
            worker = spawn_worker(store, redis_url, "bench-w1", env)
            procs.append(worker)
            addrs = [b.removeprefix("http://") for _, b in replicas]
            with haproxy(Path(tmp) / "lb1", addrs[:1], pids) as one, \
                    haproxy(Path(tmp) / "lb2", addrs, pids) as two:
                pids["haproxy_1"] = pids.pop(str(Path(tmp) / "lb1"))
                pids["haproxy_2"] = pids.pop(str(Path(tmp) / "lb2"))
                model_id = _fit(two)
                result["model"] = {"id": model_id, "kind": "se2_koopman"}
                points: dict[str, list[dict[str, Any]]] = {"1_replica": [], "2_replicas": []}
                past: set[str] = set()  # far past the target: larger counts only cost time
                for n in counts:  # back to back per count: drift weighs on both alike
                    for label, base in (("1_replica", one), ("2_replicas", two)):
                        if label not in past:
                            point = _point(base, model_id, n, duration, args.solver, pids)
                            _log(label, n, point)
                            points[label].append(point)
                            if _far_past(point):
                                past.add(label)
        finally:
            for p in procs:
                stop_process(p)  # its process group: a worker's work horse too
        if not args.no_single_machine:
            proc, base = spawn_server(Path(tmp) / "single", env)
            try:
                single_model = _fit(base)
                ref = []
                for n in counts:
                    point = _point(base, single_model, n, duration, args.solver,
                                   {"server": proc.pid})
                    _log("single machine", n, point)
                    ref.append(point)
                    if _far_past(point):
                        break
                points["single_machine"] = ref
            finally:
                stop_server(proc)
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
