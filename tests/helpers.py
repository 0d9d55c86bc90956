"""Shared test factories (one place, imported by every test module that needs data)."""

from __future__ import annotations

import contextlib
import dataclasses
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
from typing import IO, Any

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


def bag_bytes(
    traj: Trajectory,
    tmp: Path,
    *,
    storage: str = "mcap",
    odom: str = "/odom",
    cmd: str = "/cmd_vel",
    cmd_type: str = "geometry_msgs/msg/TwistStamped",
    phase: str | None = "/gait_phase",
    extra_topics: Sequence[tuple[str, str]] = (),
    t0: float = 1000.0,
    drop: slice | None = None,
) -> bytes:
    """``traj`` as a ROS 2 bag file written by rosbags (the reader the service uses is tested
    against the real writer, never against hand-made bytes): Odometry on ``odom`` (pose in
    ``odom``, body twist), the command on ``cmd`` (``Twist`` or ``TwistStamped``), the phase as
    ``std_msgs/msg/Float32`` on ``phase``; every sample at ``t0 + t``. ``extra_topics`` adds
    empty-typed connections (name, type) to make choices ambiguous; ``drop`` removes those
    odometry samples (a dropout)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    path = tmp / f"bag-{next(_bag_count)}"
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    keep = np.ones(traj.samples, bool)
    if drop is not None:
        keep[drop] = False
    with Writer(path, version=9, storage_plugin=plugin) as w:
        co = w.add_connection(odom, "nav_msgs/msg/Odometry", typestore=ts)
        cc = w.add_connection(cmd, cmd_type, typestore=ts)
        cp = w.add_connection(phase, "std_msgs/msg/Float32", typestore=ts) if phase else None
        for name, kind in extra_topics:
            w.add_connection(name, kind, typestore=ts)
        for i in range(traj.samples):
            ns = round((t0 + float(traj.t[i])) * 1e9)
            hdr = T["std_msgs/msg/Header"](
                stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                frame_id="odom")
            v3 = T["geometry_msgs/msg/Vector3"]
            px, py, yaw, vx, vy, wz = (float(v) for v in traj.state[i])
            if keep[i]:
                msg = T["nav_msgs/msg/Odometry"](
                    header=hdr, child_frame_id="base_link",
                    pose=T["geometry_msgs/msg/PoseWithCovariance"](
                        pose=T["geometry_msgs/msg/Pose"](
                            position=T["geometry_msgs/msg/Point"](x=px, y=py, z=0.75),
                            orientation=T["geometry_msgs/msg/Quaternion"](
                                x=0.0, y=0.0, z=float(np.sin(yaw / 2)),
                                w=float(np.cos(yaw / 2)))),
                        covariance=np.zeros(36)),
                    twist=T["geometry_msgs/msg/TwistWithCovariance"](
                        twist=T["geometry_msgs/msg/Twist"](linear=v3(x=vx, y=vy, z=0.0),
                                                           angular=v3(x=0.0, y=0.0, z=wz)),
                        covariance=np.zeros(36)))
                w.write(co, ns, ts.serialize_cdr(msg, "nav_msgs/msg/Odometry"))
            c = traj.command[i]
            tw = T["geometry_msgs/msg/Twist"](linear=v3(x=float(c[0]), y=float(c[1]), z=0.0),
                                              angular=v3(x=0.0, y=0.0, z=float(c[2])))
            cm = T[cmd_type](header=hdr, twist=tw) if cmd_type.endswith("Stamped") else tw
            w.write(cc, ns, ts.serialize_cdr(cm, cmd_type))
            if cp is not None and traj.phase is not None:
                ph = T["std_msgs/msg/Float32"](data=float(traj.phase[i]))
                w.write(cp, ns, ts.serialize_cdr(ph, "std_msgs/msg/Float32"))
    [f] = path.glob("*.mcap" if storage == "mcap" else "*.db3")
    return f.read_bytes()


_bag_count = itertools.count()


# ---------------------------------------------------------------- tampered MCAP files

MCAP_MAGIC = b"\x89MCAP0\r\n"


def mcap_records(data: bytes) -> list[Any]:
    """The records of an MCAP file in file order, chunks as they are (the ``mcap`` library's
    stream reader, ``emit_chunks``): edit them, then :func:`mcap_file` writes them back."""
    from mcap.stream_reader import StreamReader

    return list(StreamReader(io.BytesIO(data), emit_chunks=True).records)


def mcap_file(records: Sequence[Any], *, sync_index: bool = True) -> bytes:
    """``records`` written as an MCAP file by the ``mcap`` library's record writers, with every
    offset recomputed: the i-th chunk index points at the i-th chunk and the message indexes
    after it, the summary offsets at their groups, the footer at the summary. With
    ``sync_index`` each chunk index also takes its chunk's compression and sizes; without, it
    keeps what the caller put in it (an index that lies)."""
    from mcap.data_stream import RecordBuilder
    from mcap.records import (
        Chunk,
        ChunkIndex,
        DataEnd,
        Footer,
        MessageIndex,
        SummaryOffset,
    )

    def raw(record: Any) -> bytes:
        b = RecordBuilder()
        record.write(b)
        return bytes(b.end())

    out = bytearray(MCAP_MAGIC)
    chunks: list[tuple[int, int, dict[int, int], list[int], Any]] = []
    groups: dict[int, list[int]] = {}  # opcode -> [start, end] in the summary
    in_summary = False
    indexed = 0
    for r in records:
        if isinstance(r, SummaryOffset | Footer):
            continue  # written anew below
        start = len(out)
        if isinstance(r, ChunkIndex) and indexed < len(chunks):  # extra indexes kept as given
            c_start, c_len, mi, mi_len, chunk = chunks[indexed]
            indexed += 1
            r = dataclasses.replace(r, chunk_start_offset=c_start, chunk_length=c_len,
                                    message_index_offsets=mi, message_index_length=mi_len[0])
            if sync_index:
                r = dataclasses.replace(r, compression=chunk.compression,
                                        compressed_size=len(chunk.data),
                                        uncompressed_size=chunk.uncompressed_size)
        rec = raw(r)
        out += rec
        if isinstance(r, Chunk):
            chunks.append((start, len(rec), {}, [0], r))
        elif isinstance(r, MessageIndex) and chunks and not in_summary:
            chunks[-1][2][r.channel_id] = start
            chunks[-1][3][0] += len(rec)
        if in_summary:
            groups.setdefault(rec[0], [start, 0])[1] = len(out)
        in_summary = in_summary or isinstance(r, DataEnd)
    summary_start = min((a for a, _ in groups.values()), default=0)
    offsets_start = len(out)
    for op, (a, b) in groups.items():
        out += raw(SummaryOffset(group_opcode=op, group_start=a, group_length=b - a))
    out += raw(Footer(summary_start=summary_start,
                      summary_offset_start=offsets_start if groups else 0, summary_crc=0))
    return bytes(out + MCAP_MAGIC)


def zeros_compressed(compression: str, n: int) -> bytes:
    """``n`` zero bytes as one zstd or lz4 frame, compressed in 1 MiB pieces (never held whole):
    zeros are valid MCAP chunk content (records of opcode 0 and length 0), ~30,000:1 in zstd."""
    import lz4.frame  # type: ignore[import-untyped]  # python-lz4 ships no type information
    from backports import zstd

    block = bytes(1 << 20)
    parts: list[bytes] = []
    if compression == "zstd":
        z = zstd.ZstdCompressor()
        parts += [z.compress(block) for _ in range(n >> 20)]
        parts.append(z.flush())
    else:
        f = lz4.frame.LZ4FrameCompressor()
        parts.append(f.begin())
        parts += [f.compress(block) for _ in range(n >> 20)]
        parts.append(f.flush())
    return b"".join(parts)


def with_first_chunk(data: bytes, make: Any, *, index: Any = None,
                     sync_index: bool = True) -> bytes:
    """The MCAP file ``data`` with its first chunk replaced by ``make(chunk)`` (and its chunk
    index by ``index(chunk_index)`` when given), every offset recomputed."""
    from mcap.records import Chunk, ChunkIndex

    records = mcap_records(data)
    c = next(i for i, r in enumerate(records) if isinstance(r, Chunk))
    records[c] = make(records[c])
    if index is not None:
        i = next(i for i, r in enumerate(records) if isinstance(r, ChunkIndex))
        records[i] = index(records[i])
    return mcap_file(records, sync_index=sync_index)


def mcap_channel_id(data: bytes, topic: str) -> int:
    from mcap.records import Channel

    return next(int(r.id) for r in mcap_records(data)
                if isinstance(r, Channel) and r.topic == topic)


def tiny_messages_chunk(chunk: Any, channel: int, n: int) -> Any:
    """``chunk`` (uncompressed, as rosbags writes it) with its messages replaced by ``n``
    message records of no data on ``channel``, zstd-compressed (31 bytes each inflated, a few
    kilobytes compressed): the statistics and message indexes still declare the old counts."""
    from backports import zstd

    raw = chunk.data
    head, p = bytearray(), 0
    while raw[p] != 0x05:  # keep the schema and channel records before the first message
        length = int.from_bytes(raw[p + 1:p + 9], "little")
        head += raw[p:p + 9 + length]
        p += 9 + length
    rec = np.zeros(n, dtype=np.dtype([("op", "u1"), ("len", "<u8"), ("ch", "<u2"),
                                      ("seq", "<u4"), ("log", "<u8"), ("pub", "<u8")]))
    rec["op"], rec["len"], rec["ch"] = 0x05, 22, channel
    rec["log"] = rec["pub"] = chunk.message_start_time
    inflated = bytes(head) + rec.tobytes()
    z = zstd.ZstdCompressor()
    return dataclasses.replace(chunk, compression="zstd", uncompressed_crc=0,
                               data=z.compress(inflated) + z.flush(),
                               uncompressed_size=len(inflated))


def sqlite_with_messages(data: bytes, tmp: Path, topic: str, n: int) -> bytes:
    """A sqlite3 bag ``data`` with ``n`` more messages of no data on ``topic`` (inserted by
    SQLite itself, a recursive CTE: ~1 s a million)."""
    import sqlite3

    path = tmp / f"bag-{next(_bag_count)}.db3"
    path.write_bytes(data)
    con = sqlite3.connect(path)
    try:
        con.execute(
            "WITH RECURSIVE k(i) AS (SELECT 1 UNION ALL SELECT i + 1 FROM k WHERE i < ?) "
            "INSERT INTO messages (topic_id, timestamp, data) "
            "SELECT (SELECT id FROM topics WHERE name = ?), i, x'' FROM k", (n, topic))
        con.commit()
    finally:
        con.close()
    return path.read_bytes()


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
    store: Path, env: dict[str, str] | None = None, prefix: Sequence[str] = (),
    python: str | None = None, cwd: Path | None = None, log_level: str | None = "warning",
    stdout: IO[bytes] | None = None,
) -> tuple[subprocess.Popen[bytes], str]:
    """Start ``python -m service`` on 127.0.0.1 and wait for ``/healthz``; returns the process
    and its base URL. The server leads its own process group (``start_new_session``), so a
    crash test can SIGKILL it together with its fit workers (``os.killpg``). ``prefix`` runs it
    under another command (``prlimit --as=... --``). ``python``: another interpreter, running
    the package installed in its own environment (no PYTHONPATH to the checkout; ``cwd``
    should then be outside the repository, which ``-m`` would otherwise import first).
    ``log_level`` None: the CLI's default; ``stdout``: where uvicorn's access log goes.
    """
    port = free_port()
    base_env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.Popen(
        [*prefix, python or sys.executable, "-m", "service", "--host", "127.0.0.1", "--port",
         str(port), "--store", str(store),
         *(() if log_level is None else ("--log-level", log_level))],
        cwd=cwd or ROOT, stdout=stdout,
        env={**base_env, **({} if python else {"PYTHONPATH": str(ROOT)}), **(env or {})},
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
    r = client.post("/v1/fits/upload", files=files, data={"spec": json.dumps(spec)})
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
