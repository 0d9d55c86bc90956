"""Issue 14, data and consistency classes, against real server processes: workers (fit and
session solver processes) die with their server, one server per store, cancellation stops the
worker, the delete-vs-fit race, the queue cap under concurrency, the job time limit, a full
disk (507, failed job, recovery) and token settings that yield no token."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import httpx
import pytest

from tests.helpers import (
    ROOT,
    free_port,
    npz_bytes,
    spawn_server,
    stop_server,
    synthetic_trajectory,
    wait_job,
)
from tests.service.test_crash_recovery import (
    _children,
    _group_alive,
    _start_slow,
    _upload_all,
    _wait,
)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead for our purpose
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_workers_die_with_their_server_and_a_second_server_is_refused(tmp_path: Path) -> None:
    store = tmp_path / "store"
    proc, base = spawn_server(store)
    try:
        with httpx.Client(base_url=base, timeout=30) as c:
            ids = [m["id"] for m in _upload_all(c, range(3), 120.0)]
            job = _start_slow(c, ids)
            workers = _children(proc.pid)
            assert workers, "no fit worker running"
            solvers = _children(proc.pid, solvers=True)
            assert len(solvers) == 1, "no session solver process (KOOPNAV_SESSION_WORKERS=1)"
            workers += solvers
            # a second server on the same store: refused at once, with a clear message
            second = subprocess.run(
                [sys.executable, "-m", "service", "--port", str(free_port()), "--store",
                 str(store)], capture_output=True, text=True, timeout=60, cwd=ROOT,
                env={**os.environ, "PYTHONPATH": str(ROOT)})
            assert second.returncode == 2, second.stderr
            assert "in use by another koopnav server" in second.stderr
            assert c.get(f"/v1/jobs/{job}").json()["status"] == "running"  # untouched
        os.kill(proc.pid, signal.SIGKILL)  # the server alone, not its process group
        proc.wait(timeout=10)
        _wait(lambda: not any(_alive(w) for w in workers), "the workers to die", timeout=15)
    finally:
        if _group_alive(proc.pid):
            os.killpg(proc.pid, signal.SIGKILL)
    proc, base = spawn_server(store)  # the lock died with the server: a new one starts
    try:
        record = httpx.get(f"{base}/v1/jobs/{job}").json()
        assert record["status"] == "failed" and "interrupted" in record["error"]
        assert httpx.get(f"{base}/v1/models").json()["items"] == []  # nothing half-written
    finally:
        stop_server(proc)


def test_cancel_kills_the_worker_and_the_queue_moves_on(tmp_path: Path) -> None:
    proc, base = spawn_server(tmp_path / "store")
    try:
        with httpx.Client(base_url=base, timeout=30) as c:
            ids = [m["id"] for m in _upload_all(c, range(3), 120.0)]
            slow = _start_slow(c, ids)
            waiting = c.post("/v1/fits", json={"logs": ids[:2], "model": {"kind": "linear"},
                                               "window": 8}).json()["job_id"]
            assert c.get(f"/v1/jobs/{waiting}").json()["status"] == "queued"
            workers = _children(proc.pid)
            r = c.post(f"/v1/jobs/{slow}/cancel")
            assert r.status_code == 200, r.text
            assert r.json()["status"] == "cancelled"
            _wait(lambda: not any(_alive(w) for w in workers), "the worker to die", 15)
            assert wait_job(c, waiting)["status"] == "succeeded"  # the only worker is free
            r = c.post(f"/v1/jobs/{slow}/cancel")
            assert r.status_code == 409 and r.json()["detail"]["field"] == "id"
            # DELETE removes the record (cancelling first when active)
            again = _start_slow(c, ids)
            assert c.delete(f"/v1/jobs/{again}").status_code == 204
            assert c.get(f"/v1/jobs/{again}").status_code == 404
            assert c.get("/healthz").status_code == 200
    finally:
        stop_server(proc)


def test_delete_and_fit_of_one_log_never_both_succeed(tmp_path: Path) -> None:
    """6 of 30 rounds got both 202 (fit) and 204 (delete) before the guard took a lock."""
    proc, base = spawn_server(tmp_path / "store", env={"KOOPNAV_MAX_QUEUED_JOBS": "64"})
    data = npz_bytes(synthetic_trajectory(1, duration=6.0))
    try:
        with httpx.Client(base_url=base, timeout=30) as c:
            for _ in range(30):
                log_id = c.post("/v1/logs", files={"file": ("r.npz", data)}).json()["id"]
                out: dict[str, int] = {}
                barrier = threading.Barrier(2)

                def fit(lid: str = log_id, out: dict[str, int] = out,
                        barrier: threading.Barrier = barrier) -> None:
                    barrier.wait()
                    out["fit"] = httpx.post(f"{base}/v1/fits", json={
                        "logs": [lid], "model": {"kind": "linear"}}, timeout=30).status_code

                def delete(lid: str = log_id, out: dict[str, int] = out,
                           barrier: threading.Barrier = barrier) -> None:
                    barrier.wait()
                    out["delete"] = httpx.delete(f"{base}/v1/logs/{lid}",
                                                 timeout=30).status_code

                threads = [threading.Thread(target=fit), threading.Thread(target=delete)]
                for t in threads:
                    t.start()
                for t in threads:
                    t.join()
                assert not (out["fit"] == 202 and out["delete"] == 204), out
                assert out["fit"] in (202, 404) and out["delete"] in (204, 409), out
    finally:
        stop_server(proc)


def test_queue_cap_holds_under_concurrent_submissions(tmp_path: Path) -> None:
    """19 jobs were accepted against a cap of 16."""
    proc, base = spawn_server(tmp_path / "store", env={"KOOPNAV_MAX_QUEUED_JOBS": "4"})
    try:
        with httpx.Client(base_url=base, timeout=30) as c:
            ids = [m["id"] for m in _upload_all(c, range(3), 120.0)]
            codes: list[int] = []
            barrier = threading.Barrier(24)

            def submit() -> None:
                barrier.wait()
                codes.append(httpx.post(f"{base}/v1/sweeps", json={
                    "logs": ids, "window_stride": 1}, timeout=60).status_code)

            threads = [threading.Thread(target=submit) for _ in range(24)]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            assert codes.count(202) == 4 and codes.count(429) == 20, codes
            active = [j for j in c.get("/v1/jobs").json()["items"]
                      if j["status"] in ("queued", "running")]
            assert len(active) == 4
    finally:
        stop_server(proc)
        if _group_alive(proc.pid):
            os.killpg(proc.pid, signal.SIGKILL)


def test_job_past_its_time_limit_is_stopped(tmp_path: Path) -> None:
    proc, base = spawn_server(tmp_path / "store", env={"KOOPNAV_MAX_JOB_SECONDS": "2"})
    try:
        with httpx.Client(base_url=base, timeout=30) as c:
            ids = [m["id"] for m in _upload_all(c, range(3), 120.0)]
            job = _start_slow(c, ids)
            record = wait_job(c, job)
            assert record["status"] == "failed" and "time limit" in record["error"], record
            assert _children(proc.pid) == [] or all(
                not _alive(p) for p in _children(proc.pid))
    finally:
        stop_server(proc)


# ---------------------------------------------------------------- a full disk


def _tmpfs_server(mount: Path) -> tuple[subprocess.Popen[bytes], str]:
    """A server whose store is a 64 MiB tmpfs in a private mount namespace (no privileges
    needed: an unprivileged user namespace), reachable from here via /proc/<pid>/root."""
    mount.mkdir()
    prefix = ("unshare", "-r", "-m", "sh", "-c",
              'mount -t tmpfs -o size=64m tmpfs "$0" && exec "$@"', str(mount))
    return spawn_server(mount, prefix=prefix)


def _userns_ok() -> bool:
    try:
        return subprocess.run(["unshare", "-r", "-m", "true"], capture_output=True,
                              timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def _fill(path: Path, keep_free: int) -> None:
    """Write ``path`` until the disk is full, then give ``keep_free`` bytes back."""
    with open(path, "wb") as f:
        chunk = bytes(1 << 20)
        try:
            while True:
                f.write(chunk)
                f.flush()
        except OSError:
            pass
        size = f.tell()
    with open(path, "r+b") as f:
        f.truncate(max(0, size - keep_free))


@pytest.mark.skipif(not _userns_ok(), reason="needs unprivileged user namespaces (unshare -r)")
def test_full_disk_is_507_fails_the_job_and_recovers(tmp_path: Path) -> None:
    proc, base = _tmpfs_server(tmp_path / "mnt")
    disk = Path(f"/proc/{proc.pid}/root{tmp_path / 'mnt'}")
    filler = disk / "filler"
    try:
        with httpx.Client(base_url=base, timeout=30) as c:
            ids = [m["id"] for m in _upload_all(c, range(2), 60.0)]
            _fill(filler, keep_free=8192)
            # a fit whose model no longer fits on the disk: failed with the reason, not
            # "running" for ever
            r = c.post("/v1/fits", json={"logs": ids, "model": {"kind": "koopman"}})
            if r.status_code == 202:
                job = wait_job(c, r.json()["job_id"])
                assert job["status"] == "failed" and "disk is full" in job["error"], job
            else:
                assert r.status_code == 507, r.text
            # an upload: 507 with a message, nothing stored
            r = c.post("/v1/logs", files={"file": ("x.npz", npz_bytes(
                synthetic_trajectory(5, duration=60.0)))})
            assert r.status_code == 507, r.text
            assert r.json()["detail"]["code"] == "insufficient_storage"
            assert "disk is full" in r.json()["detail"]["message"]
            assert len(c.get("/v1/logs").json()["items"]) == 2
            assert c.get("/healthz").status_code == 200
            # space freed: everything works again
            filler.unlink()
            r = c.post("/v1/logs", files={"file": ("y.npz", npz_bytes(
                synthetic_trajectory(6, duration=60.0)))})
            assert r.status_code == 201, r.text
            r = c.post("/v1/fits", json={"logs": ids, "model": {"kind": "koopman"}})
            assert r.status_code == 202, r.text
            assert wait_job(c, r.json()["job_id"])["status"] == "succeeded"
    finally:
        stop_server(proc)


# ---------------------------------------------------------------- auth settings


@pytest.mark.parametrize("value", ["", ",", "   ", " , ,"])
def test_token_setting_that_yields_no_token_refuses_to_start(tmp_path: Path, value: str) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "service", "--port", str(free_port()), "--store",
         str(tmp_path / "s")], capture_output=True, text=True, timeout=60, cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT), "KOOPNAV_TOKEN": value})
    assert r.returncode != 0
    assert "KOOPNAV_TOKEN is set but holds no token" in r.stderr
