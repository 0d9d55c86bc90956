"""Shared test factories (one place, imported by every test module that needs data)."""

from __future__ import annotations

import contextlib
import io
import itertools
import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from service.geometry import Box, Obstacle
from service.koopman.trajectory import OPTIONAL_COLUMNS, REQUIRED_COLUMNS, Trajectory

ROOT = Path(__file__).resolve().parents[1]
JOB_TIMEOUT_S = 180.0

#: log columns in their canonical order
COLUMNS: tuple[str, ...] = (*REQUIRED_COLUMNS, *OPTIONAL_COLUMNS)


def synthetic_trajectory(
    seed: int,
    duration: float = 60.0,
    rate: float = 50.0,
    *,
    phase: bool = True,
    lag: float = 0.3,
    sway: float = 0.03,
    command_period: float = 0.5,
    yaw0: float = 0.0,
) -> Trajectory:
    """A walking-base stand-in: body velocities follow uniform random commands (held for
    ``command_period``, offset randomly) with a first-order lag, plus a gait-phase sway of
    period 0.8 s; the pose integrates the body velocities through R(yaw). Yaw is logged wrapped.
    """
    rng = np.random.default_rng(seed)
    n = round(duration * rate) + 1
    t = np.arange(n) / rate
    offset = rng.uniform(0.0, command_period)
    k = np.floor((t - offset) / command_period).astype(int)
    levels = rng.uniform([-0.8, -0.3, -0.8], [0.8, 0.3, 0.8], size=(k.max() + 2, 3))
    cmd = levels[k + 1]
    c = np.mod(t + rng.uniform(0, 0.8), 0.8) / 0.8
    x = np.zeros((n, 6))
    v = np.zeros(3)
    p = np.array([0.0, 0.0, yaw0])
    dt = 1.0 / rate
    for i in range(n):
        s2 = np.array([np.sin(2 * np.pi * c[i]), 0.5 * np.cos(2 * np.pi * c[i]), 0.0])
        x[i, :3] = p
        x[i, 3:] = v + sway * s2
        v = v + dt / lag * (cmd[i] - v)
        cy, sy = np.cos(p[2]), np.sin(p[2])
        p = p + dt * np.array([cy * v[0] - sy * v[1], sy * v[0] + cy * v[1], v[2]])
    x[:, 2] = np.angle(np.exp(1j * x[:, 2]))
    return Trajectory(t=t, state=x, command=cmd, phase=c if phase else None)


def csv_bytes(
    cols: dict[str, np.ndarray] | Trajectory, *, order: tuple[str, ...] | None = None
) -> bytes:
    """Encode log columns as a CSV with a header row (full float precision via ``repr``)."""
    if isinstance(cols, Trajectory):
        cols = cols.to_arrays()
    names = list(order or [c for c in COLUMNS if c in cols] + [c for c in cols if c not in COLUMNS])
    n = len(next(iter(cols.values())))
    lines = [",".join(names)]
    lines += [",".join(repr(float(cols[c][i])) for c in names) for i in range(n)]
    return ("\n".join(lines) + "\n").encode("utf-8")


def npz_bytes(cols: dict[str, np.ndarray] | Trajectory) -> bytes:
    """Encode arrays (log columns, model arrays) as an NPZ archive (``numpy.savez``, one array
    per name; object arrays are written with pickle, as ``savez`` does by default)."""
    if isinstance(cols, Trajectory):
        cols = cols.to_arrays()
    buf = io.BytesIO()
    np.savez(buf, allow_pickle=True, **cols)  # the default, spelled out for numpy's stubs
    return buf.getvalue()


# ---------------------------------------------------------------- a real server


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


#: address-space cap (bytes) for servers under attack in the bomb tests (``prlimit --as``): the
#: idle server maps ~0.6 GB; a decompression or allocation bomb that gets through dies here
#: instead of taking the machine's memory
BOMB_AS_LIMIT = 1_600_000_000


