"""A light session's step latency while another session's steps are expensive (issue 13 part G).

    python benchmarks/bench_heavy_neighbour.py benchmarks/results/heavy_neighbour.json
           [--light-steps 150] [--rounds 2]

Two real servers (``python -m service`` on 127.0.0.1), one after the other, the same requests:

* ``loop`` (``KOOPNAV_SESSION_LOOP_STEP_MS`` = 60000, what the service did before): every planned
  QP step runs on the event loop, however long it takes;
* ``offload`` (the default, ``service.sessions.LOOP_STEP_S`` = 10 ms): a session whose last step
  took longer goes to a worker thread, so the loop keeps answering.

On each, an se2_koopman model fitted on synthetic logs, and two sessions: a **heavy** one (a
corridor 10 cm too narrow for its one 0.25 m circle, both walls split into 80 segments each,
horizon 12: every step's hard QP is infeasible and ~1900 distance rows are relaxed) stepped
back to back by one thread, and a **light** one (an empty 10 m square) stepped at 10 Hz by
another. Reported per server: the light session's round trip p50 / p99 / max, the heavy
session's step round trip p50, and the light p99 ratio loop / offload from the same run
(``--rounds`` alternations of the two servers). Raw sockets, keep-alive (``bench_http_step``).
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import httpx  # noqa: E402
import numpy as np  # noqa: E402
from bench_http_step import STATE, RawConn, fit_synthetic  # noqa: E402

VARIANTS = {"loop": "60000", "offload": None}


def heavy_body(model_id: str) -> dict[str, Any]:
    walls = []
    for y in (0.8, 1.2):  # 0.4 m apart: 0.1 m short of the 0.25 m circle's 0.5 m
        xs = np.linspace(0.0, 10.0, 81)
        walls += [{"type": "segment", "a": [float(a), y], "b": [float(b), y]}
                  for a, b in itertools.pairwise(xs)]
    return {"model_id": model_id, "bounds": [0, 0, 10, 2], "start": [1, 1], "goal": [9, 1],
            "obstacles": walls, "footprint": [{"offset": [0, 0], "radius": 0.25}],
            "horizon": 12, "clearance": 0.05, "margin": 0.0, "solver": "daqp"}


def light_body(model_id: str) -> dict[str, Any]:
    return {"model_id": model_id, "bounds": [0, 0, 10, 10], "start": [1, 1], "goal": [9, 9],
            "solver": "daqp"}


def open_session(c: httpx.Client, body: dict[str, Any]) -> str:
    r = c.post("/v1/sessions", json=body)
    r.raise_for_status()
    return str(r.json()["id"])


def run_server(variant: str, light_steps: int) -> dict[str, Any]:
    from tests.helpers import spawn_server, stop_server

    value = VARIANTS[variant]
    env = {"KOOPNAV_SESSION_LOOP_STEP_MS": value} if value is not None else {}
    with tempfile.TemporaryDirectory() as tmp:
        proc, base = spawn_server(Path(tmp) / "store", env=env)
        port = int(base.rsplit(":", 1)[1])
        try:
            with httpx.Client(base_url=base, timeout=60) as c:
                model_id = fit_synthetic(c, "se2_koopman")
                heavy, light = open_session(c, heavy_body(model_id)), open_session(
                    c, light_body(model_id))
            body = json.dumps({"state": STATE}).encode()
            hc, lc = RawConn(port), RawConn(port)
            answers = {}
            for conn, sid in ((hc, heavy), (lc, light)):
                for _ in range(3):  # plan, build the solver, warm start
                    status, raw = conn.request("POST", f"/v1/sessions/{sid}/step", body)
                    assert status == 200, status
                answers[sid] = json.loads(raw)
            stop = threading.Event()
            heavy_ms: list[float] = []

            def hammer() -> None:
                while not stop.is_set():
                    t0 = time.perf_counter()
                    hc.request("POST", f"/v1/sessions/{heavy}/step", body)
                    heavy_ms.append((time.perf_counter() - t0) * 1e3)

            th = threading.Thread(target=hammer, daemon=True)
            th.start()
            light_ms: list[float] = []
            statuses: list[int] = []
            next_t = time.perf_counter()
            for _ in range(light_steps):
                next_t += 0.1
                t0 = time.perf_counter()
                status, _ = lc.request("POST", f"/v1/sessions/{light}/step", body)
                light_ms.append((time.perf_counter() - t0) * 1e3)
                statuses.append(status)
                time.sleep(max(0.0, next_t - time.perf_counter()))
            stop.set()
            th.join(30)
            heavy_answer = {k: answers[heavy][k] for k in ("status", "message", "solve_ms")}
            hc.close()
            lc.close()
        finally:
            stop_server(proc)
    a = np.asarray(light_ms)
    return {"light_p50_ms": round(float(np.median(a)), 2),
            "light_p99_ms": round(float(np.percentile(a, 99)), 2),
            "light_max_ms": round(float(a.max()), 2),
            "light_errors": sum(s != 200 for s in statuses),
            "heavy_p50_ms": round(float(np.median(heavy_ms)), 2) if heavy_ms else None,
            "heavy_steps": len(heavy_ms), "heavy_answer": heavy_answer}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--light-steps", type=int, default=150)
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    runs: dict[str, list[dict[str, Any]]] = {v: [] for v in VARIANTS}
    for _ in range(max(1, args.rounds)):
        for v in VARIANTS:
            runs[v].append(run_server(v, min(max(args.light_steps, 10), 2000)))
            print(v, runs[v][-1], flush=True)
    med = {v: float(np.median([r["light_p99_ms"] for r in runs[v]])) for v in VARIANTS}
    report = {"runs": runs, "light_p99_median_ms": med,
              "ratio_light_p99_loop_over_offload": round(med["loop"] / med["offload"], 2)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
