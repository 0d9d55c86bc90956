"""Load benchmark: many clients at 10 Hz against a real server on 127.0.0.1.

    python benchmarks/bench_load.py --out load.json [--duration 20] [--clients 5,10,20,40]

What it measures (every loop bounded by count and wall-clock time; 127.0.0.1 only):

1. ``predict``: N clients, each ``POST /v1/models/{id}/predict`` (12 commands) every 100 ms,
   for ``--duration`` s per N; p50/p99 latency, errors; the largest N with p99 < 50 ms.
2. ``sessions`` (if the server has ``/v1/sessions``): N clients, each with its own MPC session,
   ``POST /v1/sessions/{id}/step`` every 100 ms; same figures.
3. ``contention``: predict latency at ``--contention-clients`` clients, idle and while two fit
   jobs run (the server gets 2 fit workers); p99 ratio loaded / idle.

Clients are one asyncio loop with one keep-alive HTTP/1.1 connection each, written on raw
streams: an HTTP library would cost more CPU than the server on this 2-core machine and skew
what is measured. A client that falls behind skips ticks rather than bursting to catch up, and
latency is measured from send to full response.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import httpx  # noqa: E402
import numpy as np  # noqa: E402

PERIOD_S = 0.1  # 10 Hz per client
P99_TARGET_MS = 50.0
STATE = {"px": 1.0, "py": 1.0, "yaw": 0.0, "vx": 0.2, "vy": 0.0, "wz": 0.0, "phase": 0.3}


def _percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


class Conn:
    """One keep-alive HTTP/1.1 connection sending JSON POSTs (just enough for our server)."""

    def __init__(self, host: str, port: int) -> None:
        self.host, self.port = host, port
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None

    async def post(self, path: str, body: bytes, timeout: float = 5.0) -> int:
        if self.writer is None:
            self.reader, self.writer = await asyncio.open_connection(self.host, self.port)
        assert self.reader is not None
        head = (
            f"POST {path} HTTP/1.1\r\nHost: {self.host}\r\nContent-Type: application/json\r\n"
            f"Content-Length: {len(body)}\r\n\r\n"
        ).encode()
        self.writer.write(head + body)
        return await asyncio.wait_for(self._read_response(), timeout)

    async def _read_response(self) -> int:
        assert self.reader is not None
        status_line = await self.reader.readline()
        if not status_line:
            raise ConnectionError("server closed the connection")
        status = int(status_line.split()[1])
        length = 0
        while True:
            line = await self.reader.readline()
            if line in (b"\r\n", b""):
                break
            name, _, value = line.partition(b":")
            if name.strip().lower() == b"content-length":
                length = int(value)
        await self.reader.readexactly(length)
        return status

    async def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            with contextlib.suppress(OSError):
                await self.writer.wait_closed()
            self.writer = None


async def _client(
    host: str, port: int, path: str, body: bytes, stop_at: float, out: list[float],
    errors: list[str], start_delay: float,
) -> None:
    conn = Conn(host, port)
    await asyncio.sleep(start_delay)  # spread the clients over one period
    next_t = time.perf_counter()
    try:
        while (now := time.perf_counter()) < stop_at:
            if now < next_t:
                await asyncio.sleep(next_t - now)
            t0 = time.perf_counter()
            try:
                status = await conn.post(path, body)
                if status != 200:
                    errors.append(f"http {status}")
                else:
                    out.append((time.perf_counter() - t0) * 1000.0)
            except (OSError, TimeoutError, ConnectionError, ValueError, IndexError) as exc:
                errors.append(type(exc).__name__)
                await conn.close()
            next_t = max(next_t + PERIOD_S, time.perf_counter())  # skip, never burst
    finally:
        await conn.close()


async def _run_point(
    host: str, port: int, paths_bodies: list[tuple[str, bytes]], duration: float,
    lat: list[float] | None = None,
) -> dict[str, Any]:
    """Every path stepped every PERIOD_S for ``duration`` s; ``lat`` (if given) gets the
    latencies (ms) appended, for pooling several runs."""
    lat = [] if lat is None else lat
    first = len(lat)
    errors: list[str] = []
    stop_at = time.perf_counter() + duration
    n = len(paths_bodies)
    tasks = [
        _client(host, port, p, b, stop_at, lat, errors, PERIOD_S * i / max(n, 1))
        for i, (p, b) in enumerate(paths_bodies)
    ]
    await asyncio.wait_for(asyncio.gather(*tasks), duration + 30)
    expected = n * duration / PERIOD_S
    done = len(lat) - first
    return {
        "clients": n,
        "duration_s": duration,
        "requests": done,
        "achieved_hz_per_client": done / duration / max(n, 1),
        "expected_requests": int(expected),
        "errors": len(errors),
        "error_kinds": sorted(set(errors))[:5],
        "p50_ms": _percentile(lat[first:], 50),
        "p99_ms": _percentile(lat[first:], 99),
        "max_ms": max(lat[first:]) if done else None,
    }


def _sweep(host: str, port: int, make: Any, counts: list[int], duration: float,
           label: str) -> dict[str, Any]:
    points = []
    for n in counts:
        point = asyncio.run(_run_point(host, port, make(n), duration))
        print(f"{label} {n:4d} clients: p50 {point['p50_ms']:.1f} ms  p99 {point['p99_ms']:.1f} "
              f"ms  errors {point['errors']}  ({point['achieved_hz_per_client']:.1f} Hz/client)",
              flush=True)
        points.append(point)
        if point["p99_ms"] is None or point["p99_ms"] > 4 * P99_TARGET_MS:
            break  # far past the target: larger counts only cost time
    ok = [p["clients"] for p in points
          if p["p99_ms"] is not None and p["p99_ms"] < P99_TARGET_MS and p["errors"] == 0
          and p["achieved_hz_per_client"] > 0.95 / PERIOD_S]
    return {"points": points, "max_clients_p99_under_50ms": max(ok) if ok else 0}


def wait_for_model(c: httpx.Client, job_id: str) -> str:
    """Poll a fit job (at most 5 min); its model id (AssertionError if it failed)."""
    for _ in range(1200):
        job = c.get(f"/v1/jobs/{job_id}").json()
        if job["status"] in ("succeeded", "failed", "cancelled"):
            break
        time.sleep(0.25)
    assert job["status"] == "succeeded", job
    return str(job["model_id"])


def main(argv: list[str] | None = None) -> int:
    from tests.helpers import npz_bytes, spawn_server, stop_server, synthetic_trajectory

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="JSON result file")
    ap.add_argument("--duration", type=float, default=20.0, help="seconds per point (<= 120)")
    ap.add_argument("--clients", default="5,10,20,40,80", help="client counts (each <= 400)")
    ap.add_argument("--session-clients", default="2,5,10,20", help="'' to skip sessions")
    ap.add_argument("--contention-clients", type=int, default=10)
    ap.add_argument("--kind", default="se2_koopman", help="model kind for predict/sessions")
    ap.add_argument("--solver", default="osqp", help="MPC solver of the sessions")
    ap.add_argument("--contention-endpoint", choices=("predict", "sessions"),
                    default="sessions", help="what is timed while two fits run")
    ap.add_argument("--worker-nice", type=int, default=10,
                    help="KOOPNAV_FIT_WORKER_NICE of the server (0: fits compete as equals)")
    args = ap.parse_args(argv)
    duration = min(max(args.duration, 1.0), 120.0)
    counts = [min(int(c), 400) for c in args.clients.split(",") if c]
    session_counts = [min(int(c), 400) for c in args.session_clients.split(",") if c]

    result: dict[str, Any] = {"machine": {"cpus": os.cpu_count()}, "period_s": PERIOD_S,
                              "kind": args.kind, "solver": args.solver,
                              "worker_nice": args.worker_nice}
    with tempfile.TemporaryDirectory() as tmp:
        proc, base = spawn_server(Path(tmp) / "store", env={"KOOPNAV_MAX_FIT_WORKERS": "2",
                                     "KOOPNAV_FIT_WORKER_NICE": str(args.worker_nice)})
        port = int(base.rsplit(":", 1)[1])
        try:
            with httpx.Client(base_url=base, timeout=60) as c:
                ids = []
                for s in range(3):
                    data = npz_bytes(synthetic_trajectory(s, duration=120.0))
                    r = c.post("/v1/logs", files={"file": (f"l{s}.npz", data)})
                    r.raise_for_status()
                    ids.append(r.json()["id"])
                r = c.post("/v1/fits", json={"logs": ids, "model": {"kind": args.kind}})
                r.raise_for_status()
                model_id = wait_for_model(c, r.json()["job_id"])
                result["model"] = {"id": model_id, "kind": args.kind}

                predict_path = f"/v1/models/{model_id}/predict"
                predict_body = json.dumps(
                    {"state": STATE, "commands": [[0.4, 0.0, 0.1]] * 12}
                ).encode()

                def make_predict(n: int) -> list[tuple[str, bytes]]:
                    return [(predict_path, predict_body)] * n

                for _ in range(20):  # warm-up: model cache, imports, first-request paths
                    c.post(predict_path, content=predict_body,
                           headers={"content-type": "application/json"}).raise_for_status()

                result["predict"] = _sweep("127.0.0.1", port, make_predict, counts, duration,
                                           "predict")

                def make_sessions(n: int) -> list[tuple[str, bytes]]:
                    out = []
                    for _ in range(n):
                        r = c.post("/v1/sessions", json={
                            "model_id": model_id, "bounds": [0, 0, 10, 10],
                            "start": [1, 1], "goal": [9, 9], "solver": args.solver})
                        r.raise_for_status()
                        body = json.dumps({"state": STATE}).encode()
                        out.append((f"/v1/sessions/{r.json()['id']}/step", body))
                    return out

                if session_counts:
                    result["sessions"] = _sweep("127.0.0.1", port, make_sessions,
                                                session_counts, duration, "sessions")
                else:
                    result["sessions"] = None

                n = args.contention_clients
                make = make_sessions if args.contention_endpoint == "sessions" else make_predict
                idle = asyncio.run(_run_point("127.0.0.1", port, make(n), duration))
                fits = []
                for _ in range(2):
                    # MLP fits: minutes of sustained CPU, so they outlast the window (the
                    # statuses after the window are recorded to prove it).
                    r = c.post("/v1/fits", json={"logs": ids, "window_stride": 1,
                                                 "model": {"kind": "mlp",
                                                           "max_train_samples": 50_000}})
                    r.raise_for_status()
                    fits.append(r.json()["job_id"])
                for _ in range(400):  # both running (<= 100 s)
                    if all(c.get(f"/v1/jobs/{j}").json()["status"] == "running" for j in fits):
                        break
                    time.sleep(0.25)
                busy = asyncio.run(_run_point("127.0.0.1", port, make(n), duration))
                states = [c.get(f"/v1/jobs/{j}").json()["status"] for j in fits]
                ratio = (busy["p99_ms"] / idle["p99_ms"]
                         if busy["p99_ms"] and idle["p99_ms"] else math.nan)
                result["contention"] = {
                    "endpoint": args.contention_endpoint, "clients": n, "idle": idle,
                    "two_fits_running": busy,
                    "fit_status_after": states, "p99_ratio": ratio,
                    "p50_ratio": (busy["p50_ms"] / idle["p50_ms"]
                                  if busy["p50_ms"] and idle["p50_ms"] else math.nan),
                }
                print(f"contention ({args.contention_endpoint}) {n} clients: idle p99 "
                      f"{idle['p99_ms']:.1f} ms, with 2 fits "
                      f"p99 {busy['p99_ms']:.1f} ms (ratio {ratio:.2f}); fits {states}",
                      flush=True)
        finally:
            stop_server(proc)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2, allow_nan=True) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