def spawn_server(
    store: Path, env: dict[str, str] | None = None, prefix: Sequence[str] = ()
) -> tuple[subprocess.Popen[bytes], str]:
    """Start ``python -m service`` on 127.0.0.1 and wait for ``/healthz``; returns the process
    and its base URL. The server leads its own process group (``start_new_session``), so a
    crash test can SIGKILL it together with its fit workers (``os.killpg``). ``prefix`` runs it
    under another command (``prlimit --as=... --``).
    """
    port = free_port()
    proc = subprocess.Popen(
        [*prefix, sys.executable, "-m", "service", "--host", "127.0.0.1", "--port", str(port),
         "--store", str(store), "--log-level", "warning"],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT), **(env or {})},
        start_new_session=True,
    )
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 30
    while True:
        try:
            if httpx.get(f"{base}/healthz", timeout=1).status_code == 200:
                break
        except httpx.TransportError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"server did not start (exit code {proc.poll()})")
        time.sleep(0.1)
    return proc, base


def stop_server(proc: subprocess.Popen[bytes]) -> None:
    """SIGTERM, then SIGKILL after 15 s; a no-op for a process that already exited."""
    if proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


@contextlib.contextmanager
def running_server(store: Path, env: dict[str, str] | None = None,
                   prefix: Sequence[str] = ()) -> Iterator[str]:
    """``python -m service`` on 127.0.0.1 (a subprocess, real uvicorn); yields its base URL.

    ``env`` adds ``KOOPNAV_*`` settings (e.g. ``{"KOOPNAV_MAX_SESSIONS": "2"}``).
    """
    proc, base = spawn_server(store, env, prefix)
    try:
        yield base
    finally:
        stop_server(proc)


def wait_job(client: httpx.Client, job_id: str) -> dict[str, Any]:
    """Poll a job until it finishes, with a hard deadline."""
    deadline = time.monotonic() + JOB_TIMEOUT_S
    while time.monotonic() < deadline:
        r = client.get(f"/v1/jobs/{job_id}")
        assert r.status_code == 200, r.text
        job = r.json()
        assert 0.0 <= job["progress"] <= 1.0
        if job["status"] in ("succeeded", "failed"):
            return job
        time.sleep(0.25)
    pytest.fail(f"job {job_id} did not finish within {JOB_TIMEOUT_S} s")


def fit_over_http(client: httpx.Client, model: dict[str, Any], seeds: tuple[int, ...] = (70, 71),
                  duration: float = 30.0) -> str:
    """Upload synthetic logs and fit one model through the API; returns the model id."""
    files = [("file", (f"m{s}.npz", npz_bytes(synthetic_trajectory(s, duration=duration))))
             for s in seeds]
    spec = {"model": model, "window": 8}
    r = client.post("/v1/fits", files=files, data={"spec": json.dumps(spec)})
    assert r.status_code == 202, r.text
    job = wait_job(client, r.json()["job_id"])
    assert job["status"] == "succeeded", job["error"]
    return str(job["model_id"])


# ---------------------------------------------------------------- planning problems

#: map of the maze below: [xmin, ymin, xmax, ymax]
MAZE_BOUNDS: tuple[float, float, float, float] = (0.0, 0.0, 6.0, 4.0)
MAZE_START: tuple[float, float] = (1.0, 1.0)
MAZE_GOAL: tuple[float, float] = (5.0, 3.0)


def maze(closed: bool = False) -> list[Obstacle]:
    """Two walls forcing an S-shaped path (a gap at the top of the first wall, at the bottom
    of the second); ``closed`` extends the first wall to the full height."""
    first = Box((2.0, 2.0), (0.2, 4.0)) if closed else Box((2.0, 1.4), (0.2, 2.8))
    return [first, Box((4.0, 2.6), (0.2, 2.8))]


def obstacle_json(obs: Obstacle) -> dict[str, Any]:
    """A ``service.geometry`` shape as the API's JSON."""
    from service.geometry import Circle, Polygon, Segment

    if isinstance(obs, Circle):
        return {"type": "circle", "center": list(obs.center), "radius": obs.radius}
    if isinstance(obs, Box):
        return {"type": "box", "center": list(obs.center), "size": list(obs.size), "yaw": obs.yaw}
    if isinstance(obs, Polygon):
        return {"type": "polygon", "vertices": [list(v) for v in obs.vertices]}
    assert isinstance(obs, Segment)
    return {"type": "segment", "a": list(obs.a), "b": list(obs.b)}


