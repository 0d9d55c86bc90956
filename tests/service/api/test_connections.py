"""Issue 14, the HTTP server's classes against a real uvicorn: idle and silent connections past
the fd limit, a stalled body, SIGTERM with a slow client, and keep-alive after a 500."""

from __future__ import annotations

import json
import os
import signal
import socket
import time
from pathlib import Path

import httpx

from tests.helpers import fit_over_http, spawn_server, stop_server

STATE = {"px": 0.0, "py": 0.0, "yaw": 0.0, "vx": 0.1, "vy": 0.0, "wz": 0.0, "phase": 0.5}


def _port(base: str) -> int:
    return int(base.rsplit(":", 1)[1])


def test_idle_connections_past_the_fd_limit_do_not_starve_real_clients(tmp_path: Path) -> None:
    """600 silent connections against an fd limit of 512 made /healthz and 191 of 200 predict
    calls fail; idle ones are now evicted for newcomers and silent ones time out."""
    proc, base = spawn_server(tmp_path / "store", env={"KOOPNAV_HEADER_TIMEOUT_S": "30"},
                              prefix=("prlimit", "--nofile=512", "--"))
    idle: list[socket.socket] = []
    try:
        with httpx.Client(base_url=base, timeout=30) as c:
            model_id = fit_over_http(c, {"kind": "linear"})
        for _ in range(600):
            s = socket.create_connection(("127.0.0.1", _port(base)), timeout=5)
            idle.append(s)  # connected, never sends a byte, no token
        ok = 0
        with httpx.Client(base_url=base, timeout=10) as c:
            assert c.get("/healthz").status_code == 200
            for _ in range(200):
                r = c.post(f"/v1/models/{model_id}/predict",
                           json={"state": STATE, "commands": [[0.2, 0.0, 0.0]] * 4})
                ok += r.status_code == 200
        assert ok == 200
        assert proc.poll() is None
    finally:
        for s in idle:
            s.close()
        stop_server(proc)


def test_silent_connection_is_closed_after_the_head_timeout(tmp_path: Path) -> None:
    proc, base = spawn_server(tmp_path / "store", env={"KOOPNAV_HEADER_TIMEOUT_S": "1"})
    try:
        s = socket.create_connection(("127.0.0.1", _port(base)), timeout=10)
        s.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n")  # the head never completes
        t0 = time.monotonic()
        assert s.recv(1024) == b""  # closed by the server
        assert time.monotonic() - t0 < 5
        s.close()
    finally:
        stop_server(proc)


def test_stalled_body_is_408(tmp_path: Path) -> None:
    proc, base = spawn_server(tmp_path / "store", env={"KOOPNAV_BODY_TIMEOUT_S": "1"})
    try:
        s = socket.create_connection(("127.0.0.1", _port(base)), timeout=10)
        s.sendall(b"POST /v1/plan HTTP/1.1\r\nHost: x\r\ncontent-type: application/json\r\n"
                  b"content-length: 1000\r\n\r\n{\"bounds\": ")
        reply = s.recv(4096)
        assert reply.startswith(b"HTTP/1.1 408"), reply[:200]
        s.close()
    finally:
        stop_server(proc)


def test_sigterm_with_a_slow_client_exits_within_the_shutdown_timeout(tmp_path: Path) -> None:
    """One slow client kept a SIGTERMed server alive, not serving, for > 40 s."""
    proc, base = spawn_server(tmp_path / "store", env={"KOOPNAV_SHUTDOWN_TIMEOUT_S": "2",
                                                       "KOOPNAV_BODY_TIMEOUT_S": "600"})
    s = socket.create_connection(("127.0.0.1", _port(base)), timeout=10)
    try:
        s.sendall(b"POST /v1/plan HTTP/1.1\r\nHost: x\r\ncontent-type: application/json\r\n"
                  b"content-length: 100000\r\n\r\n{\"bounds\": [")  # and then nothing
        time.sleep(0.5)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        assert time.monotonic() - t0 < 10
    finally:
        s.close()
        stop_server(proc)


def test_keep_alive_connection_survives_a_500(tmp_path: Path) -> None:
    """After any 500 the next request on the same connection was reset 7 times in 20."""
    store = tmp_path / "store"
    proc, base = spawn_server(store)
    try:
        with httpx.Client(base_url=base, timeout=30) as c:
            model_id = fit_over_http(c, {"kind": "linear"})
        # A sidecar field of the wrong type: predict then fails inside the app with an
        # exception nobody maps (an unexpected error, the path that used to reset).
        meta_path = store / "models" / f"{model_id}.json"
        meta = json.loads(meta_path.read_text())
        meta["dt"] = "not a number"
        meta_path.write_text(json.dumps(meta))
        limits = httpx.Limits(max_connections=1, max_keepalive_connections=1)
        with httpx.Client(base_url=base, timeout=30, limits=limits) as c:
            for _ in range(20):
                r = c.post(f"/v1/models/{model_id}/predict",
                           json={"state": STATE, "commands": [[0, 0, 0]]})
                assert r.status_code == 500 and r.json()["detail"]["code"] == "internal_error"
                assert c.get("/healthz").status_code == 200  # same connection, no reset
        assert proc.poll() is None
    finally:
        stop_server(proc)
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
