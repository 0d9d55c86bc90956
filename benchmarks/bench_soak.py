"""Soak benchmark: mixed traffic against one real server on 127.0.0.1 for a bounded time.

    python benchmarks/bench_soak.py --out bench-results/soak.json [--duration 120]

Runs, all at once, for ``--duration`` seconds (every loop bounded by that wall clock; traffic to
127.0.0.1 only; the server is started here, with auth on, and stopped at the end):

* ``sessions``: ``--sessions`` MPC sessions, each stepped at 10 Hz (the robot's control rate);
* ``healthz``: ``GET /healthz`` at 5 Hz (what a container probe does);
* ``uploads``: a 60 s log (CSV or NPZ, alternating) every 2 s;
* ``fits``: a fit of the uploaded logs every 10 s (linear and koopman, alternating), polled;
* ``bad``: 10 hostile requests per second (malformed and deeply nested JSON, numbers of 1e308,
  no token, a wrong token, unknown and path-like ids, an NPZ bomb, an oversized body), each of
  which must get its 4xx;
* ``idle``: ``--idle`` connections opened at the start that never send a byte, re-opened when
  the server closes them.

Reports p50/p99 (ms) of session steps and of ``/healthz``, and the count of errors on good
requests (anything but the expected 2xx) and of bad requests answered with anything but a 4xx;
both must be 0. Writes everything to ``--out`` as JSON.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import socket
import sys
import tempfile
import threading
import time
import zipfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import httpx  # noqa: E402
import numpy as np  # noqa: E402

from tests.helpers import (  # noqa: E402
    csv_bytes,
    npz_bytes,
    spawn_server,
    stop_server,
    synthetic_trajectory,
)

TOKEN = "soak-benchmark-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
STATE = {"px": 0.0, "py": 0.0, "yaw": 0.0, "vx": 0.2, "vy": 0.0, "wz": 0.0, "phase": 0.3}


class Tally:
    """Latencies and error counts, shared by the traffic threads."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.latency: dict[str, list[float]] = {}
        self.good_errors: dict[str, list[str]] = {}
        self.bad_not_4xx: list[str] = []
        self.counts: dict[str, int] = {}

    def ok(self, kind: str, ms: float | None = None) -> None:
        with self.lock:
            self.counts[kind] = self.counts.get(kind, 0) + 1
            if ms is not None:
                self.latency.setdefault(kind, []).append(ms)

    def error(self, kind: str, what: str) -> None:
        with self.lock:
            self.counts[kind] = self.counts.get(kind, 0) + 1
            self.good_errors.setdefault(kind, []).append(what[:200])


def _timed(fn: Any) -> tuple[Any, float]:
    t0 = time.perf_counter()
    out = fn()
    return out, 1e3 * (time.perf_counter() - t0)