def polyline_min_distance(obstacles: Sequence[Obstacle], waypoints: np.ndarray,
                          step: float = 0.005) -> float:
    """Smallest signed distance to the obstacles along a polyline, sampled every ``step`` m."""
    from service.geometry import min_signed_distance

    pts = [waypoints[:1]]
    for a, b in itertools.pairwise(waypoints):
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / step)) + 1)
        pts.append(a + (b - a) * np.linspace(0.0, 1.0, n)[:, None])
    return float(np.min(min_signed_distance(obstacles, np.vstack(pts))))


def integrator_logs(d: Path) -> Path:
    """Two logs (the fit's validation split needs 2), enough for the ``integrator`` kind (it
    needs logs to exist, not their content)."""
    d.mkdir()
    rows = ["t,px,py,yaw,vx,vy,wz,cmd_vx,cmd_vy,cmd_wz,phase"]
    rows += [f"{0.02 * i:.2f},{0.006 * i:.4f},0,0,0.3,0,0,0.3,0,0,{(i % 40) / 40:.3f}"
             for i in range(500)]
    for name in ("syn0.csv", "syn1.csv"):
        (d / name).write_text("\n".join(rows) + "\n")
    return d


# ---------------------------------------------------------------- a cluster (docs/scaling.md)

HAPROXY_TEMPLATE = ROOT / "deploy" / "haproxy.cfg.tmpl"


def need_binary(name: str) -> str:
    """The path of a Debian-packaged server (redis-server, haproxy); skipped when absent,
    except under CI (``.ci/run`` installs them), where its absence is a failure."""
    import shutil

    path = shutil.which(name) or next(
        (p for p in (f"/usr/sbin/{name}", f"/usr/bin/{name}") if os.path.exists(p)), None)
    if path is None:
        message = f"{name} is not installed (apt-get install redis-server haproxy)"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    return path


def _wait_port(port: int, proc: subprocess.Popen[bytes], what: str, timeout: float = 20) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"{what} exited at start-up (code {proc.returncode})")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    proc.kill()
    pytest.fail(f"{what} did not listen on 127.0.0.1:{port} within {timeout} s")


def stop_process(proc: subprocess.Popen[bytes]) -> None:
    """SIGTERM its process group, SIGKILL after 10 s (a worker and its work horse)."""
    import signal

    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)  # a horse left behind in the group


@contextlib.contextmanager
def redis_server(tmp: Path, pids: dict[str, int] | None = None) -> Iterator[str]:
    """A real ``redis-server`` on a free loopback port, no persistence; yields its URL
    (``pids["redis"]``: its pid, for a benchmark's CPU accounting)."""
    binary = need_binary("redis-server")
    tmp.mkdir(parents=True, exist_ok=True)
    port = free_port()
    proc = subprocess.Popen(
        [binary, "--port", str(port), "--bind", "127.0.0.1", "--save", "", "--appendonly",
         "no", "--dir", str(tmp), "--logfile", str(tmp / "redis.log")],
        start_new_session=True)
    if pids is not None:
        pids["redis"] = proc.pid
    try:
        _wait_port(port, proc, "redis-server")
        yield f"redis://127.0.0.1:{port}/0"
    finally:
        stop_process(proc)


def spawn_worker(store: Path, redis_url: str, name: str,
                 env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
    """``koopnav-worker`` (``python -m service.cluster.worker``) in its own process group."""
    return subprocess.Popen(
        [sys.executable, "-m", "service.cluster.worker", "--store", str(store), "--redis-url",
         redis_url, "--name", name, "--log-level", "warning"],
        cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1",
                       **(env or {})},
        start_new_session=True)


def haproxy_config(bind: str, servers: Sequence[str], stats_socket: Path | None = None) -> str:
    """``deploy/haproxy.cfg.tmpl`` filled in (the tests run the deployment's own file)."""
    import string

    lines = "\n".join(f"    server r{i + 1} {addr} check" for i, addr in enumerate(servers))
    stats = f"stats socket {stats_socket} mode 600 level operator" if stats_socket else ""
    return string.Template(HAPROXY_TEMPLATE.read_text()).substitute(
        bind=bind, servers=lines, stats=stats)


