"""cProfile of the server while it answers session steps (issue 16): where a step's CPU goes.

    python benchmarks/profile_http_step.py benchmarks/results/profile_http_step [--steps 1000]

The server runs in this process (``service.api.server.uvicorn_config``, as ``python -m
service`` builds it: uvloop + httptools) under cProfile; a client subprocess fits an
se2_koopman model on synthetic logs (``bench_http_step.fit_synthetic``), opens one session as
``bench_http_step.py`` does, sends ``--steps`` steps on one keep-alive connection, then as many
``GET /healthz``, and stops the server (SIGINT). Only the stepping and healthz stretch is
profiled (the client tells the server over a file when it starts). Writes
``<out>.txt`` (top functions by own and by cumulative time) and ``<out>.json`` (the steps'
and healthz' server CPU time split: the controller, the route, FastAPI/Starlette, uvicorn).
"""

from __future__ import annotations

import argparse
import cProfile
import gc
import io
import json
import os
import pstats
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def _ctx_switches() -> dict[str, int]:
    """This process's voluntary / involuntary context switches so far (Linux /proc): the
    involuntary ones are the times the scheduler took the core away (other jobs)."""
    out = {}
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.endswith("ctxt_switches") or "ctxt_switches" in line:
            k, v = line.split(":")
            out[k.strip()] = int(v)
    return out


def client(port: int, steps: int, go: Path) -> None:
    import httpx
    from bench_http_step import STATE, RawConn, fit_synthetic

    base = f"http://127.0.0.1:{port}"
    for _ in range(300):
        try:
            if httpx.get(f"{base}/healthz", timeout=1).status_code == 200:
                break
        except httpx.TransportError:
            time.sleep(0.1)
    with httpx.Client(base_url=base, timeout=60) as c:
        model_id = fit_synthetic(c, "se2_koopman")
        r = c.post("/v1/sessions", json={"model_id": model_id, "bounds": [0, 0, 10, 10],
                                         "start": [1, 1], "goal": [9, 9]})
        r.raise_for_status()
        sid = r.json()["id"]
    conn = RawConn(port)
    body = json.dumps({"state": STATE}).encode()
    for _ in range(30):
        conn.request("POST", f"/v1/sessions/{sid}/step", body)
    go.write_text("steps")
    time.sleep(0.2)  # the server's poll of ``go`` (below) turns the profiler on
    t = time.perf_counter()
    for _ in range(steps):
        st, _ = conn.request("POST", f"/v1/sessions/{sid}/step", body)
        assert st == 200
    t_steps = time.perf_counter() - t
    t = time.perf_counter()
    for _ in range(steps):
        conn.request("GET", "/healthz")
    t_hz = time.perf_counter() - t
    go.write_text(json.dumps({"steps": steps, "step_wall_ms": 1e3 * t_steps / steps,
                              "healthz_wall_ms": 1e3 * t_hz / steps}))
    conn.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--no-profile", action="store_true",
                    help="only the wall times and the garbage collector's pauses")
    ap.add_argument("--client", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.client:
        client(int(args.client[0]), args.steps, Path(args.client[1]))
        return
    import asyncio

    import uvicorn

    from service.api.server import uvicorn_config
    from service.core.config import Settings
    from service.main import create_app
    from tests.helpers import free_port

    prof = cProfile.Profile()
    # the garbage collector's pauses while stepping: (generation, seconds) per collection
    pauses: list[tuple[int, float]] = []
    started: dict[str, float] = {}
    stepping = False

    def on_gc(phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            started["t"] = time.perf_counter()
        elif stepping and "t" in started:
            pauses.append((info["generation"], time.perf_counter() - started["t"]))

    gc.callbacks.append(on_gc)
    switches: dict[str, dict[str, int]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        port = free_port()
        go = Path(tmp) / "go"
        settings = Settings(store=Path(tmp) / "store", host="127.0.0.1", port=port)
        config = uvicorn_config(create_app(settings), settings, "warning")
        server = uvicorn.Server(config)
        cl = subprocess.Popen([sys.executable, __file__, str(args.out), "--steps",
                               str(args.steps), "--client", str(port), str(go)],
                              env={**os.environ, "PYTHONPATH": str(ROOT)})

        async def watch() -> None:
            nonlocal stepping
            while not go.exists():
                await asyncio.sleep(0.05)
            stepping = True
            switches["before"] = _ctx_switches()
            if not args.no_profile:
                prof.enable()
            while go.read_text() == "steps":
                await asyncio.sleep(0.05)
            prof.disable()
            switches["after"] = _ctx_switches()
            stepping = False
            server.should_exit = True

        async def run() -> None:
            w = asyncio.ensure_future(watch())
            await server.serve()
            w.cancel()

        try:
            asyncio.run(run())
        finally:
            if cl.poll() is None:
                cl.send_signal(signal.SIGINT)
            cl.wait(timeout=30)
        wall = json.loads(go.read_text())
    gcs = {str(g): {"collections": sum(1 for gg, _ in pauses if gg == g),
                    "total_ms": 1e3 * sum(d for gg, d in pauses if gg == g),
                    "max_ms": 1e3 * max((d for gg, d in pauses if gg == g), default=0.0)}
           for g in (0, 1, 2)}
    ctx = {k: switches["after"][k] - switches["before"][k] for k in switches["after"]}
    if args.no_profile:
        print(json.dumps({"wall": wall, "gc_while_stepping": gcs,
                          "server_context_switches_while_stepping": ctx,
                          "load_average": os.getloadavg()}, indent=2))
        return
    s = io.StringIO()
    st = pstats.Stats(prof, stream=s)
    st.sort_stats("tottime").print_stats(30)
    st.sort_stats("cumulative").print_stats(45)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".txt").write_text(s.getvalue())
    stats = st.stats  # type: ignore[attr-defined]
    total = sum(v[2] for v in stats.values())  # own time of everything profiled

    def cum(name: str) -> float:
        return sum(v[3] for k, v in stats.items() if k[2] == name)

    n = wall["steps"]
    split = {"profiled_own_time_ms_per_step_and_healthz": 1e3 * total / n,
             "solve_mpc_ms_per_step": 1e3 * cum("solve_mpc") / n,
             "session_step_ms_per_step": 1e3 * cum("step") / n}
    result = {"wall": wall, "split": split, "gc_while_stepping": gcs,
              "server_context_switches_while_stepping": ctx,
              "load_average": os.getloadavg()}
    args.out.with_suffix(".json").write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
