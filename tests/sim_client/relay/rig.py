"""The relay's test rig: a live service with an integrator model, a fake G1 on a random DDS
domain (ours, ``fake_g1.py``, or the one built on the vendor's classes,
``vendor_side/fake_g1.py``), and relay subprocesses against them; the fake G1's event log.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from tests.helpers import stop_server
from tests.sim_client.helpers import integrator_model, start_service

REPO = Path(__file__).resolve().parents[3]
HERE = Path(__file__).resolve().parent
DEADLINE = 0.3
SLACK = 0.15  # scheduling on a shared 2-core machine

SCENARIO = {
    "name": "open_test", "bounds": [0.0, 0.0, 9.0, 3.0], "obstacles": [],
    "start": {"region": [0.3, 1.3, 0.7, 1.7]}, "goal": {"region": [8.3, 1.3, 8.7, 1.7]},
    "time_limit_s": 60.0, "footprint": "paper_one_circle", "goal_tolerance": 0.2,
    "speed": 0.5, "horizon": 4,
}


Event = dict[str, Any]


def events(log: Path) -> list[Event]:
    if not log.exists():
        return []
    return [json.loads(line) for line in log.read_text().splitlines() if line.strip()]


def moving(e: Event) -> bool:
    return e.get("api") == 7105 and any(e["v"])


def wait_for(log: Path, pred: Callable[[Event], bool], after: float, timeout: float) -> Event:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for e in events(log):
            if e["t"] > after and pred(e):
                return e
        time.sleep(0.05)
    raise AssertionError(f"no matching event within {timeout} s; last: {events(log)[-5:]}")


def first_stop(log: Path, after: float) -> float:
    e = wait_for(log, lambda e: e.get("event") == "stopped", after, 3.0)
    return float(e["t"]) - after


#: our own fake G1 (our IDL classes, cyclonedds 11)
OWN_G1 = [sys.executable, str(HERE / "fake_g1.py")]


class Rig:
    """A live service with an integrator model, the fake G1 on a random DDS domain, and the
    relay subprocesses started against them."""

    def __init__(self, tmp: Path, server: subprocess.Popen[bytes], url: str,
                 g1: list[str]) -> None:
        self.tmp, self.server, self.url = tmp, server, url
        self.model = integrator_model(url, tmp)
        self.procs: list[subprocess.Popen[str]] = []
        self.scenario = tmp / "open.json"
        self.scenario.write_text(json.dumps(SCENARIO))
        self.err_path = tmp / "relay.err"
        self.g1: subprocess.Popen[str] | None = None
        self.start_g1(g1)

    def start_g1(self, cmd: list[str]) -> subprocess.Popen[str]:
        """(Re)start the fake G1 ``cmd`` on a fresh random domain with a fresh log (the
        previous one is ended first); it has printed ``ready`` when this returns."""
        if self.g1 is not None and self.g1.poll() is None:
            self.g1.terminate()
            self.g1.wait(10)
        self.domain = random.randint(1, 200)
        self.log = self.tmp / f"g1-{len(self.procs)}.jsonl"
        self.g1 = subprocess.Popen([*cmd, "--domain", str(self.domain), "--log",
                                    str(self.log)], cwd=REPO, stdout=subprocess.PIPE,
                                   stderr=subprocess.STDOUT, text=True)
        self.procs.append(self.g1)
        assert self.g1.stdout is not None
        for _ in range(20):  # the vendor's server prints a line of its own first
            line = self.g1.stdout.readline()
            if line.strip() == "ready" or not line:
                break
        assert line.strip() == "ready", line
        return self.g1

    def relay(self, *flags: str) -> subprocess.Popen[str]:
        """``koopnav-sim relay`` (unitree backend, odometry) with ``flags`` added; its stderr
        goes to :attr:`err_path`."""
        with self.err_path.open("w") as err:
            p = subprocess.Popen(
                [sys.executable, "-m", "sim_client.cli", "relay", "--server", self.url,
                 "--model", self.model, "--scenario", str(self.scenario), "--backend",
                 "unitree", "--pose", "odom", "--domain", str(self.domain), "--interface",
                 "lo", "--peer", "127.0.0.1", "--deadline", str(DEADLINE), *flags],
                cwd=REPO, stdout=subprocess.PIPE, stderr=err, text=True,
                env={**os.environ, "OMP_NUM_THREADS": "1"}, preexec_fn=_ignore_sigint)
        self.procs.append(p)
        return p


def _ignore_sigint() -> None:
    """Start the relay as ``cmd &`` in a script (or nohup) would: SIGINT inherited *ignored*.
    The operator's SIGINT must still stop it (the relay installs its own handler); before
    that fix a backgrounded relay walked on to its goal after a SIGINT."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextmanager
def rig(tmp: Path, g1: list[str] | None = None) -> Iterator[Rig]:
    """The rig with the fake G1 ``g1`` (default: ours, :data:`OWN_G1`); everything it started
    is ended on the way out."""
    store = tmp / "store"
    store.mkdir()
    server, url = start_service(store)
    rig: Rig | None = None
    try:
        rig = Rig(tmp, server, url, g1 or OWN_G1)
        yield rig
    finally:
        for p in rig.procs if rig else []:
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(5)
                except subprocess.TimeoutExpired:
                    p.kill()
        if server.poll() is None:
            os.kill(server.pid, signal.SIGCONT)
        stop_server(server)