def _bomb() -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z, z.open("t", "w") as f:
        f.write(b"\x93NUMPY" + bytes(200_000_000 // 1000))  # small: the guard answers first
    return buf.getvalue()


def sessions_loop(base: str, model_id: str, stop: float, tally: Tally) -> None:
    with httpx.Client(base_url=base, headers=AUTH, timeout=10) as c:
        r = c.post("/v1/sessions", json={"model_id": model_id,
                                         "path": [[0, 0], [3, 0], [3, 3], [0, 3], [0, 0]]})
        if r.status_code != 201:
            tally.error("session_create", r.text)
            return
        sid = r.json()["id"]
        next_t = time.monotonic()
        while time.monotonic() < stop:
            r, ms = _timed(lambda: c.post(f"/v1/sessions/{sid}/step", json={"state": STATE}))
            if r.status_code == 200:
                tally.ok("step", ms)
            else:
                tally.error("step", f"{r.status_code} {r.text}")
            next_t += 0.1
            time.sleep(max(0.0, next_t - time.monotonic()))
            next_t = max(next_t, time.monotonic() - 0.1)  # fall behind: skip, never burst


def healthz_loop(base: str, stop: float, tally: Tally) -> None:
    with httpx.Client(base_url=base, timeout=10) as c:
        while time.monotonic() < stop:
            r, ms = _timed(lambda: c.get("/healthz"))
            if r.status_code == 200:
                tally.ok("healthz", ms)
            else:
                tally.error("healthz", f"{r.status_code} {r.text}")
            time.sleep(0.2)


def uploads_and_fits_loop(base: str, stop: float, tally: Tally) -> None:
    with httpx.Client(base_url=base, headers=AUTH, timeout=60) as c:
        ids: list[str] = []
        k = 0
        last_fit = 0.0
        jobs: list[str] = []
        while time.monotonic() < stop:
            traj = synthetic_trajectory(100 + k, duration=60.0)
            name, data = (f"s{k}.csv", csv_bytes(traj)) if k % 2 else (f"s{k}.npz",
                                                                       npz_bytes(traj))
            r = c.post("/v1/logs", files={"file": (name, data)})
            if r.status_code == 201:
                tally.ok("upload")
                ids.append(r.json()["id"])
            else:
                tally.error("upload", f"{r.status_code} {r.text}")
            k += 1
            if len(ids) >= 2 and time.monotonic() - last_fit > 10:
                model = {"kind": "linear"} if k % 2 else {"kind": "koopman", "poly_degree": 2}
                r = c.post("/v1/fits", json={"logs": ids[-2:], "model": model, "window": 8})
                if r.status_code == 202:
                    tally.ok("fit_submit")
                    jobs.append(r.json()["job_id"])
                elif r.status_code == 429:
                    tally.ok("fit_queue_full")  # a documented answer, not an error
                else:
                    tally.error("fit_submit", f"{r.status_code} {r.text}")
                last_fit = time.monotonic()
            for job in list(jobs):
                st = c.get(f"/v1/jobs/{job}").json()
                if st["status"] == "succeeded":
                    tally.ok("fit_done")
                    jobs.remove(job)
                elif st["status"] == "failed":
                    tally.error("fit_done", str(st["error"]))
                    jobs.remove(job)
            time.sleep(2.0)


def bad_loop(base: str, stop: float, tally: Tally) -> None:
    deep = "[" * 50_000 + "]" * 50_000
    huge = {"bounds": [-1e308, -1e308, 1e308, 1e308], "start": [0, 0], "goal": [1, 1]}
    bomb = _bomb()
    js = {**AUTH, "content-type": "application/json"}
    requests: list[tuple[str, str, dict[str, Any]]] = [
        ("POST", "/v1/plan", {"content": b"{nope", "headers": js}),
        ("POST", "/v1/fits", {"content": deep, "headers": js}),
        ("POST", "/v1/plan", {"json": huge, "headers": AUTH}),
        ("GET", "/v1/models", {}),  # no token
        ("GET", "/v1/models", {"headers": {"Authorization": "Bearer wrong-token-000000000"}}),
        ("GET", "/v1/logs/..%2F..%2Fetc%2Fpasswd", {"headers": AUTH}),
        ("GET", "/v1/jobs/job_000000000000", {"headers": AUTH}),
        ("POST", "/v1/logs", {"files": {"file": ("b.npz", bomb)}, "headers": AUTH}),
        ("POST", "/v1/mpc", {"content": b"x" * 2_000_000, "headers": js}),
        ("POST", "/v1/fits", {"json": {"logs": ["log_000000000000"], "seed": -1},
                              "headers": AUTH}),
    ]
    with httpx.Client(base_url=base, timeout=30) as c:
        i = 0
        while time.monotonic() < stop:
            method, path, kwargs = requests[i % len(requests)]
            try:
                r = c.request(method, path, **kwargs)
                code = r.status_code
            except httpx.TransportError as exc:  # a 413 closes the connection: reconnect
                code = 0
                c.close()
                c = httpx.Client(base_url=base, timeout=30)
                tally.bad_not_4xx.append(f"{method} {path}: {type(exc).__name__}")
            if 400 <= code < 500:
                tally.ok("bad")
            elif code:
                tally.bad_not_4xx.append(f"{method} {path}: {code}")
            i += 1
            time.sleep(0.1)


def idle_loop(port: int, n: int, stop: float, tally: Tally) -> None:
    socks: list[socket.socket] = []
    reopened = 0
    while time.monotonic() < stop:
        socks = [s for s in socks if s.fileno() != -1]
        while len(socks) < n:
            try:
                socks.append(socket.create_connection(("127.0.0.1", port), timeout=5))
                reopened += 1
            except OSError:
                break
        # a closed-by-server socket reads b"" without blocking
        for s in list(socks):
            s.setblocking(False)
            try:
                if s.recv(1) == b"":
                    s.close()
            except BlockingIOError:
                pass
            except OSError:
                s.close()
        time.sleep(1.0)
    for s in socks:
        s.close()
    tally.counts["idle_opened"] = reopened


def _pct(v: list[float], q: float) -> float | None:
    return round(float(np.percentile(v, q)), 2) if v else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "bench-results" / "soak.json")
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--sessions", type=int, default=4)
    ap.add_argument("--idle", type=int, default=300)
    args = ap.parse_args()
    tally = Tally()
    with tempfile.TemporaryDirectory() as tmp:
        proc, base = spawn_server(Path(tmp) / "store", env={"KOOPNAV_TOKEN": TOKEN})
        try:
            with httpx.Client(base_url=base, headers=AUTH, timeout=60) as c:
                files = [("file", (f"m{s}.npz", npz_bytes(synthetic_trajectory(s, duration=30))))
                         for s in (70, 71)]
                spec = {"model": {"kind": "se2_koopman", "poly_degree": 2}, "window": 8}
                job = c.post("/v1/fits", files=files, data={"spec": json.dumps(spec)}).json()
                while (st := c.get(f"/v1/jobs/{job['job_id']}").json())["status"] in (
                        "queued", "running"):
                    time.sleep(0.2)
                model_id = st["model_id"]
            stop = time.monotonic() + args.duration
            port = int(base.rsplit(":", 1)[1])
            threads = [threading.Thread(target=sessions_loop, args=(base, model_id, stop, tally))
                       for _ in range(args.sessions)]
            threads += [threading.Thread(target=healthz_loop, args=(base, stop, tally)),
                        threading.Thread(target=uploads_and_fits_loop, args=(base, stop, tally)),
                        threading.Thread(target=bad_loop, args=(base, stop, tally)),
                        threading.Thread(target=idle_loop, args=(port, args.idle, stop, tally))]
            for t in threads:
                t.start()
            for t in threads:
                t.join(timeout=args.duration + 120)
            alive = proc.poll() is None
        finally:
            stop_server(proc)
    out = {
        "duration_s": args.duration, "sessions_at_10hz": args.sessions,
        "idle_connections": args.idle, "cpu_count": os.cpu_count(),
        "step_ms": {"p50": _pct(tally.latency.get("step", []), 50),
                    "p99": _pct(tally.latency.get("step", []), 99),
                    "n": len(tally.latency.get("step", []))},
        "healthz_ms": {"p50": _pct(tally.latency.get("healthz", []), 50),
                       "p99": _pct(tally.latency.get("healthz", []), 99),
                       "n": len(tally.latency.get("healthz", []))},
        "counts": tally.counts,
        "errors_on_good_requests": sum(len(v) for v in tally.good_errors.values()),
        "good_errors": tally.good_errors,
        "bad_not_4xx": tally.bad_not_4xx,
        "server_alive_at_end": alive,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2))
    print(json.dumps({k: out[k] for k in ("step_ms", "healthz_ms", "errors_on_good_requests",
                                          "bad_not_4xx", "counts")}, indent=1))
    return 0 if out["errors_on_good_requests"] == 0 and not tally.bad_not_4xx and alive else 1


if __name__ == "__main__":
    raise SystemExit(main())