@contextlib.contextmanager
def haproxy(tmp: Path, servers: Sequence[str], pids: dict[str, int] | None = None
            ) -> Iterator[str]:
    """A real HAProxy on a free loopback port in front of ``servers``; yields its URL
    (``pids[str(tmp)]``: its pid)."""
    binary = need_binary("haproxy")
    tmp.mkdir(parents=True, exist_ok=True)
    port = free_port()
    cfg = tmp / "haproxy.cfg"
    cfg.write_text(haproxy_config(f"127.0.0.1:{port}", servers, tmp / "haproxy.sock"))
    proc = subprocess.Popen([binary, "-f", str(cfg), "-db"], stdout=subprocess.DEVNULL,
                            start_new_session=True)
    if pids is not None:
        pids[str(tmp)] = proc.pid
    try:
        _wait_port(port, proc, "haproxy")
        yield f"http://127.0.0.1:{port}"
    finally:
        stop_process(proc)


@dataclass
class Cluster:
    """A Redis, replicas and queue workers sharing one store, behind HAProxy (``url``)."""

    url: str
    redis_url: str
    store: Path
    replicas: list[tuple[subprocess.Popen[bytes], str]]
    workers: list[subprocess.Popen[bytes]]
    env: dict[str, str]
    stats_socket: Path

    def replica_env(self) -> dict[str, str]:
        return {"KOOPNAV_REDIS_URL": self.redis_url, "OMP_NUM_THREADS": "1", **self.env}

    def add_worker(self, name: str) -> subprocess.Popen[bytes]:
        w = spawn_worker(self.store, self.redis_url, name, self.env)
        self.workers.append(w)
        return w

    def replace_worker(self, index: int) -> None:
        """A fresh worker in the place of a dead one (named ``w<index + 1>-...`` again)."""
        self.workers[index] = spawn_worker(self.store, self.redis_url,
                                           f"w{index + 1}-{time.monotonic_ns()}", self.env)

    def served(self) -> dict[str, int]:
        """Requests HAProxy sent to each replica so far (``r1``, ``r2``: its stats socket)."""
        with socket.socket(socket.AF_UNIX) as s:
            s.connect(str(self.stats_socket))
            s.sendall(b"show stat\n")
            raw = b""
            while chunk := s.recv(65536):
                raw += chunk
        rows = [line.split(",") for line in raw.decode().splitlines() if line]
        col = rows[0].index("stot")  # the header row: "# pxname", "svname", ...
        return {r[1]: int(r[col]) for r in rows[1:]
                if r[0] == "replicas" and r[1].startswith("r")}


@contextlib.contextmanager
def cluster(tmp: Path, *, replicas: int = 2, workers: int = 2,
            env: dict[str, str] | None = None) -> Iterator[Cluster]:
    """Everything of docs/scaling.md on 127.0.0.1: a real redis-server, ``replicas``
    ``koopnav-service`` processes in cluster mode on one shared store, ``workers``
    ``koopnav-worker`` processes, and a real HAProxy in front; all stopped afterwards."""
    store = tmp / "store"
    store.mkdir(parents=True, exist_ok=True)
    env = {"KOOPNAV_WORKER_HEARTBEAT_S": "1", **(env or {})}
    with redis_server(tmp / "redis") as redis_url:
        c = Cluster("", redis_url, store, [], [], env, tmp / "haproxy" / "haproxy.sock")
        try:
            for _ in range(replicas):
                c.replicas.append(spawn_server(store, c.replica_env()))
            for i in range(workers):
                c.add_worker(f"w{i + 1}-{os.getpid()}")
            addrs = [base.removeprefix("http://") for _, base in c.replicas]
            with haproxy(tmp / "haproxy", addrs) as url:
                c.url = url
                deadline = time.monotonic() + 20
                while True:  # every replica up behind the balancer
                    try:
                        if httpx.get(f"{url}/healthz", timeout=2).status_code == 200:
                            break
                    except httpx.TransportError:
                        pass
                    if time.monotonic() > deadline:
                        pytest.fail("the balancer never answered /healthz")
                    time.sleep(0.1)
                yield c
        finally:
            for w in c.workers:
                stop_process(w)
            for proc, _ in c.replicas:
                stop_server(proc)


def worker_horse(worker: subprocess.Popen[bytes], timeout: float = 30) -> int:
    """The pid of the work horse an RQ worker forked for its current job."""
    deadline = time.monotonic() + timeout
    path = Path(f"/proc/{worker.pid}/task/{worker.pid}/children")
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError):
            kids = path.read_text().split()
            if kids:
                return int(kids[0])
        time.sleep(0.05)
    pytest.fail(f"worker {worker.pid} forked no work horse within {timeout} s")
