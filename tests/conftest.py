"""Session-wide set-up and checks: the G1 assets path made absolute; no test may leave a
process behind.

Every process the test session starts (servers, their fit workers, multiprocessing helpers,
simulator workers) inherits ``KOOPNAV_TEST_SESSION`` from ``os.environ``. When the session ends,
any process still carrying this session's value is reported, killed, and fails the run (after a
grace period for processes that are shutting down); the session's own multiprocessing resource
tracker is stopped first, as the interpreter's exit would stop it. Linux only (``/proc``);
elsewhere the check is skipped.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
import uuid
from pathlib import Path

import pytest

from sim_client.g1.assets import absolute_env

MARK = "KOOPNAV_TEST_SESSION"
GRACE_S = 15.0


def pytest_sessionstart(session: pytest.Session) -> None:
    os.environ[MARK] = uuid.uuid4().hex
    # a relative KOOPNAV_G1_ASSETS (as typed: ../shared/g1) means relative to where pytest
    # started; tests that change directory or start subprocesses elsewhere must see the same
    absolute_env()


def _leftovers(value: str) -> dict[int, str]:
    """pid -> command line of every other process whose environment carries ``value``."""
    needle = f"{MARK}={value}".encode()
    found = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            if needle in (d / "environ").read_bytes().split(b"\0"):
                found[int(d.name)] = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(
                    errors="replace").strip()
        except OSError:  # gone meanwhile, or not ours to read
            continue
    return found


def _stop_own_resource_tracker() -> None:
    """Stop this process's multiprocessing resource tracker, as its exit would.

    Spawn-context pools and locks made in this process (a collection run with 2 workers, a
    job manager) start one tracker process per interpreter, which lives until the interpreter
    exits. It is this session's helper, not something a test left behind; stopping it here
    (closing its pipe, as exit does, then reaping it) leaves for the check below exactly what
    the tests left. A tracker of any other process (say, of a killed server) still counts.
    """
    from multiprocessing import resource_tracker

    stop = getattr(resource_tracker._resource_tracker, "_stop", None)
    if stop is not None:
        with contextlib.suppress(Exception):
            stop()


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    value = os.environ.get(MARK)
    if not value or not Path("/proc/self/environ").exists():
        return
    _stop_own_resource_tracker()
    deadline = time.monotonic() + GRACE_S
    left = _leftovers(value)
    while left and time.monotonic() < deadline:
        time.sleep(0.5)
        left = _leftovers(value)
    if not left:
        return
    for pid in left:
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
    lines = "\n".join(f"  pid {pid}: {cmd[:200]}" for pid, cmd in sorted(left.items()))
    print(f"\nERROR: the tests left {len(left)} process(es) running (killed now):\n{lines}")
    session.exitstatus = pytest.ExitCode.TESTS_FAILED
