"""Where the time of one HTTP session step goes (issue 16): server, validation, JSON, controller.

    python benchmarks/bench_http_step.py benchmarks/results/http_step.json [--steps 400]

A real server (``python -m service`` on 127.0.0.1, as the tests start it) with an se2_koopman
model (the default kind) fitted on synthetic logs, one MPC session as ``bench_load.py`` opens
it, and ``--steps`` sequential ``POST /v1/sessions/{id}/step`` on one keep-alive connection
(raw socket: no HTTP library in the timed loop). Measured in the same run:

* ``round_trip``: send to full response, per step (p50 / p99);
* ``healthz``: ``GET /healthz`` on the same connection (the server + ASGI + loopback floor);
* ``controller``: the response's own ``solve_ms`` (``solve_mpc`` inside the server);
* in this process, on the bodies the server saw and sent: the request's validation
  (``StepBody.model_validate_json``), building the response model and encoding it
  (``StepOut.model_validate`` + ``model_dump_json``), and the standard library's ``json``;

``server_cpu_ms_per_request``: the server process's CPU time (/proc) over ``--steps`` steps of
each session and as many ``/healthz``, per request: what the server spends, whatever else runs
on the machine (the wall-clock figures above include waiting for a core).

``other`` = round trip - healthz - controller - validation - response: the session bookkeeping,
the route's thread hops and what the breakdown misses. One session per ``--solvers`` entry
(the API's default solver and DAQP), stepped in turn with ``/healthz``, so every figure comes
from the same stretch of time.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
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

STATE = {"px": 1.0, "py": 1.0, "yaw": 0.0, "vx": 0.2, "vy": 0.0, "wz": 0.0, "phase": 0.3}


class RawConn:
    """One blocking keep-alive HTTP/1.1 connection (content-length responses only)."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port))
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.buf = b""

    def request(self, method: str, path: str, body: bytes = b"") -> tuple[int, bytes]:
        head = (f"{method} {path} HTTP/1.1\r\nhost: 127.0.0.1\r\ncontent-type: application/json"
                f"\r\ncontent-length: {len(body)}\r\n\r\n").encode()
        self.sock.sendall(head + body)
        while b"\r\n\r\n" not in self.buf:
            self.buf += self.sock.recv(65536)
        h, _, rest = self.buf.partition(b"\r\n\r\n")
        status = int(h.split(b" ", 2)[1])
        length = next(int(line.split(b":", 1)[1]) for line in h.split(b"\r\n")[1:]
                      if line.lower().startswith(b"content-length:"))
        while len(rest) < length:
            rest += self.sock.recv(65536)
        self.buf = rest[length:]
        return status, rest[:length]

    def close(self) -> None:
        self.sock.close()


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def stats(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms)
    return {"p50_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)),
            "mean_ms": float(a.mean()), "n": int(a.size)}


def timed(f: Any, n: int) -> list[float]:
    out = []
    for _ in range(n):
        t = time.perf_counter()
        f()
        out.append(1e3 * (time.perf_counter() - t))
    return out


def fit_synthetic(c: httpx.Client, kind: str) -> str:
    """Upload 3 synthetic 120 s logs, fit ``kind`` on them, return the model id."""
    from bench_load import wait_for_model

    from tests.helpers import npz_bytes, synthetic_trajectory

    ids = []
    for s in range(3):
        r = c.post("/v1/logs", files={"file": (f"l{s}.npz", npz_bytes(
            synthetic_trajectory(s, duration=120.0)))})
        r.raise_for_status()
        ids.append(r.json()["id"])
    r = c.post("/v1/fits", json={"logs": ids, "model": {"kind": kind}})
    r.raise_for_status()
    return wait_for_model(c, r.json()["job_id"])


def main() -> None:
    from service.api.schemas import StepBody, StepOut
    from tests.helpers import spawn_server, stop_server

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--kind", default="se2_koopman")
    ap.add_argument("--solvers", default="default,daqp",
                    help="one session per solver ('default': the API's default)")
    args = ap.parse_args()
    steps = min(max(args.steps, 10), 5000)
    report: dict[str, Any] = {"machine": {"cpus": os.cpu_count()}, "kind": args.kind}
    with tempfile.TemporaryDirectory() as tmp:
        proc, base = spawn_server(Path(tmp) / "store")
        port = int(base.rsplit(":", 1)[1])
        try:
            with httpx.Client(base_url=base, timeout=60) as c:
                model_id = fit_synthetic(c, args.kind)
                sids: dict[str, str] = {}
                for solver in args.solvers.split(","):
                    create: dict[str, Any] = {"model_id": model_id, "bounds": [0, 0, 10, 10],
                                              "start": [1, 1], "goal": [9, 9]}
                    if solver != "default":
                        create["solver"] = solver
                    r = c.post("/v1/sessions", json=create)
                    r.raise_for_status()
                    sids[solver] = r.json()["id"]
            report["session"] = {"model_id": model_id, "bounds": [0, 0, 10, 10],
                                 "start": [1, 1], "goal": [9, 9]}
            conn = RawConn(port)
            body = json.dumps({"state": STATE}).encode()
            for _ in range(30):  # warm-up
                for sid in sids.values():
                    conn.request("POST", f"/v1/sessions/{sid}/step", body)
                conn.request("GET", "/healthz")
            rt: dict[str, list[float]] = {s: [] for s in sids}
            ctl: dict[str, list[float]] = {s: [] for s in sids}
            hz: list[float] = []
            last = b""
            for _ in range(steps):
                for solver, sid in sids.items():
                    t = time.perf_counter()
                    st, last = conn.request("POST", f"/v1/sessions/{sid}/step", body)
                    rt[solver].append(1e3 * (time.perf_counter() - t))
                    assert st == 200, last[:200]
                    ctl[solver].append(json.loads(last)["solve_ms"])
                t = time.perf_counter()
                conn.request("GET", "/healthz")
                hz.append(1e3 * (time.perf_counter() - t))
            # the server's own CPU per request: independent of what else runs on the machine
            # (wall-clock latency on 2 shared cores is not)
            cpu: dict[str, float] = {}
            for solver, sid in sids.items():
                c0 = cpu_s(proc.pid)
                for _ in range(steps):
                    conn.request("POST", f"/v1/sessions/{sid}/step", body)
                cpu[f"step[{solver}]"] = 1e3 * (cpu_s(proc.pid) - c0) / steps
            c0 = cpu_s(proc.pid)
            for _ in range(steps):
                conn.request("GET", "/healthz")
            cpu["healthz"] = 1e3 * (cpu_s(proc.pid) - c0) / steps
            conn.close()
            report["server_cpu_ms_per_request"] = cpu
            report["load_average"] = os.getloadavg()
        finally:
            stop_server(proc)
    out_obj = json.loads(last)
    n = min(steps, 500)
    validation = timed(lambda: StepBody.model_validate_json(body), n)
    response = timed(lambda: StepOut.model_validate(out_obj).model_dump_json(), n)
    stdlib_json = timed(lambda: json.dumps(out_obj), n)
    parts: dict[str, Any] = {"healthz": stats(hz), "validation": stats(validation),
                             "response_model_and_json": stats(response),
                             "stdlib_json_dumps": stats(stdlib_json)}
    fixed = (parts["healthz"]["p50_ms"] + parts["validation"]["p50_ms"]
             + parts["response_model_and_json"]["p50_ms"])
    for solver in rt:
        parts[f"round_trip[{solver}]"] = stats(rt[solver])
        parts[f"controller[{solver}]"] = stats(ctl[solver])
        parts[f"other[{solver}]"] = {"p50_ms": parts[f"round_trip[{solver}]"]["p50_ms"]
                                     - parts[f"controller[{solver}]"]["p50_ms"] - fixed}
    report["parts"] = parts
    report["response_bytes"] = len(last)
    default = "default" if "default" in rt else next(iter(rt))
    report["goals"] = {
        f"step p50 <= 2 ms ({default})": parts[f"round_trip[{default}]"]["p50_ms"],
        f"step p99 <= 5 ms ({default})": parts[f"round_trip[{default}]"]["p99_ms"]}
    for k, v in parts.items():
        print(f"{k:26s} p50 {v['p50_ms']:7.3f} ms" + (f"  p99 {v['p99_ms']:7.3f} ms"
                                                       if "p99_ms" in v else ""))
    for k, v in report["server_cpu_ms_per_request"].items():
        print(f"server CPU per request {k:16s} {v:7.3f} ms")
    print("load average", report["load_average"])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
